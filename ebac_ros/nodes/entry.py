"""
One ``main()`` for every node: the Jazzy shutdown idiom, clean on SIGINT, SIGTERM and twice.

A terminal's Ctrl-C reaches every process of the group, and ``ros2 launch`` forwards it too, so a
node gets a second SIGINT while it shuts down, and SIGTERM a few seconds later. rclpy's own
handlers shut the context down on either; Python's default SIGINT handler would also raise
``KeyboardInterrupt`` wherever the main thread is (inside ``destroy_node``, in the middle of
a bag's last chunk). So the Python-level handlers only note the signal: the context going down
is what ends the spin, cleanup runs uninterrupted, and the exit code is 0. A signal before
rclpy is up ends the node before it starts; once the node is destroyed both signals are
ignored, since Python's finalization would reset them to their default, fatal action.
"""

import os
import signal
import sys
from typing import Any, Callable, List, Optional, Sequence, Tuple, Type, TypeVar, Union

from ebac_ros.nodes import start
from ebac_ros.paths import config_dir
import rclpy
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException
import rclpy.logging
from rclpy.node import Node

NodeT = TypeVar('NodeT', bound=Node)

#: Exit code of a node that was given parameters it cannot run with.
BAD_PARAMETERS_EXIT = 2


#: The signals this process got (shared with start.py, which notes those of the imports).
_signalled = start.signalled


def configure_middleware() -> None:
    """
    Point Fast DDS at the package's profile before ``rclpy.init`` (a user's own profile wins).

    ``fastdds.xml`` (the package's config folder) shortens the reliable writers' heartbeat
    period from 3 s to 0.1 s. A lost sample is repaired when the reader learns of the gap; in
    a lockstep loop the sample in flight is the last one sent, so only the next heartbeat
    reveals its loss, and the loop waits that long.
    """
    profile = config_dir() / 'fastdds.xml'
    if profile.is_file():
        os.environ.setdefault('FASTRTPS_DEFAULT_PROFILES_FILE', str(profile))


def install_quiet_signal_handlers() -> None:
    """Replace Python's SIGINT/SIGTERM handlers by ones that only note the signal."""
    start.install()


def _ignore_signals() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)


def shutdown_safe(node: Node, callback: Callable[..., Any]) -> Callable[..., Any]:
    """
    Wrap a timer or subscription callback so that it ends quietly once the context is down.

    A signal shuts the context down at any point, also during a callback that then publishes;
    without this the executor logs ``[FATAL] Exception in 'timers' callback``.
    """
    def guarded(*args: Any) -> Any:
        try:
            return callback(*args)
        except Exception:
            if node.context.ok():
                raise
            return None
    return guarded


#: Wall time a node waits at the end of a run for its last samples to be acknowledged.
FLUSH_TIMEOUT_S = 2.0


def flush_publishers(node: Node, publishers: Sequence[Any],
                     timeout_s: float = FLUSH_TIMEOUT_S) -> None:
    """
    Wait until reliable readers acknowledge what ``publishers`` sent, if the context is up.

    A process that ends with its run (the composed loop) destroys its writers next; a slow
    reader (a recorder that stalled for half a second) would lose the samples not yet repaired.
    Acknowledgements come with the writers' heartbeats (0.1 s, fastdds.xml). After a signal the
    context is down and rcl refuses the wait; what is in flight then is lost.
    """
    for publisher in publishers:
        if not node.context.ok():
            return
        publisher.wait_for_all_acked(Duration(seconds=timeout_s))


def quiet_logger(node: Node) -> Any:
    """Return the node's logger, or one without a /rosout publisher once the context is down."""
    if node.context.ok():
        return node.get_logger()
    return rclpy.logging.get_logger(f'{node.get_name()}.shutdown')


def run_node(name: str, build: Callable[[], Union[NodeT, Sequence[Node]]],
             run: Optional[Callable[[Any], None]] = None,
             args: Optional[List[str]] = None,
             refusals: Optional[Tuple[Type[Exception], ...]] = None) -> int:
    """
    Build a node (or the nodes of one process), run until the context shuts down, destroy.

    ``run`` gets what ``build`` returned and defaults to
    :func:`ebac_ros.nodes.executor.spin`. A node that raises one of ``refusals`` (default
    :class:`~ebac_ros.core.errors.EbacError`: bad parameters) exits with code 2 and its reason
    on stderr; SIGINT, SIGTERM or a run that ends by itself exit with code 0. Returns the exit
    code. A node that must not import ``ebac_ros.core`` (mujoco_joint) passes its own.
    """
    if refusals is None:
        from ebac_ros.core.errors import EbacError
        refusals = (EbacError,)
    install_quiet_signal_handlers()
    if _signalled:
        # A signal while the node's modules were imported (start.py): end before starting.
        _ignore_signals()
        return 0
    configure_middleware()
    rclpy.init(args=args)
    node: Any = None
    code = 0
    try:
        if _signalled:
            return code
        node = build()
        if _signalled:
            return code
        if run is None:
            from ebac_ros.nodes.executor import spin
            spin(node)
        else:
            run(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except refusals as err:
        print(f'{name}: {err}', file=sys.stderr)
        code = BAD_PARAMETERS_EXIT
    except Exception:
        if not _signalled and rclpy.ok():
            raise
    finally:
        for each in reversed(node if isinstance(node, (list, tuple)) else [node]):
            if each is not None:
                each.destroy_node()
        rclpy.try_shutdown()
        _ignore_signals()
    return code


def status_name(node: Node, task: str) -> str:
    """
    Return a /diagnostics status name, ``'<node>: <task>'``, the node with its namespace.

    ``/diagnostics`` is global: two arms' controllers must not report under one name. In the
    root namespace this is diagnostic_updater's ``ebac_controller: E-BAC controller``; under
    ``/arm1`` it reads ``arm1/ebac_controller: E-BAC controller``.
    """
    return f'{node.get_fully_qualified_name().lstrip("/")}: {task}'


def hardware_id(node: Node) -> str:
    """Return a status's hardware_id: ``ebac_ros/`` and the node's name with its namespace."""
    return f'ebac_ros/{node.get_fully_qualified_name().lstrip("/")}'
