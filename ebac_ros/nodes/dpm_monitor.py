"""
Dynamic pole motion monitor: node ``/dpm_monitor``.

It freezes psi(x3) and the gains K_p(e), K_v(e) of a sample and calls ``analyze_poles`` (the
continuous loop) and ``analyze_sampled`` (the sampled loop that runs, at the command delay
measured from the records' ``state_age_s``, with its delay margin); it publishes ``~/poles``,
``~/dominant``, ``~/sampled_poles`` (README topic table) with the sample stamp, ``~/markers``,
``~/config``, ``~/losses`` (:mod:`ebac_ros.wire.losses`: the input records it never got) and
``/diagnostics``: OK, WARN, ERROR, STALE (README). Input:
``/ebac_controller/state``, taken in bounded batches every ``input_period_s`` from a hidden
node's subscription that no executor spins (``input_policy`` newest: only the newest record).
Reports are decimated by ``period_s``. The model is the ``model_node``'s ``~/config`` record,
or the own ``plant.*``/``drive.*`` parameters after ``MODEL_FETCH_TIMEOUT_S``; records wait
for the model and ``wait_for_readers``; ``end_with_run``. The step margin: a worker process.
"""


import collections
import math
import os
import sys
import time
from typing import Any, Deque, Dict, List, Optional, Tuple

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from ebac_ros.core import analyze_poles, LoopModel, PoleReport
from ebac_ros.core.errors import EbacError
from ebac_ros.core.plant import psi as psi_of
from ebac_ros.core.poles import is_reported
from ebac_ros.core.sampled import (analyze_sampled, DELAY_MARGIN_CAP, frozen_zoh,
                                   measured_delay_samples, SampledPoleReport)
from ebac_ros.cpus import pin_to
from ebac_ros.nodes import conversions as conv
from ebac_ros.nodes.entry import (flush_publishers, hardware_id, run_node, shutdown_safe,
                                  status_name)
from ebac_ros.nodes.guard_worker import GuardWorker
from ebac_ros.nodes.params import check_parameters, ConfigPublisher, read_all, TableParameters
from ebac_ros.nodes.qos import (CONFIG_QOS, DATA_QOS, DIAGNOSTICS_QOS, LOSSES_QOS,
                                MARKERS_QOS, MONITOR_INPUT_QOS, MONITOR_NEWEST_QOS)
from ebac_ros.nodes.step_margin_worker import StepMarginWorker
from ebac_ros.preset import (build_controller, build_model, build_profile, model_from_record,
                             PARAMETERS)
from ebac_ros.wire import topics
from ebac_ros.wire.config import config_topic, full_node_name, model_period_s, parse_config
from ebac_ros.wire.losses import losses_text, LossRecord, SequenceGaps, TopicLosses
from rcl_interfaces.msg import SetParametersResult
import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import QoSSubscriptionEventType, UnsupportedEventTypeError
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from visualization_msgs.msg import MarkerArray

NODE_NAME = 'dpm_monitor'
TABLE = PARAMETERS[NODE_NAME]

#: Wall time from the first controller record to wait for the model node's config record
#: before using the own parameters.
MODEL_FETCH_TIMEOUT_S = 2.0
#: Published samples that may wait for the model before the oldest are dropped.
PENDING_LIMIT = 10000
DIAGNOSTICS_PERIOD_S = 1.0
#: Most records one input batch takes, so that the executor serves services in between.
BATCH_LIMIT = 2000
#: With ``end_with_run``: wall time the input queue must stay empty after the loop has left
#: the graph before the monitor ends (a record still in flight arrives within it).
END_SETTLE_S = 0.5
#: Wall time between two checks, while the monitor takes records at its idle priority, whether
#: the loop has left (it then takes its start priority back).
LEFT_CHECK_PERIOD_S = 0.2
#: Wall time the end waits for the readers to acknowledge the last reports.
END_FLUSH_TIMEOUT_S = 5.0
#: Least wall time between two warnings of lost records.
LOST_WARN_PERIOD_S = 10.0
#: Longest wall time the first report waits for ``wait_for_readers`` (the queue holds 10 s).
READERS_TIMEOUT_S = 5.0
#: The analysis thread's nice value with ``idle_priority``: the lowest, a fifth of SCHED_IDLE's
#: share of a busy CPU at most, but never none.
LOW_PRIORITY_NICE = 19
#: Records whose state age the measured delay is the p99 of (one second at 1 kHz).
DELAY_WINDOW = 1000
#: Sample time between two delay-margin searches while the gains stay within MARGIN_RTOL.
MARGIN_PERIOD_NS = 1_000_000_000
MARGIN_RTOL = 0.01
#: psi is rounded to this many digits for the kept matrix exponentials (one entry of A moves
#: by a6 * 5e-6 at most; the paper's psi stays within 1e-4 of 1, so a run needs a few dozen).
PSI_DIGITS = 5
ZOH_CACHE = 4096
#: Longest wall time one step-margin search may take in the worker before it runs in-process.
STEP_MARGIN_TIMEOUT_S = 600.0

