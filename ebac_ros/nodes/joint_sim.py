"""
The simulated flexible joint: node ``/joint_sim``.

It runs :class:`ebac_ros.core.JointSimulator` (the loop advanced exactly one sample per command,
as :func:`ebac_ros.core.simulate_sampled`), publishes ``/joint_states`` (serialized bytes),
``/clock`` in lockstep, its latched ``~/config`` (the model of the monitor and of a bag's
analysis) and ``/diagnostics`` with the state-to-command round trip, subscribes
``/effort_controller/commands`` and serves ``~/reset``; ``joint_count`` N > 1 runs N identical,
independent joints in one message (:func:`ebac_ros.nodes.conversions.joint_names`). Lockstep:
sample k is published at sim time k * period_s and the joint waits for its command however late
(a stall after ``lockstep_timeout_s`` is an ERROR, time holds): a run is exactly
``simulate_sampled``. Real time: a deadline loop; a command older than ``command_timeout_s``
becomes 0, samples a late wake-up missed are skipped and counted. A link beyond
``max_link_turns`` or a non-finite state ends the run with an ERROR (divergence); README.
"""

import math
import os
import sys
import time
from typing import Any, Callable, Dict, List, Optional, Tuple

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from ebac_ros.core import JointSimulator
from ebac_ros.core.errors import EbacValueError
from ebac_ros.nodes import conversions as conv
from ebac_ros.nodes.entry import (flush_publishers, hardware_id, quiet_logger, run_node,
                                  shutdown_safe, status_name)
from ebac_ros.nodes.executor import make_executor, settle_heap, SPIN_PERIOD_S
from ebac_ros.nodes.params import check_parameters, ConfigPublisher, read_all, TableParameters
from ebac_ros.nodes.qos import CLOCK_QOS, COMMAND_QOS, DATA_QOS, DIAGNOSTICS_QOS
from ebac_ros.preset import build_model, PARAMETERS
from ebac_ros.wire import topics
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.executors import Executor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger

NODE_NAME = 'joint_sim'
TABLE = PARAMETERS[NODE_NAME]

DIAGNOSTICS_PERIOD_S = 1.0
#: Send times kept for matching commands to samples (a command later than this is unmatched).
SENT_RING = 256
#: Least wall time between two immediate (event) diagnostics, so a bad publisher cannot flood.
EVENT_DIAGNOSTICS_MIN_S = 0.2
WAIT_LOG_PERIOD_S = 5.0
#: Lockstep: period of the graph look-up for a restarted controller while a sample stalls.
RESTART_POLL_S = 0.1
#: Wall time the node waits for its last /clock ticks to be acknowledged before it exits.
CLOCK_FLUSH_TIMEOUT_S = 0.2


def parse_wait_for_topics(text: str) -> List[Tuple[str, int]]:
    """Return ``[(topic, count)]`` of ``'TOPIC[:COUNT],...'`` (``EbacValueError`` if malformed)."""
    wanted = []
    for entry in (e.strip() for e in text.split(',')):
        if not entry:
            continue
        topic, _, count = entry.partition(':')
        try:
            n = int(count) if count else 1
        except ValueError:
            n = -1
        if not topic.strip('/~') or n < 1:
            raise EbacValueError('wait_for_topics', f'bad entry {entry!r}: write topic or '
                                 'topic:COUNT with COUNT >= 1 (a relative topic is in the '
                                 "node's namespace)")
        wanted.append((topic, n))
    return wanted


