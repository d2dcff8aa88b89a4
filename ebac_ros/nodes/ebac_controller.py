"""
The E-BAC controller: node ``/ebac_controller``.

One :func:`ebac_ros.core.evaluate_sample` per cycle (eqs. 6-11), then the command, ``~/state``
(the evaluation and the cycle's timing: state age, execution time, periodicity, dropped count)
and the latched ``~/config``. Read-update-write, as ros2_control: a cycle answers the newest
joint state queued and counts the older ones as dropped; one older than ``max_state_age_s``
gets the safe command. Parameter sets are validated on set and swapped in as one object after.
The stability guard (:mod:`ebac_ros.core.guard`) refuses gains that make the sampled loop
unstable at the delay measured, in a worker process (``nodes/guard_worker.py``). The step
counts from the run's first sample (``core/reference.py``); ``feedback_joints``: one E-BAC each.

Faults never stop the node: a malformed, stale or too old joint state gets the safe command 0.0
and a diagnostic, an error equation without a real root the fixed-gain law for that sample.
"""

import collections
import dataclasses
from dataclasses import dataclass
import math
import sys
import time
from typing import Any, Callable, Deque, Dict, List, Optional, Tuple

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from ebac_ros.core import EbacParams, evaluate_sample_or_fixed, LoopModel, StepProfile
from ebac_ros.core.errors import EbacError, EbacValueError
from ebac_ros.core.guard import find_unstable_point, GuardFinding
from ebac_ros.core.reference import RunReference
from ebac_ros.core.sampled import measured_delay_samples
from ebac_ros.nodes import conversions as conv
from ebac_ros.nodes.entry import (flush_publishers, hardware_id, run_node, shutdown_safe,
                                  status_name)
from ebac_ros.nodes.guard_worker import GuardWorker
from ebac_ros.nodes.param_thread import ParameterThread
from ebac_ros.nodes.params import (check_parameters, ConfigPublisher, merged_values, read_all,
                                   TableParameters)
from ebac_ros.nodes.qos import (COMMAND_QOS, CONFIG_QOS, CONTROL_INPUT_QOS, DATA_QOS,
                                DIAGNOSTICS_QOS)
from ebac_ros.preset import build_controller, build_profile, model_from_record, PARAMETERS
from ebac_ros.wire import losses, topics
from ebac_ros.wire.config import config_topic, full_node_name, model_period_s, parse_config
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray, String

NODE_NAME = 'ebac_controller'
TABLE = PARAMETERS[NODE_NAME]

DIAGNOSTICS_PERIOD_S = 1.0
STALENESS_TICKS = 4
EVENT_DIAGNOSTICS_MIN_S = 0.2
#: A state age beyond this (s) means the stamps are not on this node's clock (e.g. simulated
#: stamps read with the wall clock): ages are then not judged, and the node says so once.
CLOCK_MISMATCH_S = 1e5
#: Cycles whose state ages and periods the stability guard's delay and period come from.
GUARD_WINDOW = 1000
#: Joint states read whose stamps tell a flood: when more states arrived (the ones drained
#: unread too) than twice the model's periods that the last this many span, a state less than
#: half a period after the last one answered is not answered (a late tick of the joint moves
#: one stamp; the states of a stall span their periods).
FLOOD_WINDOW = 10
#: Parameters whose change the stability guard judges (the gains, the laws, the range).
GUARDED = frozenset({'law', 'alpha', 'beta', 'k_pf', 'k_vf', 'kp_law', 'kv_law', 'step_initial',
                     'step_final', 'stability_guard', 'guard_error_range', 'guard_delay_s'})


@dataclass(frozen=True)
class ControllerConfig:
    """Everything a sample needs, swapped as one object when parameters change."""

    params: EbacParams
    fallback: EbacParams
    profile: StepProfile
    use_profile: bool
    n_joints: int
    feedback: Tuple[str, ...]
    #: The parameter values it was built from (its ~/config record).
    values: Dict[str, Any]
    #: The YAML of that record but its sequence and stamp (ConfigPublisher.body), made where
    #: the change is accepted; '' = not made yet.
    record_body: str = ''


def guard_inputs(values: Any) -> Tuple[EbacParams, float, float]:
    """Return the gains, the reference and the error range E the guard judges ``values`` at."""
    reference = float(values['step_final'])
    error_range = float(values['guard_error_range']) or abs(
        reference - float(values['step_initial']))
    return build_controller(values), reference, error_range


