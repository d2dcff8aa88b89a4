"""
Record topics into a rosbag2-compatible MCAP bag: node ``/mcap_recorder``.

The recorder subscribes to each requested topic once it appears in the graph, with the type its
publishers use, a QoS that matches every offer (reliable only when all publishers are, as rosbag2
adapts) and ``raw=True``, on a hidden node that a timer drains every ``TAKE_PERIOD_S`` (no wake-up
per message), so the CDR bytes are written exactly as received, with the offered QoS and the type
hash; latched ``~/config`` topics are recorded transient-local. Log times are reception times
(system clock); chunks close at ``chunk_size_bytes`` and at least every ``flush_period_s``, so
after a SIGKILL every finished chunk is recoverable. On SIGINT or SIGTERM (once or twice), or with
``end_with_run`` once the loop and the monitor have left, the queued messages are written (after a
signal, also what arrives until the topics are quiet), then the summary, and the file is closed.
What its publishers sent and it never took is counted per topic (``~/losses`` records in the
bag, the last at close, and ``/diagnostics``; :mod:`ebac_ros.wire.losses`). Details: docs/bag.md.
"""

import os
from pathlib import Path
import signal
import sys
import time
from typing import Any, Dict, List, Optional, Set

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from ebac_ros.bag.writer import BagWriter, COMPRESSIONS, default_bag_path, qos_profiles_yaml
from ebac_ros.core.errors import EbacValueError
from ebac_ros.cpus import pin_to
from ebac_ros.nodes import start
from ebac_ros.nodes.entry import quiet_logger, run_node, shutdown_safe, status_name
from ebac_ros.nodes.message_types import message_class
from ebac_ros.nodes.params import declare_from_table, descriptor_for
from ebac_ros.nodes.qos import DIAGNOSTICS_QOS, LOSSES_QOS, recording_qos
from ebac_ros.param_tables import MCAP_RECORDER
from ebac_ros.wire import cdr, topics
from ebac_ros.wire.losses import (losses_text, losses_topic, LossRecord, SequenceGaps,
                                  TopicLosses)
from rcl_interfaces.msg import SetParametersResult
import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import QoSSubscriptionEventType, UnsupportedEventTypeError
from rclpy.exceptions import InvalidParameterTypeException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter
from std_msgs.msg import String

#: The package's topics (contract table), relative to the recorder's namespace (or to each of
#: its ``namespaces``), and the global /parameter_events, /diagnostics and /clock.
DEFAULT_TOPICS = MCAP_RECORDER['topics'].default

#: Wall time between two takes of what is queued on the recorded topics.
TAKE_PERIOD_S = 0.005
#: Most messages one take writes, so that the executor serves the other timers in between.
TAKE_LIMIT = 20_000
#: Messages drained from the subscriptions at shutdown (a bound, should a publisher go on).
SHUTDOWN_DRAIN_LIMIT = 1_000_000
#: After a signal: the run's topics must stay quiet this long (s) before the bag closes, as
#: the loop that got the same Ctrl-C may still send its last samples ...
SHUTDOWN_QUIET_S = 0.5
#: ... but no longer than this (s), should a publisher go on; a SIGTERM ends the wait.
SHUTDOWN_TAIL_S = 1.5
#: With ``end_with_run``: the topics whose publishers must all have left (after one was seen
#: on the first): the loop, then the monitor, which ends only once it has answered the loop.
END_TOPICS = (topics.JOINT_STATES, topics.POLES, topics.DOMINANT)
#: With ``end_with_run``: the other topics of the run whose data must be written before the end.
RUN_DATA_TOPICS = (topics.CONTROLLER_STATE, topics.SAMPLED_POLES, topics.MARKERS)
#: Wall time the run's topics must stay quiet after those have left before the bag closes.
END_SETTLE_S = 0.5


