"""
Quiet signals from the start of a node's process: SIGINT and SIGTERM are noted, never raised.

A node's module imports rclpy, numpy and scipy before its ``main()`` runs (a second on a busy
machine); a Ctrl-C then would raise ``KeyboardInterrupt`` inside an import, with a traceback
and exit 130. ``ebac_ros.nodes`` (imported before any node module, by ``python -m
ebac_ros.nodes.<node>`` and by the executables) calls :func:`install_for_node_program`, so
from then on a signal is only noted in :data:`signalled`; :func:`ebac_ros.nodes.entry.run_node`
then ends the node before it starts, with exit 0. Before that, in the interpreter's own
start-up (40-100 ms here, most of it ``site``), Python's default handler is in place: a launcher
closes that gap by starting the node with the signals blocked (:func:`signals_blocked`, as
ebac_demo does, or ``env --block-signal=INT,TERM``); :func:`install` unblocks them, and a
signal that came meanwhile is delivered then, to :func:`note`. Standard library only.
"""

import contextlib
import os
import signal
import sys
import threading
from typing import Any, Iterator, List, Optional, Sequence

#: The node executables that end through :func:`ebac_ros.nodes.entry.run_node` (mcap_player,
#: a tool that stops on ``KeyboardInterrupt``, keeps Python's handler).
NODE_PROGRAMS = frozenset(('joint_sim', 'ebac_controller', 'ebac_loop', 'dpm_monitor',
                           'mcap_recorder', 'mujoco_joint'))

#: The signals noted so far in this process (SIGINT, SIGTERM), in order.
signalled: List[int] = []
#: The signals a node notes instead of raising.
QUIET = (signal.SIGINT, signal.SIGTERM)


def note(signum: int, _frame: Any) -> None:
    """Note the signal; rclpy's own handler, once installed, shuts the context down first."""
    signalled.append(signum)


def install() -> None:
    """
    Replace Python's SIGINT/SIGTERM handlers by :func:`note` (main thread only), then unblock.

    A process started with the signals blocked gets the ones that came during its start-up
    now, noted like any later one.
    """
    for signum in QUIET:
        signal.signal(signum, note)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, QUIET)


@contextlib.contextmanager
def signals_blocked() -> Iterator[None]:
    """
    Block SIGINT and SIGTERM in this thread for the ``with`` block (for starting a node).

    A process started inside inherits the mask, so a signal that reaches it before its
    handlers are installed (the interpreter's start-up) waits instead of raising
    ``KeyboardInterrupt`` there; :func:`install` unblocks it. Only for :data:`NODE_PROGRAMS`:
    another program would keep the signals blocked. The launcher's own signals wait until the
    block ends.
    """
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, QUIET)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


def node_program(argv: Sequence[str], script: str = '') -> Optional[str]:
    """
    Return the node a process runs, from its command line, or None.

    ``argv`` is the interpreter's command line (``sys.orig_argv``): ``python -m
    ebac_ros.nodes.<node> ...``; ``script`` the program's path (``sys.argv[0]``), which for an
    executable (``lib/ebac_ros/<node>``, ``ros2 run``) is named after the node.
    """
    args = list(argv)
    for index, arg in enumerate(args[:-1]):
        if arg == '-m':
            module = args[index + 1]
            name = module.rsplit('.', 1)[-1]
            if module == f'ebac_ros.nodes.{name}' and name in NODE_PROGRAMS:
                return name
            return None
    name = os.path.basename(script)
    return name if name in NODE_PROGRAMS else None


def install_for_node_program() -> bool:
    """Install the quiet handlers when this process runs a node; return whether it did."""
    if threading.current_thread() is not threading.main_thread():
        return False
    if node_program(getattr(sys, 'orig_argv', sys.argv), sys.argv[0] if sys.argv else '') \
            is None:
        return False
    install()
    return True