def guard_finding(model: LoopModel, values: Any, period_s: Optional[float] = None,
                  delay_samples: int = 0) -> Optional[GuardFinding]:
    """Return where the gains of ``values`` make the loop unstable, or None (core/guard.py)."""
    return find_unstable_point(model, *guard_inputs(values), period_s=period_s,
                               delay_samples=delay_samples)


def feedback_joints(values: Any) -> Tuple[str, ...]:
    """
    Return the feedback joint of each E-BAC: ``feedback_joints``, or ``[feedback_joint]``.

    Raises ``EbacValueError`` when ``feedback_joints`` is set but does not pair with ``joints``.
    """
    listed = tuple(str(j) for j in values['feedback_joints'])
    if listed == ('',):
        return (str(values['feedback_joint']),)
    joints = tuple(values['joints'])
    if (len(listed) > 1 and len(listed) != len(joints)) or '' in listed:
        raise EbacValueError('feedback_joints', f'{list(listed)} does not pair with joints '
                             f'{list(joints)}: give one non-empty feedback joint per joint '
                             "(or [''] for [feedback_joint])")
    return listed


def build_config(values: Any) -> ControllerConfig:
    """Return the configuration of parameter values (raises EbacValueError naming one)."""
    params = build_controller(values)
    return ControllerConfig(params=params, fallback=params.with_changes(law='fixed'),
                            profile=build_profile(values),
                            use_profile=values['reference_source'] == 'profile',
                            n_joints=len(values['joints']), feedback=feedback_joints(values),
                            values=dict(values))


