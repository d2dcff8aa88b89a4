"""
CPU lists (Linux ``cpulist`` syntax, as ``taskset -c`` and ``isolcpus`` take) and pinning.

A session's ``loop_cpu`` keeps one CPU for joint_sim's loop thread and moves the monitor and
the recorder onto the others, as ros2_control setups isolate the control core; this needs no
privilege, unlike SCHED_FIFO. Linux only: elsewhere a pin is refused with a reason.
"""

import os
from typing import Any, FrozenSet, Iterable, Optional, Tuple

from ebac_ros.core.errors import EbacValueError


def allowed_cpus() -> FrozenSet[int]:
    """Return the CPUs this process may run on (all of them when the OS cannot say)."""
    if hasattr(os, 'sched_getaffinity'):
        return frozenset(os.sched_getaffinity(0))
    return frozenset(range(os.cpu_count() or 1))


def parse_cpu_list(text: str, name: str = 'cpus') -> FrozenSet[int]:
    """
    Return the CPUs of ``text`` (``'0'``, ``'0,2'``, ``'1-3'``; ``''`` = none, no pinning).

    Raises ``EbacValueError`` naming ``name`` when the syntax is wrong or a CPU is not one this
    process may run on.
    """
    cpus = set()
    for part in (p.strip() for p in str(text).split(',')):
        if not part and str(text).strip() == '':
            continue
        first, _, last = part.partition('-')
        try:
            low, high = int(first), int(last if last else first)
        except ValueError:
            raise EbacValueError(name, f'{text!r} is not a CPU list (e.g. 0, 0,2 or 1-3)') \
                from None
        if low < 0 or high < low:
            raise EbacValueError(name, f'{part!r} in {text!r} is not a CPU range')
        cpus.update(range(low, high + 1))
    missing = sorted(cpus - allowed_cpus())
    if missing:
        raise EbacValueError(name, f'CPU {format_cpu_list(missing)} is not one this process '
                             f'may run on ({format_cpu_list(allowed_cpus())})')
    return frozenset(cpus)


def cpu_list_reason(text: str) -> Optional[str]:
    """Return why ``text`` is not a usable CPU list, or None (a parameter's check)."""
    try:
        parse_cpu_list(text)
    except EbacValueError as err:
        return str(err).split(': ', 1)[1]
    return None


def format_cpu_list(cpus: Iterable[int]) -> str:
    """Return ``cpus`` in cpulist form, ranges joined: ``{0, 1, 2, 5}`` -> ``'0-2,5'``."""
    parts = []
    run: Optional[Tuple[int, int]] = None
    for cpu in sorted(set(cpus)):
        if run is not None and cpu == run[1] + 1:
            run = (run[0], cpu)
            continue
        if run is not None:
            parts.append(_run_text(run))
        run = (cpu, cpu)
    if run is not None:
        parts.append(_run_text(run))
    return ','.join(parts)


def _run_text(run: Tuple[int, int]) -> str:
    return str(run[0]) if run[0] == run[1] else f'{run[0]}-{run[1]}'


def pin_process(cpus: FrozenSet[int]) -> int:
    """
    Pin every thread of this process to ``cpus`` (threads started later inherit it).

    The middleware's threads exist before a node reads its parameters, so each one is moved,
    not only the caller. Returns how many threads were pinned; raises ``OSError`` when the OS
    refuses (or has no affinity call).
    """
    if not hasattr(os, 'sched_setaffinity'):
        raise OSError('this OS has no sched_setaffinity')
    os.sched_setaffinity(0, cpus)
    pinned = 1
    for tid in os.listdir('/proc/self/task'):
        if int(tid) == _this_thread():
            continue
        try:
            os.sched_setaffinity(int(tid), cpus)
            pinned += 1
        except ProcessLookupError:      # the thread ended meanwhile
            pass
    return pinned


def _this_thread() -> int:
    return int(getattr(os, 'gettid', os.getpid)())


def pin_to(text: str, logger: Any) -> None:
    """
    Pin this process to the CPUs of ``text`` (``''``: leave it) and log it on ``logger``.

    A refusal by the OS is a warning and the process runs on any CPU; a bad list raises
    ``EbacValueError`` (a node checks its parameter before).
    """
    if not str(text).strip():
        return
    cpus = parse_cpu_list(text)
    try:
        threads = pin_process(cpus)
    except OSError as err:
        logger.warning(f'cpus {text}: the OS refused the affinity ({err}); the process runs '
                       'on any CPU')
        return
    logger.info(f'pinned to CPU {format_cpu_list(cpus)} ({threads} threads)')
