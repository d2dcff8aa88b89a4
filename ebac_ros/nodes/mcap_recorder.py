"""
Record topics into a rosbag2-compatible MCAP bag: node ``/mcap_recorder``.

The recorder subscribes to each requested topic once it appears in the graph, with the type
its publishers use, a QoS that matches every offer (reliable only when all publishers are, as
rosbag2 adapts) and ``raw=True``, so the CDR bytes are written exactly as received. The
publishers' offered QoS and the type hash go into the channel metadata.

Times: the log time of a message is its reception time on the system clock (the DDS
``received_timestamp``), also under ``use_sim_time``; the publish time is the publisher's
``source_timestamp``. Simulated time stands still between lockstep steps and may restart, so
it cannot order a bag; the sample time of every data message is in its ``header.stamp``.

Shutdown: SIGINT and SIGTERM end the spin (rclpy installs handlers for both; SIGTERM is
covered here if it was not) and ``destroy_node`` writes the summary and closes the file. After
a SIGKILL every chunk finished before is in the file; ``ebac_recover_bag`` restores them.
Chunks are closed at ``chunk_size_bytes`` and at least every ``flush_period_s``.

Parameter snapshots: a node declares its parameters (``new_parameters`` on /parameter_events)
when it starts, usually before the recorder's subscription has matched, so the bag would miss
them. For each node named in ``parameter_nodes`` the recorder therefore asks the node for all
its parameters once it is in the graph (``list_parameters`` then ``get_parameters`` of
:class:`rclpy.parameter_client.AsyncParameterClient`, asynchronously: recording goes on
meanwhile) and writes one MCAP metadata record per node, named ``ebac_ros/parameters``, with
the keys ``node`` (full name, e.g. ``/joint_sim``), ``yaml`` (``{name: value}``) and
``stamp_ns`` (system time of the reply). One snapshot per node and run: later changes are on
/parameter_events.
"""

import functools
import importlib
import os
from pathlib import Path
import signal
import sys
import time
from typing import Any, Dict, List, Optional, Set, Tuple

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from ebac_ros.bag.reader import PARAMETERS_METADATA
from ebac_ros.bag.writer import BagWriter, COMPRESSIONS, default_bag_path, qos_profiles_yaml
from ebac_ros.core.errors import EbacValueError
from ebac_ros.nodes.qos import DIAGNOSTICS_QOS, recording_qos, TOPIC_QOS
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException
import rclpy.logging
from rclpy.node import Node
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient
import yaml

#: The package's topics (contract table), /parameter_events, /diagnostics and /clock.
DEFAULT_TOPICS = list(TOPIC_QOS)

#: Messages taken per callback beyond the one the executor delivered.
DRAIN_LIMIT = 256

#: Nodes whose parameters are snapshotted into the bag by default.
DEFAULT_PARAMETER_NODES = ['joint_sim', 'ebac_controller', 'dpm_monitor']
#: Period of the look-up for nodes to snapshot, and how long one snapshot may take.
SNAPSHOT_PERIOD_S = 0.1
SNAPSHOT_TIMEOUT_S = 5.0


def _plain_value(value: Any) -> Any:
    """Return a parameter value as YAML-safe Python (bytes as ints, arrays as lists)."""
    if isinstance(value, bytes):
        return list(value)
    if isinstance(value, (list, tuple)):
        return [_plain_value(v) for v in value]
    return value


def message_class(type_name: str) -> Any:
    """Return the Python message class of ``pkg/msg/Type`` (imported from ``pkg.msg``)."""
    parts = type_name.split('/')
    if len(parts) != 3:
        raise EbacValueError('type_name', f'expected pkg/msg/Type, got {type_name!r}')
    module = importlib.import_module(f'{parts[0]}.{parts[1]}')
    return getattr(module, parts[2])