class LatencyHistogram:
    """
    Round trips (joint state published -> first command received) in 10 us bins up to 50 ms.

    Constant memory and about a microsecond per sample, so it runs on every sample.
    """

    BIN_NS = 10_000
    BINS = 5000

    def __init__(self) -> None:
        self._counts = [0] * (self.BINS + 1)   # the last bin holds everything longer
        self._n = 0
        self._max_ns = 0

    def add(self, latency_ns: int) -> None:
        """Count one round trip."""
        latency_ns = max(latency_ns, 0)
        self._counts[min(latency_ns // self.BIN_NS, self.BINS)] += 1
        self._n += 1
        if latency_ns > self._max_ns:
            self._max_ns = latency_ns

    def percentile_ms(self, q: float) -> float:
        """Return the q-th percentile (upper bin edge, ms); NaN before the first round trip."""
        if self._n == 0:
            return math.nan
        wanted = q / 100.0 * self._n
        seen = 0
        for i, count in enumerate(self._counts):
            seen += count
            if seen >= wanted and count:
                return min((i + 1) * self.BIN_NS, self._max_ns) * 1e-6
        return self._max_ns * 1e-6

    def max_ms(self) -> float:
        """Return the longest round trip (ms); NaN before the first one."""
        return self._max_ns * 1e-6 if self._n else math.nan

    def write_csv(self, path: str) -> None:
        """Write the non-empty bins as ``upper_edge_us,count`` lines (the last: open-ended)."""
        with open(path, 'w', encoding='utf-8') as stream:
            stream.write('upper_edge_us,count\n')
            for i, count in enumerate(self._counts):
                if count:
                    edge = (i + 1) * self.BIN_NS // 1000 if i < self.BINS else 'inf'
                    stream.write(f'{edge},{count}\n')

    def describe(self) -> str:
        """Return 'p50 a ms, p99 b ms, max c ms (n)'."""
        return (f'p50 {self.percentile_ms(50):.3f} ms, p99 {self.percentile_ms(99):.3f} ms, '
                f'max {self.max_ms():.3f} ms ({self._n})')


class JointSim(TableParameters, Node):
    """Node ``/joint_sim``: the simulated joint in lockstep or real time."""

    parameter_table = TABLE

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)  # declares TABLE, reads it into self._values
        values = self._values
        # Relative entries resolve in this node's namespace (and through its remaps).
        self._wait_for_topics = [
            (self.resolve_topic_name(topic), count)
            for topic, count in parse_wait_for_topics(str(values['wait_for_topics']))]
        self._sim = JointSimulator(build_model(values), float(values['period_s']),
                                   int(values['substeps']), values['initial_state'])
        joint_count = int(values['joint_count'])
        # N > 1: joint 0 is self._sim (time, diagnostics); None keeps N = 1 on its own path.
        self._sims: Optional[List[JointSimulator]] = None if joint_count == 1 else [
            self._sim] + [JointSimulator(self._sim.model, float(values['period_s']),
                                         int(values['substeps']), values['initial_state'])
                          for _ in range(joint_count - 1)]
        self._zero_commands = (0.0,) * joint_count
        self._dt_ns = int(round(float(values['period_s']) * conv.NS_PER_S))
        self._next_clock_ns = 0
        self._lockstep = values['clock_mode'] == 'lockstep'
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        if self._lockstep and self.get_parameter('use_sim_time').value:
            # This node is the clock: following its own /clock would cost a callback per
            # sample and tell it nothing. Its stamps are the sample times anyway.
            self.set_parameters([Parameter('use_sim_time', value=False)])
            self.get_logger().info('lockstep: joint_sim publishes /clock and does not follow '
                                   'it (use_sim_time ignored)')
        elif not self._lockstep and self.get_parameter('use_sim_time').value:
            self.get_logger().warning('realtime with use_sim_time: samples are stamped with '
                                      'the /clock time of another node')

        # Relative names: /<ns>/joint_states under a namespace (several arms in one graph).
        self._state_pub = self.create_publisher(JointState, topics.relative(topics.JOINT_STATES),
                                                DATA_QOS)
        self._clock_pub = (self.create_publisher(ClockMsg, topics.CLOCK, CLOCK_QOS)
                           if self._lockstep else None)
        self._diagnostics_pub = self.create_publisher(
            DiagnosticArray, topics.DIAGNOSTICS, DIAGNOSTICS_QOS)
        # Bytes in and out on the loop's topics (conversions: the CDR layouts and why).
        self._command_sub = self.create_subscription(
            Float64MultiArray, topics.relative(topics.COMMANDS),
            shutdown_safe(self, self._on_command), COMMAND_QOS,
            raw=True)
        self._commands_topic = self._command_sub.topic_name
        self._command_reader = conv.CommandReader(joint_count)
        self._reset_srv = self.create_service(Trigger, '~/reset', self._on_reset)
        self._diagnostics_timer = self.create_timer(
            DIAGNOSTICS_PERIOD_S, shutdown_safe(self, self._on_diagnostics_timer),
            clock=self._steady)
        self._config_pub = ConfigPublisher(self)
        self._config_pub.publish(_record(values))

        self._command = 0.0
        self._commands = self._zero_commands   # every joint's drive input (N > 1)
        self._command_time_s = -math.inf
        # Commands are matched to samples by order: the controller answers every joint state
        # once, in order, so the n-th command answers the n-th sample published.
        self._answers = 0
        self._published = 0
        self._unsolicited = 0
        self._stalls = 0
        self._republished = 0
        self._latency = LatencyHistogram()
        self._lateness = LatencyHistogram()
        # Real time: samples between the one the held command answers and the one it drives,
        # in sample periods (0 = as lockstep), counted on every tick.
        self._applied_delay = LatencyHistogram()
        self._next_tick_s = 0.0
        self._sent_ns = [0] * SENT_RING
        self._samples = 0
        self._missed = 0
        self._rejected = 0
        self._stale = 0
        self._overruns = 0
        self._epoch_s = 0.0
        self._reported = (0, 0, 0, 0, 0)
        self._last_event_diag_s = -math.inf
        self._last_problem = ''
        self._reset_requested = False
        self._started = False
        self._started_loop = False
        self._done = False
        self._stalled_since_s: Optional[float] = None
        # Why the run was stopped early (a state beyond the physical bound), '' while it runs.
        self._diverged = ''
        # Publishers on the commands topic (the controller alone, unless someone intrudes) and
        # how often a second one appeared.
        self._command_publishers = 0
        self._command_intruders = ''
        self._intrusions = 0
        self._max_link_rad = 2.0 * math.pi * float(values['max_link_turns'])
        # The per-sample loops test a flag, not Context.ok(), which takes a lock each time.
        self._running = True
        self.context.on_shutdown(self._on_context_shutdown)
        self._last_sample = b''
        # The composed loop hands each sample to the controller by a call (send_samples_to).
        self._sample_sink: Optional[Callable[[bytes], Any]] = None
        self._loop_start_s = self._loop_end_s = time.monotonic()

        self.add_on_set_parameters_callback(self._on_validate_parameters)
        self.add_post_set_parameters_callback(self._on_parameters_set)
        self.get_logger().info(
            f'{values["clock_mode"]} at {1.0 / float(values["period_s"]):g} Hz, duration '
            f'{values["duration_s"]:g} s (0 = forever)'
            + (f', {joint_count} joints' if joint_count > 1 else ''))

    def _on_context_shutdown(self) -> None:
        self._running = False

    # -- parameters ------------------------------------------------------------------------
    def _on_validate_parameters(self, params: List[Parameter]) -> SetParametersResult:
        reason = check_parameters(TABLE, params)
        return SetParametersResult(successful=reason is None, reason=reason or '')

    def _on_parameters_set(self, params: List[Parameter]) -> None:
        self._values = read_all(self, TABLE)
        self._max_link_rad = 2.0 * math.pi * float(self._values['max_link_turns'])
        self._next_clock_ns = min(self._next_clock_ns, self._sim.step_index * self._dt_ns)
        # None of the writable parameters changes the trajectory; the record says what is set.
        self._config_pub.publish(_record(self._values), self._sim.step_index * self._dt_ns)

    @property
    def _clock_period_ns(self) -> int:
        return int(round(float(self._values['clock_period_s']) * conv.NS_PER_S))

    # -- callbacks -------------------------------------------------------------------------
    def _on_command(self, data: bytes) -> None:
        # Every command answers a sample, a rejected one too (the lockstep loop must not wait
        # because the controller sent NaN); only a good one replaces the held v. Lockstep: the
        # n-th command answers the n-th sample. Real time: the controller answers the newest
        # state it has, so a command is taken to answer the newest sample published (exact
        # while the controller keeps up; it counts a late answer as on time otherwise).
        if not self._lockstep:
            if self._published > 0:
                self._latency.add(time.monotonic_ns()
                                  - self._sent_ns[(self._published - 1) % SENT_RING])
            self._answers = self._published
        elif self._answers < self._published:
            self._latency.add(time.monotonic_ns() - self._sent_ns[self._answers % SENT_RING])
            self._answers += 1
        else:
            # No sample waits: this command answers nothing and must not act on the next one.
            self._unsolicited += 1
            self._event_diagnostic('ignored a command that answers no sample (lockstep)')
            return
        try:
            values = self._command_reader.read(data)
        except conv.MessageError as err:
            self._rejected += 1
            held = f'{self._command:g}' if self._sims is None else str(list(self._commands))
            self._event_diagnostic(f'rejected command, holding {held}: {err}')
            return
        self._command = values[0]
        self._commands = values
        self._command_time_s = time.monotonic()

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response
                  ) -> Trigger.Response:
        self._reset_requested = True
        response.success = True
        response.message = 'reset to the initial state at t = 0 (from the next sample)'
        return response

    def _check_command_publishers(self) -> None:
        """
        Count the publishers on the commands topic; more than one is an intruder.

        Every command acts on the joint, whoever sent it (lockstep takes the n-th command
        as the answer to the n-th sample), so a second publisher makes the loop another one.
        """
        infos = self.get_publishers_info_by_topic(topics.COMMANDS)
        count = len(infos)
        if count > 1:
            if self._command_publishers <= 1:
                self._intrusions += 1
            names = ', '.join(sorted(
                f'{i.node_namespace.rstrip("/")}/{i.node_name}' for i in infos))
            self._command_intruders = (
                f'{count} publishers on {topics.COMMANDS} ({names}): commands of more than one '
                'node act on the joint')
            if self._command_publishers != count:
                self.get_logger().error(self._command_intruders)
        else:
            self._command_intruders = ''
        self._command_publishers = count

    def _on_diagnostics_timer(self) -> None:
        self._check_command_publishers()
        counts = (self._missed, self._rejected, self._stale, self._overruns, self._unsolicited)
        problem = counts != self._reported
        age_s = self._command_age_s()
        if not self._lockstep and self._started and age_s > float(
                self._values['command_timeout_s']):
            # Said with its true age on every report, not the age when it went stale.
            self._last_problem = (f'no command for {age_s:.3f} s' if math.isfinite(age_s)
                                  else 'no command yet') + ': drive input 0'
            problem = True
        self._reported = counts
        if self._diverged:
            self._publish_diagnostic(DiagnosticStatus.ERROR, self._diverged)
            return
        if self._command_intruders:
            self._publish_diagnostic(DiagnosticStatus.ERROR, self._command_intruders)
            return
        if self._stalled_since_s is not None:
            self._publish_diagnostic(DiagnosticStatus.ERROR, self._stall_message())
            return
        self._publish_diagnostic(DiagnosticStatus.WARN if problem else DiagnosticStatus.OK,
                                 self._last_problem if problem else 'running')

    # -- diagnostics -----------------------------------------------------------------------
    def _event_diagnostic(self, message: str) -> None:
        self._last_problem = message
        now_s = time.monotonic()
        if now_s - self._last_event_diag_s < EVENT_DIAGNOSTICS_MIN_S:
            return
        self._last_event_diag_s = now_s
        self.get_logger().warning(message)
        self._publish_diagnostic(DiagnosticStatus.WARN, message)

    def _publish_diagnostic(self, level: bytes, message: str) -> None:
        status = DiagnosticStatus(level=level, name=status_name(self, 'simulated joint'),
                                  message=message, hardware_id=hardware_id(self))
        status.values = [
            KeyValue(key='clock_mode', value=str(self._values['clock_mode'])),
            KeyValue(key='samples', value=str(self._samples)),
            KeyValue(key='sim_time_s', value=f'{self._sim.t_s:.6f}'),
            KeyValue(key='missed_commands', value=str(self._missed)),
            KeyValue(key='stalls', value=str(self._stalls)),
            KeyValue(key='unsolicited_commands', value=str(self._unsolicited)),
            KeyValue(key='republished_samples', value=str(self._republished)),
            KeyValue(key='rejected_commands', value=str(self._rejected)),
            KeyValue(key='stale_command_samples', value=str(self._stale)),
            KeyValue(key='skipped_samples', value=str(self._overruns)),
            KeyValue(key='round_trip_p50_ms', value=f'{self._latency.percentile_ms(50):.3f}'),
            KeyValue(key='round_trip_p99_ms', value=f'{self._latency.percentile_ms(99):.3f}'),
            KeyValue(key='round_trip_max_ms', value=f'{self._latency.max_ms():.3f}'),
            KeyValue(key='command_age_ms', value=f'{self._command_age_s() * 1e3:.3f}'),
            KeyValue(key='applied_delay_p99_samples',
                     value=f'{self._applied_delay.percentile_ms(99) * 1e6 / self._dt_ns:.0f}'),
            KeyValue(key='applied_delay_max_samples',
                     value=f'{self._applied_delay.max_ms() * 1e6 / self._dt_ns:.0f}'),
            KeyValue(key='stop_reason', value=self._diverged),
            KeyValue(key='command_publishers', value=str(self._command_publishers)),
            KeyValue(key='command_intrusions', value=str(self._intrusions)),
        ]
        array = DiagnosticArray(status=[status])
        stamp_ns = (self._sim.step_index * self._dt_ns if self._lockstep
                    else self.get_clock().now().nanoseconds)
        array.header.stamp = conv.ns_to_stamp(stamp_ns)
        self._diagnostics_pub.publish(array)

    def _command_age_s(self) -> float:
        """Return the wall time since the last command arrived (inf before the first)."""
        return time.monotonic() - self._command_time_s

    # -- sampling --------------------------------------------------------------------------
    def _duration_reached(self) -> bool:
        duration_ns = int(round(float(self._values['duration_s']) * conv.NS_PER_S))
        return duration_ns > 0 and self._sim.step_index * self._dt_ns > duration_ns

    def _check_bounds(self) -> bool:
        """
        Return True while every joint's state is within the physical bound.

        Beyond it (|x3| over ``max_link_turns`` turns, or a state not finite) the loop is
        diverging: the reason is kept, logged and published as an ERROR, and the run ends.
        """
        bound = self._max_link_rad
        for index, sim in enumerate(self._sims or (self._sim,)):
            x = sim.x
            link = abs(float(x[2]))
            # One sum tells a finite state (per sample: no loop over the elements).
            finite = math.isfinite(float(x.sum()))
            if finite and (link <= bound or bound <= 0.0):
                continue
            joint = f' of joint {index + 1}' if self._sims is not None else ''
            what = (f'link angle |x3| = {link:.6g} rad{joint} beyond max_link_turns '
                    f'{float(self._values["max_link_turns"]):g} ({bound:.6g} rad)' if finite
                    else f'a state{joint} is not finite ({list(map(float, x))})')
            self._diverged = (f'diverged at sim time {sim.t_s:.6f} s (sample '
                              f'{sim.step_index}): {what}; run stopped')
            self.get_logger().error(self._diverged)
            self._publish_diagnostic(DiagnosticStatus.ERROR, self._diverged)
            return False
        return True

    def _apply_reset(self) -> None:
        self._reset_requested = False
        for sim in self._sims or (self._sim,):
            sim.reset()
        self._next_clock_ns = 0
        self._command = 0.0
        self._commands = self._zero_commands
        self._command_time_s = -math.inf
        self._started = False
        self._done = False
        # In real time the stamps go on: the record says where on the samples' clock the reset
        # fell, which tells a late state of the old run from the new run's, also in a bag
        # without publish times (a converted copy).
        self._config_pub.publish(_record(self._values), 0, None if self._lockstep
                                 else self.get_clock().now().nanoseconds)
        self.get_logger().info('reset to the initial state at t = 0')

    def _publish_sample(self, stamp_ns: int) -> None:
        # The joint state first: it starts the controller's work, which /clock does not.
        tau = self._sim.drive_output(self._command)
        self._sent_ns[self._published % SENT_RING] = time.monotonic_ns()
        self._published += 1
        if self._sims is None:
            self._last_sample = conv.joint_state_bytes(stamp_ns, self._sim.x, tau)
        else:
            self._last_sample = conv.joints_state_bytes(
                stamp_ns, [sim.x for sim in self._sims],
                [sim.drive_output(v) for sim, v in zip(self._sims, self._commands)])
        self._state_pub.publish(self._last_sample)
        if self._sample_sink is not None:
            self._sample_sink(self._last_sample)      # its command comes back in the call
        if self._clock_pub is not None and stamp_ns >= self._next_clock_ns:
            self._clock_pub.publish(conv.clock_bytes(stamp_ns))
            self._next_clock_ns = stamp_ns + self._clock_period_ns
        self._samples += 1

    def send_samples_to(self, sink: Callable[[bytes], Any]) -> None:
        """
        Hand each joint state to ``sink`` by a call on the loop thread (the composed loop).

        /joint_states is still published for every other reader; ``sink`` counts as one of the
        ``wait_for_subscribers``.
        """
        self._sample_sink = sink

    def take_commands_directly(self) -> Callable[[bytes], None]:
        """
        Stop subscribing to the commands; return the callable that takes them instead.

        In the composed loop the controller's command is handed back within the sample's call,
        so a subscription would see every command a second time. The link counts as one
        subscriber of the commands in ``wait_for_topics``.
        """
        if self._command_sub is not None:
            self.destroy_subscription(self._command_sub)
            self._command_sub = None
        return shutdown_safe(self, self._on_command)

    def run(self, executor: Optional[Executor] = None) -> None:
        """
        Run until the duration is reached or the context shuts down.

        ``executor``, when given, also spins the other nodes of this process (the controller
        of the composed loop): their callbacks run on this thread, between two samples.
        """
        own = executor is None
        if executor is None:
            executor = make_executor(self.context)
        try:
            # inside: a signal may shut the context down here, and an events executor left
            # without shutdown() aborts the process at exit (its C++ thread still joinable)
            executor.add_node(self)
            self._schedule_loop_thread()
            settle_heap()
            if self._lockstep:
                self._run_lockstep(executor)
            else:
                self._run_realtime(executor)
            self._loop_end_s = time.monotonic()
            if self._running:
                # The run's counts as the last word on /diagnostics (the analysis and the demo
                # compare a bag's joint states with them), acknowledged like the samples.
                self._publish_diagnostic(DiagnosticStatus.OK, 'run ended: duration reached')
                flush_publishers(self, [self._diagnostics_pub])
                self._flush()
        finally:
            if self._loop_end_s < self._loop_start_s:     # ended by a signal
                self._loop_end_s = time.monotonic()
            if self in executor.get_nodes():
                executor.remove_node(self)
            if own:
                executor.shutdown()
            self._log_summary()

    def _schedule_loop_thread(self) -> None:
        """Apply ``loop_priority`` and ``loop_cpu`` to this thread; say so when refused."""
        priority = int(self._values['loop_priority'])
        cpu = int(self._values['loop_cpu'])
        logger = self.get_logger()
        if priority > 0:
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
                logger.info(f'loop thread: SCHED_FIFO priority {priority}')
            except (OSError, AttributeError) as err:
                logger.warning(f'loop_priority {priority}: the OS refused SCHED_FIFO ({err}); '
                               'the loop runs with normal scheduling')
        if cpu >= 0:
            try:
                os.sched_setaffinity(0, {cpu})
                logger.info(f'loop thread: pinned to CPU {cpu}')
            except (OSError, AttributeError) as err:
                logger.warning(f'loop_cpu {cpu}: the OS refused the affinity ({err}); the '
                               'loop runs on any CPU')

    def destroy_node(self) -> None:
        """
        Let reliable readers acknowledge the last samples first.

        In the composed loop the controller's flush can outlast the end-of-run one while a
        reader still needs repairs of /joint_states.
        """
        self._flush()
        super().destroy_node()

    def _flush(self) -> None:
        # The process is about to exit: let reliable subscribers acknowledge the last samples
        # (a slow reader may still need a retransmission). Acknowledgements come with the
        # writer's heartbeats, so this takes up to about a second; /clock gets a short wait.
        flush_publishers(self, [self._state_pub] + (
            [self._diagnostics_pub] if self._diverged else []))
        if self._clock_pub is not None:
            flush_publishers(self, [self._clock_pub], CLOCK_FLUSH_TIMEOUT_S)

    def _log_summary(self) -> None:
        if not self._started_loop:
            return
        loop_s = max(self._loop_end_s, self._loop_start_s) - self._loop_start_s
        rate = f' ({self._samples / loop_s:.0f} samples/s)' if loop_s > 0.0 else ''
        quiet_logger(self).info(
            (f'stopped ({self._diverged}): ' if self._diverged else 'done: ')
            + f'{self._samples} samples in {loop_s:.3f} s{rate}, {self._missed} missed, '
            f'{self._stalls} stalls, {self._unsolicited} unsolicited, {self._rejected} rejected '
            f'commands, {self._overruns} skipped (late timer); '
            f'state-to-command round trip {self._latency.describe()}'
            + ('' if self._lockstep else f'; sample lateness {self._lateness.describe()}; '
               f'applied command delay p99 '
               f'{self._applied_delay.percentile_ms(99) * 1e6 / self._dt_ns:.0f}, max '
               f'{self._applied_delay.max_ms() * 1e6 / self._dt_ns:.0f} samples'))
        path = str(self._values['round_trip_file'])
        if path:
            try:
                self._latency.write_csv(path)
            except OSError as err:
                quiet_logger(self).warning(f'round_trip_file {path}: {err}')

    def _spin_for(self, executor: Executor, wall_s: float) -> None:
        deadline = time.monotonic() + wall_s
        while self.context.ok():
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                return
            executor.spin_once(timeout_sec=min(remaining, 0.05))

    def _missing_peers(self) -> List[str]:
        """Return what the first sample still waits for (empty when everything is there)."""
        missing = []
        wanted = int(self._values['wait_for_subscribers'])
        if wanted > 0:
            subscribers = self._state_pub.get_subscription_count() + (
                self._sample_sink is not None)
            if subscribers < wanted:
                missing.append(f'{wanted} subscriptions on {self._state_pub.topic_name} '
                               f'(have {subscribers})')
            if self._command_sub is not None and self._command_sub.get_publisher_count() < 1:
                missing.append(f'a publisher on {self._command_sub.topic_name}')
        for topic, count in self._wait_for_topics:
            have = self.count_subscribers(topic) + (
                topic == self._commands_topic and self._command_sub is None)   # taken directly
            if have < count:
                missing.append(f'{count} subscriptions on {topic} (have {have})')
        return missing

    def _wait_for_peers(self, executor: Executor) -> None:
        next_log_s = time.monotonic() + WAIT_LOG_PERIOD_S
        while self.context.ok():
            missing = self._missing_peers()
            if not missing:
                break
            if time.monotonic() >= next_log_s:
                next_log_s += WAIT_LOG_PERIOD_S
                self.get_logger().info('waiting for ' + ', '.join(missing))
            executor.spin_once(timeout_sec=0.02)
        self._spin_for(executor, float(self._values['start_delay_s']))
        self._started_loop = self.context.ok()

    def _stall_message(self) -> str:
        waited_s = time.monotonic() - (self._stalled_since_s or time.monotonic())
        return (f'stalled: no command for sample {self._sim.step_index} '
                f'(t = {self._sim.t_s:.6f} s) for {waited_s:.1f} s; time holds')

    def _wait_for_answer(self, executor: Executor) -> None:
        """Wait for the command of the sample just published, however long it takes."""
        if self._sample_sink is not None and self._answers >= self._published:
            # Answered within the call: one turn for the other callbacks (/clock, timers,
            # services), as the wait for a command over DDS gave them.
            executor.spin_once(timeout_sec=0.0)
            return
        stall_at_s = time.monotonic() + float(self._values['lockstep_timeout_s'])
        commanders_gone = False
        next_poll_s = 0.0
        while self._answers < self._published and self._running:
            now_s = time.monotonic()
            if now_s < stall_at_s:
                executor.spin_once(timeout_sec=stall_at_s - now_s)
                continue
            if self._stalled_since_s is None:
                self._stalled_since_s = stall_at_s
                self._stalls += 1
                message = self._stall_message()
                self.get_logger().error(message)
                self._publish_diagnostic(DiagnosticStatus.ERROR, message)
            if now_s >= next_poll_s and self._command_sub is not None:
                # A controller that restarted never saw the waiting sample: send it again
                # once its publisher is back (the old one left the graph, so it cannot answer).
                next_poll_s = now_s + RESTART_POLL_S
                commanders = self._command_sub.get_publisher_count()
                if commanders == 0:
                    commanders_gone = True
                elif commanders_gone:
                    commanders_gone = False
                    self._republished += 1
                    self._answers = self._published - 1
                    self._state_pub.publish(self._last_sample)
                    self.get_logger().warning(
                        f'a command publisher is back: sample {self._sim.step_index} sent again')
            executor.spin_once(timeout_sec=RESTART_POLL_S)
        if self._stalled_since_s is not None:
            self.get_logger().info(f'sample {self._sim.step_index} answered after '
                                   f'{time.monotonic() - self._stalled_since_s:.1f} s of stall')
            self._stalled_since_s = None

    def _run_lockstep(self, executor: Executor) -> None:
        self._wait_for_peers(executor)
        self.get_logger().info('first sample')
        self._loop_start_s = time.monotonic()
        while self._running:
            if self._reset_requested:
                self._apply_reset()
            if self._duration_reached():
                return
            self._publish_sample(self._sim.step_index * self._dt_ns)
            self._wait_for_answer(executor)
            if not self._running:
                return
            if self._reset_requested:
                continue
            if self._sims is None:
                self._sim.step(self._command)
            else:
                self._step_all()
            if not self._check_bounds():
                return

    def _step_all(self) -> None:
        """Advance every joint one sample, each with its own command held (N > 1)."""
        for sim, v in zip(self._sims or (), self._commands):
            sim.step(v)

    def _run_realtime(self, executor: Executor) -> None:
        self._wait_for_peers(executor)
        self.get_logger().info('first sample')
        self._loop_start_s = time.monotonic()
        # A deadline loop, not an executor timer: the executor waits for events until the
        # next sample is due and the sample runs in this loop, one hand-over less than a timer
        # callback (which the EventsExecutor queues from its timer thread).
        self._next_tick_s = time.monotonic()
        while self._running and not self._done:
            wait_s = self._next_tick_s - time.monotonic()
            if wait_s > 0.0:
                executor.spin_once(timeout_sec=min(wait_s, SPIN_PERIOD_S))
                continue
            self._on_tick()

    def _on_tick(self) -> None:
        now_s = time.monotonic()
        self._lateness.add(int((now_s - self._next_tick_s) * conv.NS_PER_S))
        if self._reset_requested:
            self._apply_reset()
        if not self._started:
            self._started = True
            self._epoch_s = now_s
        else:
            behind = self._published - self._answers
            if behind > 0:
                self._missed += 1         # the last sample's command has not arrived
            self._applied_delay.add(behind * self._dt_ns)
            age_s = now_s - self._command_time_s
            if math.isfinite(age_s) and age_s > float(self._values['command_timeout_s']):
                self._stale += 1
                if self._commands != self._zero_commands:
                    self._event_diagnostic(f'last command is {age_s:.3f} s old: drive input 0')
                self._command = 0.0
                self._commands = self._zero_commands
            # The joint does not wait for a late timer: advance to the sample that is due now
            # (skipped samples are never published; their command is the held one).
            due = int((now_s - self._epoch_s) / float(self._values['period_s']))
            steps = max(1, due - self._sim.step_index)
            self._overruns += steps - 1
            for _ in range(steps):
                if self._sims is None:
                    self._sim.step(self._command)
                else:
                    self._step_all()
            if not self._check_bounds():
                self._done = True
                return
        if self._duration_reached():
            self._done = True
            return
        self._next_tick_s = self._epoch_s + (self._sim.step_index + 1) * float(
            self._values['period_s'])
        self._publish_sample(self.get_clock().now().nanoseconds)


def _record(values: Dict[str, Any]) -> Dict[str, Any]:
    """Return the ``~/config`` record's parameters: ``joint_count`` only when it is not 1."""
    if values['joint_count'] == 1:
        return {name: value for name, value in values.items() if name != 'joint_count'}
    return values


def main(args: Optional[List[str]] = None) -> int:
    """Run the node; exit code 0 when the run ends (duration or a signal), 2 on bad parameters."""
    return run_node(NODE_NAME, JointSim, JointSim.run, args)


if __name__ == '__main__':
    sys.exit(main())