class EbacController(TableParameters, Node):
    """Node ``/ebac_controller``: one E-BAC evaluation per joint state."""

    parameter_table = TABLE

    def __init__(self, **kwargs: Any) -> None:
        # The parameter services run on their own thread (ParameterThread, below).
        kwargs['start_parameter_services'] = False
        super().__init__(NODE_NAME, **kwargs)  # declares TABLE, reads it into self._values
        if not self._values['joints']:
            raise EbacError('joints: needs at least one joint to command')
        self._config = build_config(self._values)
        feedback = self._config.feedback
        self._feedback_joint = feedback[0]
        self._reference = float(self._values['step_initial'])
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        # Ages are taken on the node clock: simulated time under use_sim_time (a lockstep
        # /clock never runs ahead of the samples), else the system clock the stamps use.
        self._sim_time = bool(self.get_parameter('use_sim_time').value)
        self._run_reference = RunReference(self._config.profile,
                                           stamps_are_run_time=self._sim_time)

        # Relative to the node's namespace (two arms, two loops): /<ns>/effort_controller/...;
        # ros2_control's names are a remap away (-r effort_controller/commands:=...).
        self._command_pub = self.create_publisher(
            Float64MultiArray, topics.relative(topics.COMMANDS), COMMAND_QOS)
        self._state_pub = self.create_publisher(JointState, '~/state', DATA_QOS)
        self._diagnostics_pub = self.create_publisher(
            DiagnosticArray, topics.DIAGNOSTICS, DIAGNOSTICS_QOS)
        # Bytes in and out on the loop's topics (conversions: the CDR layouts and why).
        # One E-BAC (the contract's single joint) or one per feedback joint, each its own path.
        self._on_sample = self._on_joint_state if len(feedback) == 1 else self._on_joint_states
        self._sample_callback = shutdown_safe(self, self._on_sample)
        self._joint_state_sub: Optional[Any] = self.create_subscription(
            JointState, topics.relative(topics.JOINT_STATES),
            shutdown_safe(self, self._on_subscribed_sample),
            CONTROL_INPUT_QOS, raw=True)
        # States lost before this node took them (its queue overflowed while the process was
        # starved): not answered, so counted as dropped too. From the writer's sequence numbers
        # of the states the node takes itself (the executor's one comes without them).
        self._state_gaps = losses.SequenceGaps()
        # The composed loop takes each command back by a call too (send_commands_to).
        self._command_sink: Optional[Callable[[bytes], Any]] = None
        self._feedback_reader = conv.FeedbackReader(self._feedback_joint)
        self._feedbacks_reader = conv.FeedbacksReader(feedback)
        self._reference_sub = self.create_subscription(
            Float64, '~/reference', shutdown_safe(self, self._on_reference), COMMAND_QOS)
        self._config_pub = ConfigPublisher(self)
        self._config_pub.publish(_record(self._values))
        self._announced = self._config
        self._model: Optional[LoopModel] = None
        self._model_period_s: Optional[float] = None
        self._model_record: Dict[str, Any] = {}
        # The last cycles' state ages and periods: the delay and period the guard judges at.
        self._recent: Deque[Tuple[float, float]] = collections.deque(maxlen=GUARD_WINDOW)
        # The loop's two topics as resolved (namespace, remaps): each must have one writer.
        self._loop_topics = (self._command_pub.topic_name,
                             self.resolve_topic_name(topics.relative(topics.JOINT_STATES)))
        self._foreign_writers = ''
        self._model_topic = config_topic(full_node_name(self.get_namespace(),
                                                        str(self._values['model_node'])))
        self._guard_refusals = 0
        self._guard_worker = GuardWorker(self.get_logger().warning)
        if self._values['stability_guard']:
            self._guard_worker.start()      # its imports run while the session starts
        self._model_sub = self.create_subscription(
            String, self._model_topic, shutdown_safe(self, self._on_model_config), CONFIG_QOS)
        # On the node clock: under use_sim_time, staleness is measured in sim time, so a
        # lockstep simulator that waits is not mistaken for one that stopped. The timer counts
        # the samples between its ticks, so a sample costs no clock read.
        self._staleness_timer = self._make_staleness_timer()
        self._diagnostics_timer = self.create_timer(
            DIAGNOSTICS_PERIOD_S, shutdown_safe(self, self._on_diagnostics_timer),
            clock=self._steady)

        self._dropped = 0
        self._too_old = 0
        # Flood guard: (stamp, states received so far) of the last FLOOD_WINDOW states read,
        # the stamp of the last one answered, and the states not answered (came too fast).
        self._flood_window: Deque[Tuple[int, int]] = collections.deque(maxlen=FLOOD_WINDOW)
        self._last_answered_ns: Optional[int] = None
        self._flooded = 0
        self._half_period_ns = 0       # 0 = no period known (no model record): no guard
        self._ages_ok = True
        self._last_cycle_ns = 0
        self._last_stamp_ns = 0
        self._window: List[Tuple[float, float, float]] = []   # (age, execution, period) in s
        self._timing: Dict[str, float] = {}
        self._received = 0
        self._received_at_tick = 0
        self._idle_ticks = 0
        self._stale = False
        self._samples = 0
        self._malformed = 0
        self._fallbacks = 0
        self._stale_commands = 0
        self._reported = (0, 0, 0, 0)
        self._flooded_reported = 0
        self._last_problem = ''
        self._last_event_diag_s = -math.inf

        self.add_on_set_parameters_callback(self._on_validate_parameters)
        self.add_post_set_parameters_callback(self._on_parameters_set)
        self._request_judged = False
        self._parameter_thread = ParameterThread(self)
        self._judge_set_requests_whole()
        p = self._config.params
        self.get_logger().info(
            f'law {p.law}: K_p {p.kp_law} (K_pf {p.k_pf:g}, alpha {p.alpha:g}), K_v {p.kv_law} '
            f'(K_vf {p.k_vf:g}, beta {p.beta:g}); feedback {", ".join(feedback)}'
            + (f' (one E-BAC each, commanding {", ".join(self._values["joints"])})'
               if len(feedback) > 1 else ''))

    # -- parameters ------------------------------------------------------------------------
    def _on_validate_parameters(self, params: List[Parameter]) -> SetParametersResult:
        reason = check_parameters(TABLE, params)
        if reason is None:
            values = merged_values(self._values, params)
            try:
                build_config(values)
            except EbacError as err:
                reason = str(err)
            else:
                reason = self._guard_reason(params, values)
        return SetParametersResult(successful=reason is None, reason=reason or '')

    def _judge_set_requests_whole(self) -> None:
        """
        Make the ``SetParameters`` service judge a request's gains together.

        rclpy's service sets the parameters of a request one by one, so two gains that are each
        safe but unstable together would get the first accepted. The guard judges the request
        as a whole first and refuses all of it; a request it accepts whose every parameter is
        valid is then applied at once (one change of the loop's configuration, one ``~/config``
        record), else parameter by parameter, unjudged, as rclpy does.
        """
        service = self._parameter_thread.service('set_parameters')
        per_parameter = service.callback

        def judged(request: Any, response: Any) -> Any:
            return self._on_set_parameters_request(per_parameter, request, response)
        service.callback = judged

    def _on_set_parameters_request(self, per_parameter: Any, request: Any, response: Any) -> Any:
        params = [Parameter.from_parameter_msg(p) for p in request.parameters]
        if len(params) < 2 or not any(p.name in GUARDED for p in params):
            return per_parameter(request, response)
        valid = [p for p in params if self._valid_alone(p)]
        reason = self._guard_reason(valid, merged_values(self._values, valid))
        if reason is not None:
            response.results = [SetParametersResult(successful=False, reason=reason)
                                for _ in params]
            return response
        self._request_judged = True
        try:
            if len(valid) == len(params):
                try:
                    whole = self.set_parameters_atomically(params)
                except (ParameterException, TypeError, ValueError):
                    whole = SetParametersResult(successful=False)
                if whole.successful:
                    response.results = [SetParametersResult(successful=True) for _ in params]
                    return response
            return per_parameter(request, response)
        finally:
            self._request_judged = False

    def _valid_alone(self, param: Parameter) -> bool:
        if check_parameters(TABLE, [param]) is not None:
            return False
        try:
            build_config(merged_values(self._values, [param]))
        except EbacError:
            return False
        return True

    def _guard_reason(self, params: List[Parameter], values: Any) -> Optional[str]:
        """Return why the guard refuses the candidate ``values``, or None."""
        names = [p.name for p in params if p.name in GUARDED]
        if not names or not values['stability_guard'] or self._request_judged:
            return None
        label = ', '.join(names)
        if self._model is None:
            reason = (f'{label}: refused by the stability guard: no model of the loop yet (no '
                      f'{self._model_topic} record); set stability_guard to false to set '
                      'gains unjudged')
        else:
            finding = self._guard_worker.judge(self._model, *guard_inputs(values),
                                               *self._guard_delay(values))
            if finding is None:
                return None
            reason = f'{label}: refused by the stability guard: {finding.describe()}'
        self._guard_refusals += 1
        self.get_logger().warning(reason)
        return reason

    def _guard_delay(self, values: Any) -> Tuple[Optional[float], int]:
        """
        Return the (period_s, delay_samples) the guard judges the sampled loop at.

        The period is the model record's ``period_s``, else the median period of the last
        cycles (None: not known, the continuous loop is judged). The delay is the p99 state age
        of the last cycles in whole periods, at least ``guard_delay_s``.
        """
        recent = list(self._recent)
        period_s = self._model_period_s
        if period_s is None:
            periods = sorted(p for _, p in recent if p == p and p > 0.0)
            period_s = periods[len(periods) // 2] if len(periods) >= 10 else None
        if period_s is None:
            return None, 0
        return period_s, measured_delay_samples([a for a, _ in recent], period_s,
                                                float(values['guard_delay_s']))

    def destroy_node(self) -> None:
        """Stop the parameter thread; let readers acknowledge the last commands and states."""
        self._parameter_thread.close()
        self._guard_worker.close()
        flush_publishers(self, [self._command_pub, self._state_pub])
        super().destroy_node()

    def _on_model_config(self, msg: String) -> None:
        try:
            record = parse_config(msg.data)
            model = model_from_record(record.parameters)
        except (EbacError, ValueError, TypeError) as err:
            self.get_logger().error(f'stability guard: could not use {self._model_topic}: '
                                    f'{err}')
            return
        if self._model is not None and record.stamp_ns == 0:
            # The model node was reset (joint_sim's ~/reset): the run starts again.
            self._run_reference.reset()
        if self._model is not None and record.parameters == self._model_record:
            # The same model again (a reset, a parameter set of the model node): judged already.
            # The sampled judgement takes a matrix exponential per grid point, tens of ms that
            # would hold the loop thread (a 90 ms hold after a reset, open loop, was measured).
            return
        if self._model is None:
            self.get_logger().info(f'stability guard: model from {self._model_topic} '
                                   f'({record.node or "?"}, plant.model '
                                   f'{record.parameters.get("plant.model", "?")})')
        self._model = model
        self._model_record = record.parameters
        self._model_period_s = model_period_s(record.parameters)
        self._half_period_ns = (int(self._model_period_s * 0.5e9) if self._model_period_s
                                else 0)
        # The gains in effect are judged too: the guard cannot refuse them, but it can say so.
        # Once per model, on the executor thread (before the run: joint_sim publishes its model
        # when it starts), not by the worker (its start).
        finding = guard_finding(model, self._values, *self._guard_delay(self._values)) \
            if self._values['stability_guard'] else None
        if finding is not None:
            self._event_diagnostic(DiagnosticStatus.ERROR, 'stability guard: the gains in '
                                   f'effect are unstable on this model: {finding.describe()}')

    def _on_parameters_set(self, params: List[Parameter]) -> None:
        # On the parameter thread: the loop takes self._config once per sample, so a change is
        # one reference replaced (a new state_timeout_s is taken up by the staleness timer).
        values = read_all(self, TABLE)
        config = dataclasses.replace(build_config(values),
                                     record_body=self._config_pub.body(_record(values)))
        self._values = values
        self._config = config
        self._run_reference.set_profile(config.profile)
        self.get_logger().info(
            'parameters set: ' + ', '.join(f'{p.name} = {p.value!r}' for p in params))

    # -- samples ---------------------------------------------------------------------------
    def _on_reference(self, msg: Float64) -> None:
        if math.isfinite(msg.data):
            self._reference = float(msg.data)
        else:
            self._event_diagnostic(DiagnosticStatus.WARN,
                                   f'ignored non-finite reference {msg.data}')

    def _on_subscribed_sample(self, data: bytes) -> None:
        """
        Answer the newest joint state queued; count the older ones as dropped.

        The executor hands over one message; whatever else the subscription holds by now is
        newer, so it is taken too and only the last one is answered (read-update-write). In
        lockstep one sample is in flight at a time, so every sample is answered.
        """
        sub = self._joint_state_sub
        self._state_gaps.unnumbered()          # the executor's state: no sequence number
        if sub is not None:
            writers = -1
            with sub.handle:
                while True:
                    taken = sub.handle.take_message(sub.msg_type, True)
                    if taken is None:
                        break
                    data = taken[0]
                    self._dropped += 1
                    self._received += 1
                    if writers < 0:
                        writers = sub.get_publisher_count()
                    # Lost before this one: never seen, so counted as dropped too.
                    self._dropped += self._state_gaps.observe(
                        taken[1].get('publication_sequence_number'), writers)
        self._on_sample(data)

    def _read_sample(self, config: ControllerConfig, reader: Any, data: bytes) -> Any:
        """
        Return (stamp_ns, x3, x4, stats) of a joint state, or None (safe command sent).

        None for a malformed state and for one older than ``max_state_age_s``. ``stats`` are
        the cycle's age, start (ns, monotonic) and periodicity; the reference follows with
        :meth:`_reference_of` once x3 is known.
        """
        start_ns = time.perf_counter_ns()
        period_s = (start_ns - self._last_cycle_ns) * 1e-9 if self._last_cycle_ns else math.nan
        self._last_cycle_ns = start_ns
        self._received += 1
        try:
            sample = reader.read(data)
        except conv.MessageError as err:
            self._malformed += 1
            self._publish_safe()
            self._event_diagnostic(DiagnosticStatus.WARN,
                                   f'malformed joint state, command 0.0: {err}')
            return None
        stamp_ns = sample[0]
        if self._half_period_ns and self._flooded_out(stamp_ns):
            return None
        if self._sim_time:
            # Simulated time: the period kept is the samples' own (a lockstep joint waits for
            # its command, so a wall-clock pause is no delay of the loop).
            last_ns, self._last_stamp_ns = self._last_stamp_ns, stamp_ns
            period_s = (stamp_ns - last_ns) * 1e-9 if 0 < stamp_ns - last_ns < 10 ** 9 \
                else math.nan
        now_ns = self.get_clock().now().nanoseconds if self._sim_time else time.time_ns()
        age_s = (now_ns - stamp_ns) * 1e-9
        if abs(age_s) > CLOCK_MISMATCH_S:
            if self._ages_ok:
                self._ages_ok = False
                self.get_logger().warning(
                    f'joint state stamps are {age_s:.3g} s from the clock of this node '
                    '(simulated stamps without use_sim_time?): state ages are not judged')
            age_s = math.nan
        elif age_s > float(self._values['max_state_age_s']):
            self._too_old += 1
            self._dropped += 1            # not answered either: dropped_states counts both
            self._publish_safe()
            self._event_diagnostic(
                DiagnosticStatus.WARN, f'joint state {age_s * 1e3:.1f} ms old (max_state_age_s '
                f'{float(self._values["max_state_age_s"]):g}): command 0.0')
            return None
        if config is not self._announced:
            # The record of a change carries the first sample it acts on.
            self._announced = config
            self._config_pub.publish_body(
                config.record_body or self._config_pub.body(_record(config.values)), stamp_ns)
        return (*sample, (age_s, start_ns, period_s))

    def _flooded_out(self, stamp_ns: int) -> bool:
        """
        Return True for a joint state of a flood that is not answered (counted as dropped).

        Joint states at many times the model's rate (a second publisher, a misconfigured
        joint) would make the controller command at their rate: within a flood it answers
        one per half period of the samples' stamps at most and counts the others.
        """
        window = self._flood_window
        window.append((stamp_ns, self._received))
        last = self._last_answered_ns
        half_ns = self._half_period_ns
        if (last is not None and 0 <= stamp_ns - last < half_ns and len(window) == FLOOD_WINDOW
                and (window[-1][1] - window[0][1]) * half_ns > window[-1][0] - window[0][0]):
            self._flooded += 1
            self._dropped += 1
            return True
        self._last_answered_ns = stamp_ns
        return False

    def _reference_of(self, config: ControllerConfig, stamp_ns: int, x3: float) -> float:
        if not config.use_profile:
            return self._reference
        reference = self._run_reference
        k_p_zero = (config.params.kp.value_at(0.0, config.params.k_pf, config.params.alpha)
                    if reference.pending == 'resume' else 0.0)
        return reference.value(stamp_ns, x3, k_p_zero)

    def _cycle_stats(self, stats: Tuple[float, int, float]) -> Tuple[float, float, float, float]:
        """Return the record's statistics (STATE_STATS_NAMES) of a cycle that ends now."""
        age_s, start_ns, period_s = stats
        execution_s = (time.perf_counter_ns() - start_ns) * 1e-9
        self._window.append((age_s, execution_s, period_s))
        self._recent.append((age_s, period_s))
        return (age_s, execution_s, period_s, float(self._dropped))

    def _evaluation_failed(self, err: Exception) -> None:
        self._publish_safe()
        self._event_diagnostic(DiagnosticStatus.ERROR, f'evaluation failed, command 0.0: {err}')

    def _fixed_gains_used(self, stamp_ns: int) -> None:
        self._event_diagnostic(DiagnosticStatus.WARN, 'fixed gains for the sample at '
                               f'{stamp_ns * 1e-9:.6f} s: e = r - K_p(e) x3 has no real root')

    def _on_joint_state(self, data: bytes) -> None:
        config = self._config
        sample = self._read_sample(config, self._feedback_reader, data)
        if sample is None:
            return
        stamp_ns, x3, x4, stats = sample
        r = self._reference_of(config, stamp_ns, x3)
        try:
            out, fixed = evaluate_sample_or_fixed(config.params, r, x3, x4, config.fallback)
        except (EbacError, ArithmeticError, ValueError) as err:
            self._evaluation_failed(err)
            return
        if fixed:
            self._fallbacks += 1
            self._fixed_gains_used(stamp_ns)
        self._publish_command(float(out.v), config.n_joints)
        self._state_pub.publish(conv.control_output_to_state_bytes(
            out, stamp_ns, x3, x4, self._cycle_stats(stats)))
        self._samples += 1

    def _on_joint_states(self, data: bytes) -> None:
        """One E-BAC per feedback joint, all on one joint state (``feedback_joints``)."""
        config = self._config
        sample = self._read_sample(config, self._feedbacks_reader, data)
        if sample is None:
            return
        stamp_ns, x3s, x4s, stats = sample
        r = self._reference_of(config, stamp_ns, x3s[0])
        outputs = []
        fixed_any = False
        try:
            for x3, x4 in zip(x3s, x4s):
                out, fixed = evaluate_sample_or_fixed(config.params, r, x3, x4, config.fallback)
                outputs.append(out)
                if fixed:
                    self._fallbacks += 1
                    fixed_any = True
        except (EbacError, ArithmeticError, ValueError) as err:
            self._evaluation_failed(err)
            return
        if fixed_any:
            self._fixed_gains_used(stamp_ns)
        self._send_command(conv.command_bytes([float(out.v) for out in outputs]))
        self._state_pub.publish(conv.control_output_to_state_bytes(
            outputs[0], stamp_ns, x3s[0], x4s[0], self._cycle_stats(stats)))
        self._samples += 1

    def _publish_command(self, v: float, n_joints: int) -> None:
        self._send_command(conv.command_bytes(_command_values(v, n_joints)))

    def _send_command(self, data: bytes) -> None:
        self._command_pub.publish(data)
        if self._command_sink is not None:
            self._command_sink(data)

    def take_samples_directly(self) -> Callable[[bytes], None]:
        """
        Stop subscribing to /joint_states; return the callable that takes them instead.

        The composed loop hands each joint state over by a call on its loop thread; the
        command goes back through :meth:`send_commands_to` (and is still published).
        """
        if self._joint_state_sub is not None:
            self.destroy_subscription(self._joint_state_sub)
            self._joint_state_sub = None
        return self._sample_callback

    def send_commands_to(self, sink: Callable[[bytes], Any]) -> None:
        """Hand every command to ``sink`` by a call as well as publishing it."""
        self._command_sink = sink

    def _publish_safe(self) -> None:
        self._publish_command(0.0, self._config.n_joints)

    def _make_staleness_timer(self) -> Any:
        self._staleness_timeout_s = float(self._values['state_timeout_s'])
        return self.create_timer(self._staleness_timeout_s / STALENESS_TICKS,
                                 shutdown_safe(self, self._on_staleness_timer))

    def _on_staleness_timer(self) -> None:
        if float(self._values['state_timeout_s']) != self._staleness_timeout_s:
            # A new state_timeout_s: the timer is replaced here, on the thread that spins it.
            self._staleness_timer.cancel()
            self.destroy_timer(self._staleness_timer)
            self._staleness_timer = self._make_staleness_timer()
            return
        # Stale after STALENESS_TICKS + 1 ticks without a joint state: between 1 and
        # 1 + 1/STALENESS_TICKS state_timeout_s after the last one.
        if self._received != self._received_at_tick or self._received == 0:
            self._received_at_tick = self._received
            self._idle_ticks = 0
            self._stale = False
            return
        self._idle_ticks += 1
        if self._idle_ticks <= STALENESS_TICKS:
            return
        self._publish_safe()
        self._stale_commands += 1
        if not self._stale:
            self._stale = True
            self._run_reference.resume()       # the next state starts the run anew
            timeout_s = float(self._values['state_timeout_s'])
            self._event_diagnostic(DiagnosticStatus.ERROR,
                                   f'no joint state for more than {timeout_s:g} s: command 0.0')

    # -- diagnostics -----------------------------------------------------------------------
    def _on_diagnostics_timer(self) -> None:
        counts = (self._malformed, self._fallbacks, self._stale_commands, self._too_old)
        window, self._window = self._window, []
        self._timing = timing_summary(window)
        flooded = self._flooded - self._flooded_reported
        self._flooded_reported = self._flooded
        self._foreign_writers = self._second_publishers()
        if self._foreign_writers:
            # Another loop's states or commands mixed into this one's: never OK, every period.
            level = DiagnosticStatus.ERROR
            if self._foreign_writers != self._last_problem:
                self.get_logger().error(self._foreign_writers)
            self._last_problem = self._foreign_writers
        elif self._stale:
            level = DiagnosticStatus.ERROR
        elif flooded:
            level = DiagnosticStatus.WARN
            self._last_problem = (
                f'joint states faster than twice the rate of period_s '
                f'{self._model_period_s:g} s: {flooded} not answered since the last report '
                f'(flooded_states {self._flooded}); commands kept at one per half period')
        elif counts != self._reported:
            level = DiagnosticStatus.WARN
        elif self._timing.get('state_age_p99_ms', 0.0) > 500.0 * float(
                self._values['max_state_age_s']):
            level = DiagnosticStatus.WARN
            self._last_problem = (f'state age p99 {self._timing["state_age_p99_ms"]:.2f} ms is '
                                  'over half of max_state_age_s')
        else:
            level = DiagnosticStatus.OK
        self._reported = counts
        self._publish_diagnostic(
            level, 'running' if level == DiagnosticStatus.OK else self._last_problem)

    def _second_publishers(self) -> str:
        """
        Return what is wrong with the writers of the loop's topics ('' when nothing).

        One writer of the commands (this node) and at most one of the joint states (the
        plant): a second one is another loop on the same names (two arms without namespaces)
        or a stray node, and the samples or commands of both would mix. Counted by GID in
        the graph, as ``ros2 topic info -v`` lists them.
        """
        problems = []
        for topic, role in zip(self._loop_topics, ('commands', 'joint states')):
            writers = {bytes(info.endpoint_gid): info for info in
                       self.get_publishers_info_by_topic(topic)}
            if len(writers) > 1:
                names = sorted(f'{info.node_namespace.rstrip("/")}/{info.node_name}'
                               for info in writers.values())
                problems.append(f'{len(writers)} publishers on {topic} ({", ".join(names)}): '
                                f'only one may write the {role} of a loop')
        return '; '.join(problems)

    def _event_diagnostic(self, level: bytes, message: str) -> None:
        self._last_problem = message
        now_s = time.monotonic()
        if now_s - self._last_event_diag_s < EVENT_DIAGNOSTICS_MIN_S:
            return
        self._last_event_diag_s = now_s
        if level == DiagnosticStatus.ERROR:
            self.get_logger().error(message)
        else:
            self.get_logger().warning(message)
        self._publish_diagnostic(level, message)

    def _publish_diagnostic(self, level: bytes, message: str) -> None:
        p = self._config.params
        status = DiagnosticStatus(level=level, name=status_name(self, 'E-BAC controller'),
                                  message=message, hardware_id=hardware_id(self))
        status.values = [
            KeyValue(key='samples', value=str(self._samples)),
            KeyValue(key='model_source', value=self._model_topic if self._model is not None
                     else f'pending ({self._model_topic})'),
            KeyValue(key='malformed_joint_states', value=str(self._malformed)),
            KeyValue(key='fixed_gain_fallbacks', value=str(self._fallbacks)),
            KeyValue(key='stale_safe_commands', value=str(self._stale_commands)),
            KeyValue(key='dropped_states', value=str(self._dropped)),
            KeyValue(key='too_old_states', value=str(self._too_old)),
            KeyValue(key='flooded_states', value=str(self._flooded)),
            KeyValue(key='received_states', value=str(self._received)),
            KeyValue(key='lost_states', value=str(self._state_gaps.missed)),
            KeyValue(key='loop_topics', value=' '.join(self._loop_topics)),
            KeyValue(key='second_publishers', value=self._foreign_writers or 'none'),
            KeyValue(key='state_ages', value='judged' if self._ages_ok else
                     'not judged: the stamps are not on the clock of this node'),
            *(KeyValue(key=key, value=f'{value:.4g}') for key, value in self._timing.items()),
            KeyValue(key='law', value=p.law),
            KeyValue(key='k_pf', value=f'{p.k_pf:g}'),
            KeyValue(key='k_vf', value=f'{p.k_vf:g}'),
            KeyValue(key='alpha', value=f'{p.alpha:g}'),
            KeyValue(key='beta', value=f'{p.beta:g}'),
            KeyValue(key='stability_guard', value=self._guard_state()),
            KeyValue(key='guard_refusals', value=str(self._guard_refusals)),
        ]
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self._diagnostics_pub.publish(array)

    def _guard_state(self) -> str:
        if not self._values['stability_guard']:
            return 'off'
        return f'on, model from {self._model_topic}' if self._model is not None else \
            f'on, no model yet ({self._model_topic})'


def timing_summary(window: List[Tuple[float, float, float]]) -> Dict[str, float]:
    """
    Return the percentiles of a diagnostics period's cycle timing, in ms (empty: no cycle).

    Keys ``state_age_p50_ms``, ``state_age_p99_ms``, ``state_age_max_ms`` and likewise
    ``execution_time_*`` and ``periodicity_*``, as ros2_control names its statistics.
    """
    if not window:
        return {}
    out: Dict[str, float] = {}
    for column, name in enumerate(('state_age', 'execution_time', 'periodicity')):
        values = sorted(row[column] for row in window if row[column] == row[column])
        if not values:
            continue
        for label, q in (('p50', 0.5), ('p99', 0.99)):
            out[f'{name}_{label}_ms'] = values[min(len(values) - 1, int(q * len(values)))] * 1e3
        out[f'{name}_max_ms'] = values[-1] * 1e3
    return out


def _command_values(v: float, n_joints: int) -> Tuple[float, ...]:
    return (v,) + (0.0,) * (n_joints - 1)


def _record(values: Dict[str, Any]) -> Dict[str, Any]:
    """Return the ``~/config`` record's parameters: ``feedback_joints`` only when it is set."""
    if list(values['feedback_joints']) == ['']:
        return {name: value for name, value in values.items() if name != 'feedback_joints'}
    return values


def main(args: Optional[List[str]] = None) -> int:
    """Run the node until a signal or shutdown; exit code 2 on bad parameters."""
    return run_node(NODE_NAME, EbacController, args=args)


if __name__ == '__main__':
    sys.exit(main())
