"""
The executor the package's nodes spin with, and a spin loop that stops on shutdown.

``rclpy.experimental.EventsExecutor`` is the default: it waits and dispatches in C++ instead of
rebuilding a Python wait set per callback, so the loop's round trips go faster than with the
default executor (figures in docs/performance.md). ``EBAC_ROS_EXECUTOR=single`` selects
``SingleThreadedExecutor`` (for comparison, or should the experimental executor misbehave).

Its ``spin()`` neither stops on SIGINT nor lets other Python threads run, while
``spin_once(timeout)`` does both: so :func:`spin` is a ``spin_once`` loop, which the rclpy signal
handler ends with ``KeyboardInterrupt`` (SIGINT) or ``ExternalShutdownException`` (SIGTERM shuts
the context down), the two exceptions each node's ``main`` catches.
"""

import gc
import os
from typing import Callable, Optional

from ebac_ros.core.errors import EbacValueError
from rclpy.context import Context
from rclpy.executors import Executor, SingleThreadedExecutor
from rclpy.node import Node

EXECUTOR_ENV = 'EBAC_ROS_EXECUTOR'
EXECUTORS = ('events', 'single')
#: Longest a spin_once blocks, so that the loop checks its stop condition at least this often.
SPIN_PERIOD_S = 0.1


def executor_kind(kind: Optional[str] = None) -> str:
    """Return the executor kind: ``kind``, else ``$EBAC_ROS_EXECUTOR``, else ``'events'``."""
    chosen = kind or os.environ.get(EXECUTOR_ENV) or 'events'
    if chosen not in EXECUTORS:
        raise EbacValueError(EXECUTOR_ENV, f'unknown executor {chosen!r}; choose one of '
                             f'{", ".join(EXECUTORS)}')
    return chosen


def make_executor(context: Optional[Context] = None, kind: Optional[str] = None) -> Executor:
    """Return a new executor of ``kind`` (see :func:`executor_kind`) on ``context``."""
    if executor_kind(kind) == 'events':
        from rclpy.experimental import EventsExecutor
        return EventsExecutor(context=context)
    return SingleThreadedExecutor(context=context)


def settle_heap() -> None:
    """
    Move everything allocated so far out of the garbage collector's sight (``gc.freeze``).

    A node imports numpy, scipy and rclpy: some 100,000 long-lived objects that every full
    collection would walk again, a pause of milliseconds in the middle of a 1 kHz loop. Called
    once the node is built, before it spins; the objects a sample creates are still collected.
    """
    gc.collect()
    gc.freeze()


def spin(node: Node, executor: Optional[Executor] = None,
         until: Optional[Callable[[], bool]] = None) -> None:
    """
    Spin ``node`` until its context shuts down or ``until()`` returns True.

    Raises ``KeyboardInterrupt`` on SIGINT and ``ExternalShutdownException`` when the context is
    shut down from elsewhere (SIGTERM), as ``rclpy.spin`` does.
    """
    own = executor is None
    ex = make_executor(node.context) if own else executor
    try:
        # inside: a signal may shut the context down here, and an events executor left without
        # shutdown() aborts the process at exit ("terminate called": its thread still joinable)
        ex.add_node(node)
        settle_heap()
        while node.context.ok() and not (until is not None and until()):
            ex.spin_once(timeout_sec=SPIN_PERIOD_S)
    finally:
        if node in ex.get_nodes():
            ex.remove_node(node)
        if own:
            ex.shutdown()