_LEVEL_WORDS = {DiagnosticStatus.OK: 'OK', DiagnosticStatus.WARN: 'WARN',
                DiagnosticStatus.ERROR: 'ERROR', DiagnosticStatus.STALE: 'STALE'}


class DpmMonitor(TableParameters, Node):
    """Node ``/dpm_monitor``: frozen-time poles of the running loop."""

    parameter_table = TABLE

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)  # declares TABLE, reads it into self._values
        self._period_ns = int(round(float(self._values['period_s']) * conv.NS_PER_S))
        self._own_model = build_model(self._values)
        self._model: Optional[LoopModel] = None
        self._model_source = ''
        self._model_node = full_node_name(self.get_namespace(), str(self._values['model_node']))
        self._controller_node = full_node_name(self.get_namespace(),
                                               str(self._values['controller_node']))
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        if self.get_parameter('use_sim_time').value:
            # Everything this node publishes carries the stamp of the sample it describes, so
            # it needs no clock; following /clock would cost a callback per sample.
            self.set_parameters([Parameter('use_sim_time', value=False)])
            self.get_logger().info('stamps are sample stamps: /clock is not followed '
                                   '(use_sim_time ignored)')

        pin_to(str(self._values['cpus']), self.get_logger())
        # One analysis of the own model now, at the priority the node started with: its first
        # use imports scipy.signal (the drive's realization), a second of CPU that a
        # low-priority thread beside busy processes would take many seconds for, also when a
        # signal has asked it to stop.
        analyze_poles(self._own_model, 1.0, 0.0, 0.0)
        self._poles_pub = self.create_publisher(JointState, '~/poles', DATA_QOS)
        self._sampled_pub = self.create_publisher(JointState, '~/sampled_poles', DATA_QOS)
        self._dominant_pub = self.create_publisher(JointState, '~/dominant', DATA_QOS)
        self._markers_pub = self.create_publisher(MarkerArray, '~/markers', MARKERS_QOS)
        self._diagnostics_pub = self.create_publisher(
            DiagnosticArray, topics.DIAGNOSTICS, DIAGNOSTICS_QOS)
        self._config_pub = ConfigPublisher(self)
        self._config_pub.publish(self._values)
        # Started by the first controller record that finds no model (not at start-up: the
        # loop, and its model node, may start seconds after this node).
        self._model_timer: Any = None
        self._model_config_sub = self.create_subscription(
            String, config_topic(self._model_node), shutdown_safe(self, self._on_model_config),
            CONFIG_QOS)
        self._model_parameters: Dict[str, Any] = {}
        self._controller_parameters: Optional[Dict[str, Any]] = None
        # The search runs in a worker process (seconds of simulation that would hold the GIL),
        # started now so that its imports are done when the first configuration comes.
        self._core_worker = GuardWorker(self.get_logger().warning)
        if float(self._values['step_margin_duration_s']) > 0.0:
            self._core_worker.start()
        self._step_margin = StepMarginWorker(
            lambda *args: self._core_worker.call('step_delay_margin', args,
                                                 timeout_s=STEP_MARGIN_TIMEOUT_S),
            self._on_step_margin_error)
        self._step_margin_period_s: Optional[float] = None
        self._controller_config_sub = self.create_subscription(
            String, config_topic(self._controller_node),
            shutdown_safe(self, self._on_controller_config), CONFIG_QOS)
        self._diagnostics_timer = self.create_timer(
            DIAGNOSTICS_PERIOD_S, shutdown_safe(self, self._on_diagnostics_timer),
            clock=self._steady)

        self._pending: List[Tuple[int, bytes]] = []
        self._last_published_ns: Optional[int] = None
        self._published = 0
        self._level = DiagnosticStatus.OK
        self._last_report: Optional[PoleReport] = None
        self._last_problem = ''
        self._last_lost_warn_s = -math.inf
        self._readers_released = False
        self._readers_wait_since_s: Optional[float] = None

        self._input_node = rclpy.create_node(
            f'_{self.get_name()}_input', namespace=self.get_namespace(), context=self.context,
            use_global_arguments=False, enable_rosout=False, start_parameter_services=False)
        self._input_topic = f'{self._controller_node}/state'
        self._controller_state_sub: Any = None
        self._input_gaps = SequenceGaps()
        # newest: the records between two takes are skipped by design, not lost
        self._newest = self._values['input_policy'] == 'newest'
        self._last_sequence: Optional[int] = None
        self._first: Optional[Tuple[bytes, Dict[str, Any]]] = None   # held for the readers
        self._lost_event: Any = None
        self._dds_lost = 0
        self._losses_pub = self.create_publisher(String, '~/losses', LOSSES_QOS)
        self._losses_sequence = 0
        self._losses_published: Optional[TopicLosses] = None
        self._last_input_s: Optional[float] = None   # monotonic time of the last record taken
        self._ages: Deque[float] = collections.deque(maxlen=DELAY_WINDOW)
        self._stamp_steps: Deque[int] = collections.deque(maxlen=101)
        self._last_stamp_ns: Optional[int] = None
        self._record_period_s: Optional[float] = None    # the model record's period_s
        self._zoh: Dict[float, Any] = {}
        self._margin_samples = math.nan
        self._margin_at: Optional[Tuple[int, float, float]] = None   # (stamp, k_p, k_v)
        self._last_sampled: Optional[SampledPoleReport] = None
        self._taken = 0
        # end_with_run: the loop's joint states topic, whether its publisher was seen, and
        # since when (monotonic s) it is gone with the input queue empty.
        self._loop_topic = self.resolve_topic_name(topics.JOINT_STATES.lstrip('/'))
        self._loop_seen = False
        self._idle_since_s: Optional[float] = None
        self.ended = False
        self._input_timer = self._make_input_timer()
        # The batch loop tests a flag, not Context.ok(), which takes a lock each time.
        self._running = True
        self.context.on_shutdown(self._on_context_shutdown)
        self.add_on_set_parameters_callback(self._on_validate_parameters)
        self.add_post_set_parameters_callback(self._on_parameters_set)
        # Last: everything above (publishers, subscriptions, discovery) at the start priority.
        self._lowered = False
        self._start_nice = 0
        self._left_checked_s = time.monotonic()
        if self._values['idle_priority']:
            self._lower_priority()

    def _on_context_shutdown(self) -> None:
        self._running = False

    def _make_input_timer(self) -> Any:
        return self.create_timer(float(self._values['input_period_s']),
                                 shutdown_safe(self, self._on_input_timer), clock=self._steady)

    def _lower_priority(self) -> None:
        # Linux: setpriority on "process" 0 sets the calling thread's nice value; the DDS
        # threads, created earlier, keep theirs. Not SCHED_IDLE: beside busy processes an idle
        # thread gets next to no CPU, so the monitor could neither start nor stop.
        if not hasattr(os, 'setpriority'):
            self.get_logger().info('idle_priority: thread priorities are not available here')
            return
        try:
            self._start_nice = os.getpriority(os.PRIO_PROCESS, 0)
            os.setpriority(os.PRIO_PROCESS, 0, LOW_PRIORITY_NICE)
            self._lowered = True
        except OSError as err:
            self.get_logger().warning(f'idle_priority: could not lower the priority: {err}')

    def _restore_priority(self) -> None:
        """
        Once the loop has left (or the node is destroyed): the start priority back, if allowed.

        Nothing is left to yield to, and beside busy processes a nice-19 thread gets about 1.5 %
        of a CPU: the records still queued (up to ten seconds of them) would take minutes. Raising
        the priority needs CAP_SYS_NICE or RLIMIT_NICE; without them the drain goes on at 19.
        """
        self._lowered = False
        try:
            os.setpriority(os.PRIO_PROCESS, 0, self._start_nice)
        except OSError:
            return
        if self.context.ok():
            self.get_logger().info('the analysis is back at its start priority')

    # -- parameters of this node -----------------------------------------------------------
    def _on_validate_parameters(self, params: List[Parameter]) -> SetParametersResult:
        reason = check_parameters(TABLE, params)
        return SetParametersResult(successful=reason is None, reason=reason or '')

    def _on_parameters_set(self, params: List[Parameter]) -> None:
        self._values = read_all(self, TABLE)
        self._period_ns = int(round(float(self._values['period_s']) * conv.NS_PER_S))
        self._submit_step_margin()
        if any(p.name == 'input_period_s' for p in params):
            self._input_timer.cancel()
            self.destroy_timer(self._input_timer)
            self._input_timer = self._make_input_timer()
        self._config_pub.publish(self._values, self._last_published_ns)

    def destroy_node(self) -> None:
        """Publish the final loss counts; end the step-margin search; destroy the input node."""
        if self._lowered:
            # the thread outlives the node in a process that goes on (a test, a composition)
            self._restore_priority()
        self._step_margin.stop()
        self._core_worker.close()
        if self.context.ok():
            self._publish_losses(final=True)
        if self._lost_event is not None:
            self._lost_event.destroy_when_not_in_use()
            self._lost_event = None
        self._input_node.destroy_node()
        super().destroy_node()

    # -- the model -------------------------------------------------------------------------
    def _on_model_config(self, msg: String) -> None:
        try:
            record = parse_config(msg.data)
            model = model_from_record(record.parameters, self._values)
        except (EbacError, ValueError, TypeError) as err:
            self.get_logger().error(f'could not use the model of {self._model_node}: {err}')
            if self._model is None:
                self._set_model(self._own_model, 'own parameters')
            return
        self._record_period_s = model_period_s(record.parameters)
        self._model_parameters = dict(record.parameters)
        self._set_model(model, config_topic(self._model_node))

    def _on_model_timeout(self) -> None:
        self._model_timer.cancel()
        if self._model is None:
            self._set_model(self._own_model, 'own parameters')
            self.get_logger().warning(
                f'no {config_topic(self._model_node)} within {MODEL_FETCH_TIMEOUT_S:g} s of the '
                'first controller record: using the own plant.*/drive.* parameters of this node')

    def _set_model(self, model: LoopModel, source: str) -> None:
        if self._model_source != source:
            self.get_logger().info(f'model from {source}')
        self._model = model
        self._model_source = source
        self._zoh.clear()
        self._margin_at = None
        self._submit_step_margin()
        pending, self._pending = self._pending, []
        for stamp_ns, state_raw in pending:
            self._analyze(stamp_ns, state_raw)

    # -- the step delay margin --------------------------------------------------------------
    def _on_controller_config(self, msg: String) -> None:
        try:
            self._controller_parameters = dict(parse_config(msg.data).parameters)
        except (EbacError, ValueError, TypeError) as err:
            self.get_logger().error(f'could not read {config_topic(self._controller_node)}: '
                                    f'{err}')
            return
        self._submit_step_margin()

    def _submit_step_margin(self) -> None:
        """Hand the configuration in force to the step-margin thread (when it is known)."""
        duration_s = float(self._values['step_margin_duration_s'])
        period_s = self._period_s()
        if (duration_s <= 0.0 or self._model is None or period_s is None
                or self._controller_parameters is None):
            return
        try:
            params = build_controller(self._controller_parameters)
            profile = build_profile(self._controller_parameters)
        except (EbacError, ValueError, TypeError, KeyError) as err:
            self._problem(DiagnosticStatus.WARN, f'no step delay margin: {err}')
            return
        substeps = self._model_parameters.get('substeps', 1)
        x0 = self._model_parameters.get('initial_state')
        x0 = [float(v) for v in x0] if isinstance(x0, (list, tuple)) and len(x0) == 4 else None
        substeps = int(substeps) if isinstance(substeps, int) and substeps > 0 else 1
        key = (repr(params), repr(profile), self._model_source,
               repr(sorted(self._model_parameters.items())), period_s, substeps, duration_s)
        self._step_margin.submit(key, (self._model, params, profile, period_s, substeps,
                                       duration_s, DELAY_MARGIN_CAP, x0))

    def _on_step_margin_error(self, err: Exception) -> None:
        self._problem(DiagnosticStatus.WARN, f'step delay margin failed: {err}')

    # -- samples ---------------------------------------------------------------------------
    def _subscribe_when_published(self) -> bool:
        """
        Subscribe to the controller's records once its publisher is in this node's graph.

        A reader created after its writer is known matches it at once; one created before may
        match it only after the writer has sent (a volatile reader misses that), while the
        writer's side, which joint_sim's start gate sees, has matched already.
        """
        if self._input_node.count_publishers(self._input_topic) == 0:
            return False
        # Never called: the input node is not spun; _on_input_timer takes the queue.
        sub = self._input_node.create_subscription(
            JointState, self._input_topic, _not_spun,
            MONITOR_NEWEST_QOS if self._newest else MONITOR_INPUT_QOS, raw=True)
        self._controller_state_sub = sub
        try:
            with sub.handle:
                self._lost_event = _rclpy.EventHandle(
                    sub.handle, QoSSubscriptionEventType.RCL_SUBSCRIPTION_MESSAGE_LOST)
        except UnsupportedEventTypeError:
            pass                                # an rmw without it: sequence numbers only
        return True

    def _readers_missing(self) -> bool:
        """
        Return whether the first report still waits for ``wait_for_readers`` readers.

        joint_sim's start gate sees a recorder's readers in its own graph; this node's writers
        may match them later (another process, another discovery), and what they publish
        before is lost to those readers. The records wait in the input queue meanwhile.
        """
        if self._readers_released:
            return False
        wanted = int(self._values['wait_for_readers'])
        have = min(self._poles_pub.get_subscription_count(),
                   self._dominant_pub.get_subscription_count())
        if have >= wanted:
            self._readers_released = True
            return False
        if self._readers_wait_since_s is None:
            self._readers_wait_since_s = time.monotonic()
        elif time.monotonic() - self._readers_wait_since_s > READERS_TIMEOUT_S:
            self._readers_released = True
            self._problem(DiagnosticStatus.WARN,
                          f'{have} of {wanted} readers of ~/poles and ~/dominant after '
                          f'{READERS_TIMEOUT_S:.0f} s; publishing anyway')
            return False
        return True

    def _on_input_timer(self) -> None:
        """Take the queued controller records, in arrival order (a bounded batch)."""
        sub = self._controller_state_sub
        if sub is None and not self._subscribe_when_published():
            return
        sub = self._controller_state_sub
        writers = sub.get_publisher_count()     # the numbers count with one publisher only
        if self._readers_missing():
            if self._newest and self._first is None:
                # A newest queue keeps nothing for later: hold the run's first record.
                with sub.handle:
                    self._first = sub.handle.take_message(sub.msg_type, sub.raw)
            return
        with sub.handle:
            if self._first is not None:
                first, self._first = self._first, None
                self._take(first[0], first[1], writers)
            for _ in range(BATCH_LIMIT):
                if not self._running:
                    return                     # shutting down: what is queued stays there
                taken = sub.handle.take_message(sub.msg_type, sub.raw)
                if taken is None:
                    break
                self._take(taken[0], taken[1], writers)
            else:
                return                         # a full batch: more may be queued
        if self._values['end_with_run']:
            self._end_when_drained()

    def _take(self, data: bytes, info: Dict[str, Any], writers: int) -> None:
        """Take one controller record: its state age, its sequence number, its report."""
        self._taken += 1
        self._idle_since_s = None
        now_s = self._last_input_s = time.monotonic()
        if self._lowered and now_s - self._left_checked_s > LEFT_CHECK_PERIOD_S:
            # behind at nice 19 (a batch takes seconds then): has the loop left?
            self._left_checked_s = now_s
            if self._loop_has_left():
                self._restore_priority()
        age_s = conv.state_age_s(data)
        if age_s == age_s:
            self._ages.append(age_s)
        sequence = info.get('publication_sequence_number') if writers == 1 else None
        if self._input_gaps.observe(sequence, writers) and not self._newest:
            self._warn_lost()
        self._on_controller_state_raw(data, sequence)

    def _loop_has_left(self) -> bool:
        """Return whether ``joint_states`` had a publisher and has none now."""
        if self.count_publishers(self._loop_topic):
            self._loop_seen = True
            return False
        return self._loop_seen

    def _end_when_drained(self) -> None:
        """
        End the node once the loop has left and every record it sent is answered.

        The loop is gone when ``joint_states`` has no publisher left (after one was seen); the
        records are all answered when the input queue stayed empty for END_SETTLE_S after
        that. The last reports are acknowledged by the readers (the recorder) before the
        context shuts down, so a launch that waits for this exit loses none of them.
        """
        if not self._loop_has_left():
            self._idle_since_s = None
            return
        if self._lowered:
            self._restore_priority()
        now_s = time.monotonic()
        if self._idle_since_s is None:
            self._idle_since_s = now_s
            return
        if now_s - self._idle_since_s < END_SETTLE_S:
            return
        self.ended = True
        self._publish_diagnostic(ended=True)
        self.get_logger().info(self._ended_line())
        flush_publishers(self, [self._poles_pub, self._dominant_pub, self._sampled_pub,
                                self._diagnostics_pub], END_FLUSH_TIMEOUT_S)
        self._running = False
        rclpy.try_shutdown(context=self.context)

    def _warn_lost(self) -> None:
        self._last_problem = (f'{self._input_gaps.missed} controller records lost (input '
                              'queue overflowed)')
        now_s = time.monotonic()
        if now_s - self._last_lost_warn_s >= LOST_WARN_PERIOD_S:
            self._last_lost_warn_s = now_s
            self.get_logger().warning(self._last_problem)

    def _on_controller_state_raw(self, data: bytes, sequence: Optional[int] = None) -> None:
        try:
            stamp_ns = conv.cdr_stamp_ns(data)
        except conv.MessageError:
            return
        # The step per record: records skipped (newest) or lost between two count as many.
        records = 1
        if sequence is not None and self._last_sequence is not None and \
                sequence > self._last_sequence:
            records = sequence - self._last_sequence
        self._last_sequence = sequence
        if self._last_stamp_ns is not None and 0 < stamp_ns - self._last_stamp_ns < 10 ** 9:
            self._stamp_steps.append((stamp_ns - self._last_stamp_ns) // records)
        self._last_stamp_ns = stamp_ns
        if not is_reported(stamp_ns, self._last_published_ns, self._period_ns):
            return
        self._last_published_ns = stamp_ns
        self._analyze(stamp_ns, data)

    def _analyze(self, stamp_ns: int, state_raw: bytes) -> None:
        if self._model is None:
            self._pending.append((stamp_ns, state_raw))
            del self._pending[:-PENDING_LIMIT]
            if self._model_timer is None:
                self._model_timer = self.create_timer(
                    MODEL_FETCH_TIMEOUT_S, shutdown_safe(self, self._on_model_timeout),
                    clock=self._steady)
            return
        try:
            msg = deserialize_message(state_raw, JointState)
            state = conv.state_msg_to_control_output(msg)
            x3, _x4 = conv.state_msg_link_state(msg)
        except conv.MessageError as err:
            self._problem(DiagnosticStatus.WARN, f'skipped the sample at {stamp_ns}: {err}')
            return
        self._publish_report(stamp_ns, float(state.k_p), float(state.k_v), x3)

    def _publish_report(self, stamp_ns: int, k_p: float, k_v: float, x3: float) -> None:
        assert self._model is not None
        try:
            report = analyze_poles(self._model, k_p, k_v, x3, str(self._values['pole_model']))
        except (EbacError, ArithmeticError, ValueError, RuntimeError) as err:
            self._problem(DiagnosticStatus.WARN, f'pole analysis failed at {stamp_ns}: {err}')
            return
        sampled = self._sampled_report(stamp_ns, k_p, k_v, x3)
        poles_msg, dominant_msg = conv.pole_report_to_msgs(report, stamp_ns)
        dominant_msg.name += list(topics.DOMINANT_SAMPLED_NAMES)
        dominant_msg.position = list(dominant_msg.position) + (
            [sampled.spectral_radius, float(sampled.delay_samples), self._margin_samples,
             self._step_margin.value]
            if sampled is not None else [math.nan] * len(topics.DOMINANT_SAMPLED_NAMES))
        self._poles_pub.publish(poles_msg)
        self._dominant_pub.publish(dominant_msg)
        if sampled is not None:
            self._sampled_pub.publish(conv.sampled_poles_msg(sampled.poles_z, stamp_ns))
        if self._markers_pub.get_subscription_count() > 0:
            self._markers_pub.publish(conv.pole_report_to_markers(report, stamp_ns))
        self._published += 1
        self._last_report = report
        self._last_sampled = sampled
        level = self._level_of(report, sampled)
        if level != self._level:
            self._level = level
            self._publish_diagnostic()

    def _period_s(self) -> Optional[float]:
        """Return the loop's sample period: the model record's, else the stamps' median step."""
        if self._record_period_s:
            return self._record_period_s
        if len(self._stamp_steps) >= 10:
            return float(sorted(self._stamp_steps)[len(self._stamp_steps) // 2]) * 1e-9
        return None

    def measured_delay_samples(self, period_s: float) -> int:
        """Return the command delay measured: p99 of the window's state ages, whole periods."""
        return measured_delay_samples(self._ages, period_s)

    def _sampled_report(self, stamp_ns: int, k_p: float, k_v: float,
                        x3: float) -> Optional[SampledPoleReport]:
        """Return the sampled loop's frozen poles at the measured delay (None: no period)."""
        period_s = self._period_s()
        if period_s is None or self._model is None:
            return None
        if period_s != self._step_margin_period_s:
            # The period is known now (from the stamps, without a model record).
            self._step_margin_period_s = period_s
            self._submit_step_margin()
        key = round(float(psi_of(x3)), PSI_DIGITS)
        zoh = self._zoh.get(key)
        if zoh is None:
            if len(self._zoh) >= ZOH_CACHE:
                self._zoh.clear()
            zoh = self._zoh[key] = frozen_zoh(self._model, key, period_s)
        last = self._margin_at
        due = (last is None or stamp_ns < last[0] or stamp_ns - last[0] >= MARGIN_PERIOD_NS
               or abs(k_p - last[1]) > MARGIN_RTOL * abs(last[1])
               or abs(k_v - last[2]) > MARGIN_RTOL * max(abs(last[2]), 1e-12))
        try:
            sampled = analyze_sampled(self._model, k_p, k_v, x3, period_s,
                                      self.measured_delay_samples(period_s),
                                      with_margin=due, zoh=zoh)
        except (EbacError, ArithmeticError, ValueError, RuntimeError) as err:
            self._problem(DiagnosticStatus.WARN, f'sampled analysis failed at {stamp_ns}: {err}')
            return None
        if due:
            self._margin_samples = sampled.delay_margin_samples
            self._margin_at = (stamp_ns, k_p, k_v)
        return sampled

    # -- diagnostics -----------------------------------------------------------------------
    def _level_of(self, report: PoleReport, sampled: Optional[SampledPoleReport]) -> bytes:
        margin = report.margin_rad_s
        if not math.isfinite(margin) or margin < 0.0:
            return DiagnosticStatus.ERROR
        if sampled is not None:
            delay = sampled.delay_samples
            # The frozen margin (of this operating point) and the step's (of the whole
            # transient): nan, while the step's is computed, compares False.
            least = min(self._margin_samples, self._step_margin.value,
                        key=lambda m: m if not math.isnan(m) else math.inf)
            if not sampled.stable or delay >= least:
                return DiagnosticStatus.ERROR
            if 2 * delay >= least:
                return DiagnosticStatus.WARN
        if margin < float(self._values['warn_margin_rad_s']):
            return DiagnosticStatus.WARN
        return DiagnosticStatus.OK

    def _problem(self, level: bytes, message: str) -> None:
        self._last_problem = message
        self.get_logger().warning(message, throttle_duration_sec=1.0)

    def _on_diagnostics_timer(self) -> None:
        self._publish_losses(final=False)
        self._publish_diagnostic()

    def losses(self) -> TopicLosses:
        """Return the loss counts of the controller records so far."""
        event = self._lost_event
        if event is not None:
            with event:
                status = event.take_event()
            if status is not None:
                self._dds_lost = int(status.total_count)
        gaps = self._input_gaps
        if self._newest:     # skipped by design: the input is not meant to be complete
            return TopicLosses(received=gaps.received, missed=0, dds_lost=0,
                               unchecked=gaps.unchecked)
        return TopicLosses(received=gaps.received, missed=gaps.missed, dds_lost=self._dds_lost,
                           unchecked=gaps.unchecked)

    def _publish_losses(self, final: bool) -> None:
        """Publish a ``~/losses`` record when the counts changed (always when ``final``)."""
        counts = self.losses()
        if not final and counts == self._losses_published:
            return
        self._losses_published = counts
        record = LossRecord(node=self.get_fully_qualified_name(),
                            sequence=self._losses_sequence, final=final,
                            topics={self._input_topic: counts})
        self._losses_sequence += 1
        self._losses_pub.publish(String(data=losses_text(record)))

    def _ended_line(self) -> str:
        """Return what the monitor says at the loop's end: records taken, reports, losses."""
        return (f'the loop has ended: {self._taken} records taken, {self._published} reports '
                'published, ' + (f'{self._skipped_records()} skipped' if self._newest
                                 else f'{self._lost_records()} lost'))

    def _skipped_records(self) -> int:
        """Return the records not taken (newest), from the writer's first (numbered 1) on."""
        gaps = self._input_gaps
        if gaps.unchecked or self._last_sequence is None:
            return gaps.missed
        return max(0, self._last_sequence - gaps.received)

    def _lost_records(self) -> int:
        """Return the controller records lost on the way (none with input_policy newest)."""
        return 0 if self._newest else self._input_gaps.missed

    def _input_silence_s(self) -> float:
        """Return the wall time since the last controller record was taken (0 before any)."""
        if self._last_input_s is None:
            return 0.0
        return time.monotonic() - self._last_input_s

    def _publish_diagnostic(self, ended: bool = False) -> None:
        report = self._last_report
        level = self._level
        silence_s = self._input_silence_s()
        lost = self._lost_records()
        if ended:
            message = self._ended_line()
        elif silence_s > float(self._values['input_timeout_s']):
            # The last poles describe a loop that is not heard from: say so, not 'stable'.
            level = DiagnosticStatus.STALE
            message = (f'no controller record for {silence_s:.1f} s (input_timeout_s '
                       f'{float(self._values["input_timeout_s"]):g}); the last report is of the '
                       'sample at the header stamp')
        elif report is None:
            message = 'no sample yet'
        else:
            d = report.dominant
            where = {DiagnosticStatus.OK: 'stable', DiagnosticStatus.WARN: 'margin below '
                     f'{float(self._values["warn_margin_rad_s"]):g} rad/s or the measured delay '
                     'over half the delay margin',
                     DiagnosticStatus.ERROR: 'a pole in the right half plane, or the sampled '
                     'loop unstable at the measured delay'}[level]
            message = (f'{where}: margin {report.margin_rad_s:.4g} rad/s, dominant zeta '
                       f'{d.zeta:.3f}, wn {d.wn_rad_s:.4g} rad/s')
            sampled = self._last_sampled
            if sampled is not None:
                message = (f'{message}; sampled loop: |z| max {sampled.spectral_radius:.6f} at '
                           f'the measured delay of {sampled.delay_samples} samples, delay margin '
                           f'{self._margin_samples:g} samples here and '
                           f'{self._step_margin.value:g} for the step')
        status = DiagnosticStatus(level=level, name=status_name(self, 'dynamic poles'),
                                  message=message, hardware_id=hardware_id(self))
        status.values = [
            KeyValue(key='level', value=_LEVEL_WORDS.get(level, '?')),
            KeyValue(key='published', value=str(self._published)),
            KeyValue(key='lost_controller_records', value=str(lost)),
            KeyValue(key='dds_lost_controller_records',
                     value='0' if self._newest else str(self._dds_lost)),
            KeyValue(key='skipped_controller_records',
                     value=str(self._skipped_records() if self._newest else 0)),
            KeyValue(key='input_policy', value=str(self._values['input_policy'])),
            KeyValue(key='records_taken', value=str(self._taken)),
            KeyValue(key='ended', value='true' if ended else 'false'),
            KeyValue(key='model_source', value=self._model_source or 'pending'),
            KeyValue(key='controller_node', value=self._controller_node),
            KeyValue(key='pole_model', value=str(self._values['pole_model'])),
            KeyValue(key='last_problem', value=self._last_problem),
            KeyValue(key='input_silence_s', value=f'{silence_s:.3f}'),
            KeyValue(key='step_margin_samples', value=f'{self._step_margin.value:g}'),
        ]
        if report is not None:
            status.values.append(KeyValue(key='margin_rad_s', value=f'{report.margin_rad_s:g}'))
        array = DiagnosticArray(status=[status])
        last_ns = self._last_published_ns
        array.header.stamp = (conv.ns_to_stamp(last_ns) if last_ns is not None
                              else self.get_clock().now().to_msg())
        self._diagnostics_pub.publish(array)


def _not_spun(data: bytes) -> None:
    raise AssertionError('the input node is never spun')


def main(args: Optional[List[str]] = None) -> int:
    """Run the node until a signal or shutdown; exit code 2 on bad parameters."""
    return run_node(NODE_NAME, DpmMonitor, args=args)


if __name__ == '__main__':
    sys.exit(main())