class McapRecorder(Node):
    """Record the configured topics into one MCAP bag until the node is destroyed."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('mcap_recorder', **kwargs)
        # Its table (param_tables, which the launch's params check reads too); cpus below with
        # its own hint.
        declare_from_table(self, {n: spec for n, spec in MCAP_RECORDER.items() if n != 'cpus'})
        try:
            self.declare_parameter('cpus', '', descriptor_for('cpus', MCAP_RECORDER['cpus']))
        except InvalidParameterTypeException:
            raise EbacValueError('cpus', 'a CPU list is a string: quote it, -p "cpus:=\'1\'"') \
                from None
        # A list the process cannot use raises EbacValueError naming cpus (exit 2).
        pin_to(str(self.get_parameter('cpus').value), self.get_logger())

        namespaces = list(self.get_parameter('namespaces').value)
        self._wanted: List[str] = self._resolve_wanted(
            list(self.get_parameter('topics').value), namespaces)
        # END_TOPICS as the graph names them in the recorded namespaces (every arm's loop).
        self._end_topics = [self._resolve_wanted([topics.relative(topic)], namespaces)
                            for topic in END_TOPICS]
        # The run's data, whose arrival keeps the bag open; what goes on after the run does
        # not (a controller still up sends safe commands and its health, this recorder its
        # own loss counts).
        self._run_topics = set(self._resolve_wanted(
            [topics.relative(topic) for topic in END_TOPICS + RUN_DATA_TOPICS], namespaces))
        self._run_data_taken = False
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
        try:
            self._writer: Optional[BagWriter] = BagWriter(
                bag_path, compression=compression,
                chunk_size_bytes=int(self.get_parameter('chunk_size_bytes').value),
                write_metadata_yaml=directory_mode)
        except OSError as err:
            # a fact of the file system at start, not of the value: exit 2 with the reason
            raise EbacValueError('path' if explicit else 'output_dir',
                                 f'cannot write the bag {bag_path}: {err}') from None
        self.get_logger().info(f'Recording to {self._writer.path}')

        self._subscriptions_by_topic: Dict[str, Any] = {}
        # The subscriptions live on a hidden node that no executor spins: a timer takes what
        # is queued in batches, so no thread wakes (and no wait set is rebuilt) per message.
        self._input_node = rclpy.create_node(
            f'_{self.get_name()}_input', namespace=self.get_namespace(), context=self.context,
            use_global_arguments=False, enable_rosout=False, start_parameter_services=False)
        self._skipped: Set[str] = set()
        self._write_errors = 0
        # Per recorded topic: the gaps in its writers' sequence numbers, and DDS's sample-lost
        # status (polled, not waited on: the input node is not spun).
        self._gaps: Dict[str, SequenceGaps] = {}
        self._lost_events: Dict[str, Any] = {}
        self._dds_lost: Dict[str, int] = {}
        self._losses_topic = losses_topic(self.get_fully_qualified_name())
        self._losses_sequence = 0
        self._losses_written: Optional[Dict[str, TopicLosses]] = None
        self._losses_pub = self.create_publisher(String, self._losses_topic, LOSSES_QOS)
        self._started_s = time.monotonic()
        # Timers on the steady clock: they must run under use_sim_time before /clock exists.
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._diagnostics_pub = self.create_publisher(
            DiagnosticArray, topics.DIAGNOSTICS, DIAGNOSTICS_QOS)
        self._discovery_timer = self._make_discovery_timer(
            float(self.get_parameter('discovery_period_s').value))
        self._diagnostics_timer = self.create_timer(
            1.0, shutdown_safe(self, self._publish_diagnostics), clock=self._steady)
        self._take_timer = self.create_timer(TAKE_PERIOD_S, shutdown_safe(self, self._take),
                                             clock=self._steady)
        self._end_with_run = bool(self.get_parameter('end_with_run').value)
        self._loop_seen = False
        self._quiet_since_s: Optional[float] = None
        self._waiting_logged_s = -1e9
        self.ended = False
        if self._end_with_run:
            self._end_timer = self.create_timer(
                0.1, shutdown_safe(self, self._end_when_drained), clock=self._steady)
        self._flush_timer = None
        self._set_flush_timer(float(self.get_parameter('flush_period_s').value))
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)
        self._discover()

    def _resolve_wanted(self, wanted: List[str], namespaces: List[str]) -> List[str]:
        """
        Return the topics to record as the graph names them: namespaces and remaps applied.

        A relative topic resolves in each of ``namespaces`` ('' = the recorder's own), an
        absolute one as it is; then the recorder's remap rules apply (``-r /joint_states:=
        /arm1/joint_states`` records the arm's topic), as they would to a subscription.
        """
        resolved: List[str] = []
        for namespace in namespaces or ['']:
            for topic in wanted:
                if namespace and not topic.startswith(('/', '~')):
                    topic = topics.in_namespace(topic, namespace)
                try:
                    name = self.resolve_topic_name(topic)
                except Exception as err:   # noqa: B902 - rclpy raises several kinds here
                    raise EbacValueError('topics', f'{topic!r} is not a topic name: '
                                         f'{err}') from None
                if name not in resolved:
                    resolved.append(name)
        return resolved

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
                self._discovery_timer = self._make_discovery_timer(float(parameter.value))
            elif parameter.name == 'flush_period_s':
                self._set_flush_timer(float(parameter.value))

    def _make_discovery_timer(self, period_s: float) -> Any:
        return self.create_timer(period_s, shutdown_safe(self, self._discover),
                                 clock=self._steady)

    def _set_flush_timer(self, period_s: float) -> None:
        if self._flush_timer is not None:
            self.destroy_timer(self._flush_timer)
            self._flush_timer = None
        if period_s > 0.0:
            self._flush_timer = self.create_timer(period_s, shutdown_safe(self, self._flush),
                                                  clock=self._steady)

    # ------------------------------------------------------------------ recording
    @property
    def bag_path(self) -> Optional[Path]:
        """Return the bag being written (None after close)."""
        return self._writer.path if self._writer is not None else None

    def _discover(self) -> None:
        if self._writer is None:
            return
        missing = [t for t in self._wanted
                   if t not in self._subscriptions_by_topic and t not in self._skipped
                   and t != self._losses_topic]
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
            subscription = self._input_node.create_subscription(
                msg_type, topic, _not_spun, recording_qos(offered), raw=True)
            self._subscriptions_by_topic[topic] = subscription
            self._gaps[topic] = SequenceGaps()
            self._dds_lost[topic] = 0
            try:
                with subscription.handle:
                    self._lost_events[topic] = _rclpy.EventHandle(
                        subscription.handle,
                        QoSSubscriptionEventType.RCL_SUBSCRIPTION_MESSAGE_LOST)
            except UnsupportedEventTypeError:
                pass                            # an rmw without it: sequence numbers only
            self.get_logger().info(f'Recording {topic} ({type_name})')

    def _take(self) -> None:
        writer = self._writer
        self._run_data_taken = False
        if writer is not None and self._drain(writer, TAKE_LIMIT) and self._run_data_taken:
            self._quiet_since_s = None

    def _end_when_drained(self) -> None:
        """
        Close the bag and end once the run's publishers have left and their data is written.

        The loop has ended when ``/joint_states`` has no publisher left (after one was seen),
        the monitor when ``~/poles`` and ``~/dominant`` have none (it leaves only after its
        last report is acknowledged, ``end_with_run`` of dpm_monitor); then nothing recorded may
        arrive for END_SETTLE_S before the bag is closed.
        """
        if self._writer is None:
            return
        counts = [sum(self.count_publishers(topic) for topic in group)
                  for group in self._end_topics]
        # the loop was there if the graph showed it or its samples were written (a busy
        # host may delay this timer past a short run)
        if counts[0] or any(self._writer.message_counts.get(topic, 0)
                            for topic in self._end_topics[0]):
            self._loop_seen = True
        if not self._loop_seen or any(counts):
            self._quiet_since_s = None
            now_s = time.monotonic()
            if self._loop_seen and not counts[0] and now_s - self._waiting_logged_s > 10.0:
                # the loop has left: say what the bag still waits for (the monitor's drain)
                self._waiting_logged_s = now_s
                self.get_logger().info(
                    'the loop has ended; waiting for the monitor to end (publishers: '
                    + ', '.join(f'{" ".join(g)} {n}' for g, n in zip(self._end_topics[1:],
                                                                     counts[1:])) + ')')
            return
        now_s = time.monotonic()
        if self._quiet_since_s is None:
            self._quiet_since_s = now_s
            return
        if now_s - self._quiet_since_s < END_SETTLE_S:
            return
        self.ended = True
        self.get_logger().info('the loop and the monitor have ended: closing the bag')
        self.close()
        rclpy.try_shutdown(context=self.context)

    def _drain(self, writer: BagWriter, limit: int) -> int:
        """
        Write what is queued on the recorded topics, at most ``limit`` messages.

        A message from each topic in turn, so the file stays close to arrival order; the log
        times (reception times) keep the true order.
        """
        taken_total = 0
        pending = True
        # Matched publishers per topic, once per drain: the numbers count with one only.
        writers: Dict[str, int] = {}
        while pending and taken_total < limit:
            pending = False
            for name, subscription in self._subscriptions_by_topic.items():
                with subscription.handle:
                    taken = subscription.handle.take_message(subscription.msg_type, True)
                if taken is not None:
                    count = writers.get(name)
                    if count is None:
                        count = writers[name] = subscription.get_publisher_count()
                    self._gaps[name].observe(taken[1].get('publication_sequence_number'),
                                             count)
                    self._write(writer, name, taken[0], taken[1])
                    self._run_data_taken |= name in self._run_topics
                    taken_total += 1
                    pending = True
        return taken_total

    def _drain_tail(self, writer: BagWriter) -> int:
        """
        After a signal: write what the publishers still send until SHUTDOWN_QUIET_S of quiet.

        A Ctrl-C reaches every process of the group at once, but a busy loop handles it tens of
        ms later than the recorder and publishes meanwhile; DDS still delivers to the readers
        after the context is down (they live until the node is destroyed). Quiet means no
        message on the run's topics (the loop's and the monitor's); at most SHUTDOWN_TAIL_S,
        should they go on (a recorder stopped alone), and not after a SIGTERM.
        """
        taken = 0
        started_s = quiet_since_s = time.monotonic()
        while signal.SIGTERM not in start.signalled:
            self._run_data_taken = False
            count = self._drain(writer, SHUTDOWN_DRAIN_LIMIT)
            now_s = time.monotonic()
            taken += count
            if self._run_data_taken:
                quiet_since_s = now_s
            elif now_s - quiet_since_s >= SHUTDOWN_QUIET_S:
                return taken
            if now_s - started_s >= SHUTDOWN_TAIL_S:
                quiet_logger(self).warning(
                    f'topics still active {SHUTDOWN_TAIL_S:g} s after the signal: closing')
                return taken
            time.sleep(TAKE_PERIOD_S)
        return taken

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

    def _poll_lost_events(self) -> None:
        for topic, event in self._lost_events.items():
            with event:
                status = event.take_event()
            if status is not None:
                self._dds_lost[topic] = int(status.total_count)

    def losses(self) -> Dict[str, TopicLosses]:
        """Return the loss counts of each recorded topic so far."""
        self._poll_lost_events()
        return {topic: TopicLosses(received=gaps.received, missed=gaps.missed,
                                   dds_lost=self._dds_lost.get(topic, 0),
                                   unchecked=gaps.unchecked)
                for topic, gaps in self._gaps.items()}

    def _record_losses(self, writer: BagWriter, final: bool) -> Dict[str, TopicLosses]:
        """Write a losses record into the bag and publish it, when the counts changed."""
        counts = self.losses()
        if not final and counts == self._losses_written:
            return counts
        record = LossRecord(node=self.get_fully_qualified_name(),
                            sequence=self._losses_sequence, final=final, topics=counts)
        text = losses_text(record)
        self._losses_sequence += 1
        self._losses_written = counts
        writer.add_topic(self._losses_topic, 'std_msgs/msg/String',
                         qos_profiles_yaml([LOSSES_QOS]))
        now_ns = time.time_ns()
        self._write(writer, self._losses_topic, cdr.pack_string(text),
                    {'received_timestamp': now_ns, 'source_timestamp': now_ns})
        if self.context.ok():
            self._losses_pub.publish(String(data=text))
        return counts

    def _publish_diagnostics(self) -> None:
        writer = self._writer
        if writer is None:
            return
        losses = self._record_losses(writer, final=False)
        missed = sum(c.missed for c in losses.values())
        dds_lost = sum(c.dds_lost for c in losses.values())
        counts = writer.message_counts
        waiting = [t for t in self._wanted
                   if t not in self._subscriptions_by_topic and t not in self._skipped]
        status = DiagnosticStatus()
        status.name = status_name(self, 'recording')
        status.hardware_id = str(writer.path)
        if self._write_errors:
            status.level = DiagnosticStatus.ERROR
            status.message = f'{self._write_errors} messages could not be written'
        elif missed or dds_lost:
            status.level = DiagnosticStatus.WARN
            status.message = (f'{missed} messages missed by sequence numbers, {dds_lost} '
                              f'lost by DDS count, on '
                              f'{sum(1 for c in losses.values() if c.lossy)} topics')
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
            KeyValue(key='missed', value=str(missed)),
            KeyValue(key='dds_lost', value=str(dds_lost)),
        ] + [KeyValue(key=f'count {topic}', value=str(n)) for topic, n in counts.items()] + [
            KeyValue(key=f'missed {topic}', value=str(c.missed))
            for topic, c in losses.items() if c.missed] + [
            KeyValue(key=f'dds_lost {topic}', value=str(c.dds_lost))
            for topic, c in losses.items() if c.dds_lost]
        array = DiagnosticArray()
        array.header.stamp = self.get_clock().now().to_msg()
        array.status = [status]
        self._diagnostics_pub.publish(array)

    def close(self) -> None:
        """Stop recording: write the summary, close the bag and log the counts (idempotent)."""
        writer = self._writer
        if writer is None:
            return
        # What DDS delivered but the executor had not handed over yet: into the bag too.
        drained = self._drain(writer, SHUTDOWN_DRAIN_LIMIT)
        if start.signalled and not self.ended:
            drained += self._drain_tail(writer)
        losses = self._record_losses(writer, final=True)
        self._writer = None
        for event in self._lost_events.values():
            event.destroy_when_not_in_use()
        self._lost_events = {}
        for subscription in self._subscriptions_by_topic.values():
            self._input_node.destroy_subscription(subscription)
        self._subscriptions_by_topic = {}
        writer.close()
        counts = ', '.join(f'{topic}: {n}' for topic, n in writer.message_counts.items())
        missed = ', '.join(f'{topic}: {c.missed}' for topic, c in losses.items() if c.missed)
        quiet_logger(self).info(f'Closed {writer.path}: {writer.message_count} messages '
                                f'({counts or "none"}; {drained} taken at shutdown; '
                                f'missed {missed or "none"})')

    def destroy_node(self) -> None:
        """Close the bag, then destroy the node and its hidden input node."""
        self.close()
        self._input_node.destroy_node()
        super().destroy_node()


def _not_spun(data: bytes) -> None:
    """Do nothing: the subscriptions' callback, never called (the input node is not spun)."""


def main(args: Optional[List[str]] = None) -> int:
    """Run the recorder until SIGINT/SIGTERM, then close the bag; 2 on bad parameters."""
    return run_node('mcap_recorder', McapRecorder, rclpy.spin, args)


if __name__ == '__main__':
    sys.exit(main())