class McapRecorder(Node):
    """Record the configured topics into one MCAP bag until the node is destroyed."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('mcap_recorder', **kwargs)
        read_only = {'read_only': True}
        self.declare_parameter('topics', DEFAULT_TOPICS, ParameterDescriptor(
            description='topics to record (subscribed when they appear in the graph)',
            **read_only))
        self.declare_parameter('output_dir', 'bags', ParameterDescriptor(
            description='directory of the timestamped bag when path is empty', **read_only))
        self.declare_parameter('prefix', 'ebac', ParameterDescriptor(
            description='bag name prefix: <output_dir>/<prefix>_YYYYmmdd_HHMMSS.mcap',
            **read_only))
        self.declare_parameter('path', '', ParameterDescriptor(
            description="explicit bag path ('' = timestamped name in output_dir)", **read_only))
        self.declare_parameter('compression', 'zstd', ParameterDescriptor(
            description='chunk compression: zstd, lz4 or none', **read_only))
        self.declare_parameter('chunk_size_bytes', 1024 * 1024, ParameterDescriptor(
            description='a chunk is written when its uncompressed size exceeds this',
            integer_range=[IntegerRange(from_value=1, to_value=2 ** 31 - 1, step=1)],
            **read_only))
        self.declare_parameter('rosbag2_directory', False, ParameterDescriptor(
            description='write a rosbag2 directory (<name>/<name>_0.mcap + metadata.yaml)',
            **read_only))
        self.declare_parameter('discovery_period_s', 0.5, ParameterDescriptor(
            description='period of the graph look-up for new topics',
            floating_point_range=[FloatingPointRange(from_value=0.01, to_value=60.0)]))
        self.declare_parameter('flush_period_s', 1.0, ParameterDescriptor(
            description='close the open chunk at least this often (0 = only by size); bounds '
                        'what a SIGKILL loses',
            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=3600.0)]))
        self.declare_parameter('parameter_nodes', DEFAULT_PARAMETER_NODES, ParameterDescriptor(
            description='nodes whose parameters are written into the bag once they appear '
                        '(metadata "ebac_ros/parameters"); a name without "/" matches any '
                        'namespace', **read_only))

        self._wanted: List[str] = list(self.get_parameter('topics').value)
        compression = str(self.get_parameter('compression').value)
        if compression not in COMPRESSIONS:
            raise EbacValueError(
                'compression', f'unknown value {compression!r}; choose one of zstd, lz4, none')
        directory_mode = bool(self.get_parameter('rosbag2_directory').value)
        explicit = str(self.get_parameter('path').value)
        if explicit:
            bag_path = Path(explicit)
        else:
            bag_path = default_bag_path(
                self.get_parameter('output_dir').value, self.get_parameter('prefix').value,
                suffix='' if directory_mode else '.mcap')
        self._writer: Optional[BagWriter] = BagWriter(
            bag_path, compression=compression,
            chunk_size_bytes=int(self.get_parameter('chunk_size_bytes').value),
            write_metadata_yaml=directory_mode)
        self.get_logger().info(f'Recording to {self._writer.path}')

        self._subscriptions_by_topic: Dict[str, Any] = {}
        self._skipped: Set[str] = set()
        self._write_errors = 0
        self._started_s = time.monotonic()
        # Timers on the steady clock: they must run under use_sim_time before /clock exists.
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._diagnostics_pub = self.create_publisher(
            DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS)
        self._discovery_timer = self.create_timer(
            float(self.get_parameter('discovery_period_s').value), self._discover,
            clock=self._steady)
        self._diagnostics_timer = self.create_timer(
            1.0, self._publish_diagnostics, clock=self._steady)
        self._flush_timer = None
        self._set_flush_timer(float(self.get_parameter('flush_period_s').value))
        self._parameter_nodes: List[str] = [
            str(n) for n in self.get_parameter('parameter_nodes').value if str(n)]
        self._snapshotted: Set[str] = set()
        self._parameter_clients: Dict[str, AsyncParameterClient] = {}
        #: node -> (request token, monotonic start) of the snapshot in flight
        self._snapshots_pending: Dict[str, Tuple[int, float]] = {}
        self._snapshot_token = 0
        self._snapshot_timer = None
        if self._parameter_nodes:
            self._snapshot_timer = self.create_timer(
                SNAPSHOT_PERIOD_S, self._snapshot_parameters, clock=self._steady)
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)
        self._discover()

    # ------------------------------------------------------------------ parameters
    def _validate_parameters(self, parameters: List[Parameter]) -> SetParametersResult:
        for parameter in parameters:
            if parameter.name == 'discovery_period_s' and not parameter.value > 0.0:
                return SetParametersResult(
                    successful=False, reason='discovery_period_s must be > 0 seconds')
            if parameter.name == 'flush_period_s' and not parameter.value >= 0.0:
                return SetParametersResult(
                    successful=False, reason='flush_period_s must be >= 0 seconds (0 = off)')
        return SetParametersResult(successful=True)

    def _apply_parameters(self, parameters: List[Parameter]) -> None:
        for parameter in parameters:
            if parameter.name == 'discovery_period_s':
                self.destroy_timer(self._discovery_timer)
                self._discovery_timer = self.create_timer(
                    float(parameter.value), self._discover, clock=self._steady)
            elif parameter.name == 'flush_period_s':
                self._set_flush_timer(float(parameter.value))

    def _set_flush_timer(self, period_s: float) -> None:
        if self._flush_timer is not None:
            self.destroy_timer(self._flush_timer)
            self._flush_timer = None
        if period_s > 0.0:
            self._flush_timer = self.create_timer(period_s, self._flush, clock=self._steady)

    # ------------------------------------------------------------------ parameter snapshots
    def _wanted_node(self, name: str, namespace: str) -> Optional[str]:
        full = namespace.rstrip('/') + '/' + name
        for entry in self._parameter_nodes:
            if entry == full or ('/' not in entry and entry == name):
                return full
        return None

    def _snapshot_parameters(self) -> None:
        if self._writer is None:
            return
        now = time.monotonic()
        for node, (_token, started) in list(self._snapshots_pending.items()):
            if now - started > SNAPSHOT_TIMEOUT_S:
                self.get_logger().warning(f'Parameter snapshot of {node} timed out; retrying')
                del self._snapshots_pending[node]
        for name, namespace in self.get_node_names_and_namespaces():
            node = self._wanted_node(name, namespace)
            if node is None or node in self._snapshotted or node in self._snapshots_pending:
                continue
            client = self._parameter_clients.get(node)
            if client is None:
                client = self._parameter_clients[node] = AsyncParameterClient(self, node)
            if not client.services_are_ready():
                continue
            self._snapshot_token += 1
            token = self._snapshot_token
            self._snapshots_pending[node] = (token, now)
            client.list_parameters(callback=functools.partial(
                self._on_parameter_names, node, token))

    def _current(self, node: str, token: int) -> bool:
        pending = self._snapshots_pending.get(node)
        return pending is not None and pending[0] == token and self._writer is not None

    def _failed(self, node: str, token: int, what: str, err: Exception) -> None:
        if self._current(node, token):
            del self._snapshots_pending[node]
            self.get_logger().warning(f'{what} of {node} failed ({err}); retrying')

    def _on_parameter_names(self, node: str, token: int, future: Any) -> None:
        if not self._current(node, token):
            return
        try:
            names = sorted(future.result().result.names)
        except Exception as err:  # the node went away, or the service failed
            self._failed(node, token, 'list_parameters', err)
            return
        self._parameter_clients[node].get_parameters(names, callback=functools.partial(
            self._on_parameter_values, node, token, names))

    def _on_parameter_values(self, node: str, token: int, names: List[str],
                             future: Any) -> None:
        if not self._current(node, token):
            return
        try:
            values = list(future.result().values)
            if len(values) != len(names):
                raise RuntimeError(f'{len(values)} values for {len(names)} names')
            snapshot = {name: _plain_value(parameter_value_to_python(value))
                        for name, value in zip(names, values)}
            text = yaml.safe_dump(snapshot, default_flow_style=False, sort_keys=True)
        except Exception as err:
            self._failed(node, token, 'get_parameters', err)
            return
        writer = self._writer
        assert writer is not None
        del self._snapshots_pending[node]
        try:
            writer.add_metadata(PARAMETERS_METADATA, {
                'node': node, 'yaml': text, 'stamp_ns': str(time.time_ns())})
        except OSError as err:
            self._write_errors += 1
            self.get_logger().error(f'Cannot write the parameters of {node}: {err}')
            return
        self._snapshotted.add(node)
        self.get_logger().info(
            f'Parameter snapshot of {node}: {len(snapshot)} parameters written to the bag')

    # ------------------------------------------------------------------ recording
    @property
    def bag_path(self) -> Optional[Path]:
        """Return the bag being written (None after close)."""
        return self._writer.path if self._writer is not None else None

    def _discover(self) -> None:
        if self._writer is None:
            return
        missing = [t for t in self._wanted
                   if t not in self._subscriptions_by_topic and t not in self._skipped]
        if not missing:
            return
        types = dict(self.get_topic_names_and_types())
        for topic in missing:
            names = types.get(topic)
            if not names:
                continue
            type_name = names[0]
            if len(names) > 1:
                self.get_logger().warning(
                    f'{topic} has several types {names}; recording {type_name}')
            try:
                msg_type = message_class(type_name)
            except (ImportError, AttributeError, EbacValueError) as err:
                self.get_logger().warning(f'Not recording {topic}: no message class for '
                                          f'{type_name} ({err})')
                self._skipped.add(topic)
                continue
            publishers = [info for info in self.get_publishers_info_by_topic(topic)
                          if info.topic_type == type_name]
            if not publishers:
                continue
            offered = [info.qos_profile for info in publishers]
            self._writer.add_topic(topic, type_name, qos_profiles_yaml(offered),
                                   str(publishers[0].topic_type_hash))
            self._subscriptions_by_topic[topic] = self.create_subscription(
                msg_type, topic, functools.partial(self._on_message, topic),
                recording_qos(offered), raw=True)
            self.get_logger().info(f'Recording {topic} ({type_name})')

    def _on_message(self, topic: str, data: bytes, info: Dict[str, Any]) -> None:
        writer = self._writer
        if writer is None:
            return
        self._write(writer, topic, data, info)
        # The executor rebuilds its wait set for every message it takes, which costs more than
        # writing one. Take what else is queued on every recorded topic now (bounded, so that
        # timers get their turn); the log times keep the true order across topics.
        taken_total = 0
        pending = True
        while pending and taken_total < DRAIN_LIMIT:
            pending = False
            for name, subscription in self._subscriptions_by_topic.items():
                with subscription.handle:
                    taken = subscription.handle.take_message(subscription.msg_type, True)
                if taken is not None:
                    self._write(writer, name, taken[0], taken[1])
                    taken_total += 1
                    pending = True

    def _write(self, writer: BagWriter, topic: str, data: bytes, info: Dict[str, Any]) -> None:
        log_time_ns = info.get('received_timestamp') or time.time_ns()
        publish_time_ns = info.get('source_timestamp') or log_time_ns
        try:
            writer.write(topic, data, log_time_ns, publish_time_ns)
        except OSError as err:
            self._write_errors += 1
            if self._write_errors == 1:
                self.get_logger().error(f'Cannot write to {writer.mcap_path}: {err}')

    def _flush(self) -> None:
        if self._writer is not None and self._writer.message_count:
            try:
                self._writer.flush()
            except OSError as err:
                self._write_errors += 1
                self.get_logger().error(f'Cannot write to {self._writer.mcap_path}: {err}')

    def _publish_diagnostics(self) -> None:
        writer = self._writer
        if writer is None:
            return
        counts = writer.message_counts
        waiting = [t for t in self._wanted
                   if t not in self._subscriptions_by_topic and t not in self._skipped]
        status = DiagnosticStatus()
        status.name = 'mcap_recorder: recording'
        status.hardware_id = str(writer.path)
        if self._write_errors:
            status.level = DiagnosticStatus.ERROR
            status.message = f'{self._write_errors} messages could not be written'
        else:
            status.level = DiagnosticStatus.OK
            status.message = (f'{writer.message_count} messages on {len(counts)} topics'
                              + (f'; waiting for {len(waiting)}' if waiting else ''))
        try:
            size = os.path.getsize(writer.mcap_path)
        except OSError:
            size = 0
        status.values = [
            KeyValue(key='path', value=str(writer.path)),
            KeyValue(key='message_count', value=str(writer.message_count)),
            KeyValue(key='bytes_written', value=str(size)),
            KeyValue(key='elapsed_s', value=f'{time.monotonic() - self._started_s:.1f}'),
            KeyValue(key='waiting_for', value=' '.join(waiting)),
            KeyValue(key='parameter_snapshots', value=' '.join(sorted(self._snapshotted))),
        ] + [KeyValue(key=f'count {topic}', value=str(n)) for topic, n in counts.items()]
        array = DiagnosticArray()
        array.header.stamp = self.get_clock().now().to_msg()
        array.status = [status]
        self._diagnostics_pub.publish(array)

    def close(self) -> None:
        """Stop recording: write the summary, close the bag and log the counts (idempotent)."""
        writer, self._writer = self._writer, None
        if writer is None:
            return
        for subscription in self._subscriptions_by_topic.values():
            self.destroy_subscription(subscription)
        self._subscriptions_by_topic = {}
        writer.close()
        counts = ', '.join(f'{topic}: {n}' for topic, n in writer.message_counts.items())
        # After SIGINT/SIGTERM the context is already shut down and the node logger's /rosout
        # publisher is invalid; a logger without a /rosout publisher still prints.
        logger = (self.get_logger() if self.context.ok()
                  else rclpy.logging.get_logger(f'{self.get_name()}.bag'))
        logger.info(f'Closed {writer.path}: {writer.message_count} messages '
                    f'({counts or "none"})')

    def destroy_node(self) -> None:
        """Close the bag, then destroy the node."""
        self.close()
        super().destroy_node()


def _ensure_sigterm_shutdown() -> None:
    """Make SIGTERM end the spin when rclpy's own handlers do not cover it."""
    from rclpy.signals import get_current_signal_handlers_options, SignalHandlerOptions
    if get_current_signal_handlers_options() in (SignalHandlerOptions.ALL,
                                                 SignalHandlerOptions.SIGTERM):
        return

    def on_sigterm(_signum: int, _frame: Any) -> None:
        rclpy.try_shutdown()  # spin() then raises ExternalShutdownException

    signal.signal(signal.SIGTERM, on_sigterm)


def main(args: Optional[List[str]] = None) -> None:
    """Run the recorder until SIGINT/SIGTERM, then close the bag."""
    rclpy.init(args=args)
    _ensure_sigterm_shutdown()
    try:
        node = McapRecorder()
    except EbacValueError as err:
        print(f'mcap_recorder: {err}', file=sys.stderr)
        rclpy.try_shutdown()
        sys.exit(2)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
