"""
Dynamic pole motion monitor: node ``/dpm_monitor``.

For a sample it freezes psi(x3) and the controller's gains K_p(e), K_v(e) and calls
:func:`ebac_ros.core.analyze_poles`; it publishes

* ``~/poles`` (name p0.. dominant first, position = Re, velocity = Im, rad/s; hidden modes
  excluded) and ``~/dominant`` (zeta, wn, bandwidths, margin), stamped with the sample stamp,
* ``~/markers`` (RViz pole map, POINTS) when someone subscribes,
* ``/diagnostics``: OK, WARN (stability margin below ``warn_margin_rad_s``), ERROR (a pole in
  the right half plane).

Input: ``/ebac_controller/state`` alone, taken raw: only its stamp is read, and only the samples
that are published are deserialized, so following a 1 kHz loop costs little. The records are
taken in batches, every ``input_period_s`` of wall time, from a subscription that belongs to a
hidden helper node (``_dpm_monitor_input``) which no executor spins: DDS queues the records
(keep_last 10,000) and no thread of this process wakes per record. A wake-up per 1 kHz message
cost the loop more than anything the monitor computes (bench_loop.py: lockstep 0.62 of the
ping-pong with a callback per record, 0.69 in batches). A gap in the records' publication
sequence numbers (the queue overflowed) is counted and shown on ``/diagnostics``.

``idle_priority`` (default true, Linux): the main thread, where the analysis runs, is put in
the ``SCHED_IDLE`` class, so it only takes CPU the control loop leaves; the DDS threads keep
their priority and queue every record. Over 10 s at 1 kHz real time this cut the samples whose
command came late from 478-525 to 146-166 (bench_loop.py setup, same machine). The link angle is
recovered from the record, x3 = y / K_p(e) (eq. (7): y = K_p(e) x3); over the paper run that x3
agrees with the joint state's to a few 1e-15 relative, and the poles are bit-identical. Only a
sample with K_p(e) = 0 (x3 not recoverable) needs ``/joint_states``: the monitor then subscribes
to it (once, from then on) and pairs such samples with the joint state of the same stamp.
Publishing is decimated by sample stamp: the first sample, then each sample with stamp >= last
published + ``period_s`` (0: every sample); at 1 kHz with 0.01 s that is t = 0, 0.01, 0.02, ...
exactly.

The model comes from the ``model_node``'s ``plant.*`` and ``drive.*`` parameters (fetched at
start, again whenever that node's parameters change, e.g. when it restarts), or from this
node's own parameters when that node does not answer within ``MODEL_FETCH_TIMEOUT_S``; samples
that arrive before the model is known wait for it. The controller state carries new gains from
the sample after a ``ros2 param set``; in addition, a change of the controller's gain parameters
(``/parameter_events``) re-evaluates the last sample with the new gains at once, so the poles
move without waiting for the next sample.
"""

from collections import OrderedDict
import math
import os
import sys
import time
from typing import Any, Dict, List, Optional, Tuple

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from ebac_ros.core import (analyze_poles, EbacParams, evaluate, link_angle_from_output,
                           LoopModel, NoRealSolutionError, PoleReport)
from ebac_ros.core.errors import EbacError
from ebac_ros.nodes import conversions as conv
from ebac_ros.nodes.executor import spin
from ebac_ros.nodes.params import check_parameters, declare_from_table, read_all, TableParameters
from ebac_ros.nodes.qos import (DATA_QOS, DIAGNOSTICS_QOS, MARKERS_QOS, MONITOR_INPUT_QOS,
                                PARAMETER_EVENTS_QOS)
from ebac_ros.preset import build_controller, build_model, defaults, PARAMETERS
from rcl_interfaces.msg import ParameterEvent, SetParametersResult
import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient
from rclpy.serialization import deserialize_message
from rclpy.task import Future
from sensor_msgs.msg import JointState
from visualization_msgs.msg import MarkerArray

NODE_NAME = 'dpm_monitor'
TABLE = PARAMETERS[NODE_NAME]
MODEL_KEYS = tuple(name for name in TABLE if name.startswith(('plant.', 'drive.')))
#: The controller parameters that define its gain law (the monitor follows their changes).
GAIN_KEYS = ('law', 'alpha', 'beta', 'k_pf', 'k_vf', 'kp_law', 'kv_law', 'effort_limit')

MODEL_FETCH_TIMEOUT_S = 2.0
FETCH_POLL_S = 0.05
#: Joint states kept for pairing with controller states by stamp (samples).
PAIRING_WINDOW = 4096
#: Published samples that may wait for the model before the oldest are dropped.
PENDING_LIMIT = 10000
DIAGNOSTICS_PERIOD_S = 1.0

_LEVEL_WORDS = {DiagnosticStatus.OK: 'OK', DiagnosticStatus.WARN: 'WARN',
                DiagnosticStatus.ERROR: 'ERROR'}


def _full_name(namespace: str, name: str) -> str:
    if name.startswith('/'):
        return name
    return f'/{name}' if namespace == '/' else f'{namespace}/{name}'


class DpmMonitor(TableParameters, Node):
    """Node ``/dpm_monitor``: frozen-time poles of the running loop."""

    parameter_table = TABLE

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        declare_from_table(self, TABLE)
        self._values = read_all(self, TABLE)
        self._period_ns = int(round(float(self._values['period_s']) * conv.NS_PER_S))
        self._own_model = build_model(self._values)
        self._model: Optional[LoopModel] = None
        self._model_source = ''
        self._model_node = _full_name(self.get_namespace(), str(self._values['model_node']))
        self._controller_node = _full_name(self.get_namespace(),
                                           str(self._values['controller_node']))
        self._gain_values: Dict[str, Any] = {k: defaults('ebac_controller')[k]
                                             for k in GAIN_KEYS}
        self._gains: EbacParams = build_controller(self._gain_values)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        if self.get_parameter('use_sim_time').value:
            # Everything this node publishes carries the stamp of the sample it describes, so
            # it needs no clock; following /clock would cost a callback per sample.
            self.set_parameters([Parameter('use_sim_time', value=False)])
            self.get_logger().info('stamps are sample stamps: /clock is not followed '
                                   '(use_sim_time ignored)')

        if self._values['idle_priority']:
            self._lower_priority()
        self._poles_pub = self.create_publisher(JointState, '~/poles', DATA_QOS)
        self._dominant_pub = self.create_publisher(JointState, '~/dominant', DATA_QOS)
        self._markers_pub = self.create_publisher(MarkerArray, '~/markers', MARKERS_QOS)
        self._diagnostics_pub = self.create_publisher(
            DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS)
        self._model_client = AsyncParameterClient(self, self._model_node)
        self._controller_client = AsyncParameterClient(self, self._controller_node)
        self._model_future: Optional[Future] = None
        self._gains_future: Optional[Future] = None
        self._fetch_started_s = time.monotonic()
        self._fetch_timer = self.create_timer(FETCH_POLL_S, self._on_fetch_timer,
                                              clock=self._steady)
        self._diagnostics_timer = self.create_timer(
            DIAGNOSTICS_PERIOD_S, self._on_diagnostics_timer, clock=self._steady)

        self._joint_raw: 'OrderedDict[int, bytes]' = OrderedDict()
        self._last_joint_raw: Optional[bytes] = None
        self._last_state_raw: Optional[bytes] = None
        self._unpaired: Dict[int, bytes] = {}
        self._pending: List[Tuple[int, bytes, Optional[bytes]]] = []
        self._last_published_ns: Optional[int] = None
        self._published = 0
        self._level = DiagnosticStatus.OK
        self._last_report: Optional[PoleReport] = None
        self._last_problem = ''

        self._events_sub = self.create_subscription(
            ParameterEvent, '/parameter_events', self._on_parameter_event,
            PARAMETER_EVENTS_QOS)
        # /joint_states only once a sample needs it (K_p(e) = 0): one receive less per sample.
        self._joint_state_sub: Optional[Any] = None
        self._input_node = rclpy.create_node(
            f'_{self.get_name()}_input', namespace=self.get_namespace(), context=self.context,
            use_global_arguments=False, enable_rosout=False, start_parameter_services=False)
        # Never called: the input node is not spun; _on_input_timer takes the queue.
        self._controller_state_sub = self._input_node.create_subscription(
            JointState, f'{self._controller_node}/state', _not_spun, MONITOR_INPUT_QOS, raw=True)
        self._last_sequence: Optional[int] = None
        self._lost = 0
        self._input_timer = self.create_timer(float(self._values['input_period_s']),
                                              self._on_input_timer, clock=self._steady)
        self.add_on_set_parameters_callback(self._on_validate_parameters)
        self.add_post_set_parameters_callback(self._on_parameters_set)

    def _lower_priority(self) -> None:
        # pid 0 is the calling thread: the DDS threads, created earlier, keep theirs.
        if not hasattr(os, 'sched_setscheduler') or not hasattr(os, 'SCHED_IDLE'):
            self.get_logger().info('idle_priority: SCHED_IDLE is not available here')
            return
        try:
            os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
        except OSError as err:
            self.get_logger().warning(f'idle_priority: could not enter SCHED_IDLE: {err}')

    # -- parameters of this node -----------------------------------------------------------
    def _on_validate_parameters(self, params: List[Parameter]) -> SetParametersResult:
        reason = check_parameters(TABLE, params)
        return SetParametersResult(successful=reason is None, reason=reason or '')

    def _on_parameters_set(self, params: List[Parameter]) -> None:
        self._values = read_all(self, TABLE)
        self._period_ns = int(round(float(self._values['period_s']) * conv.NS_PER_S))
        if any(p.name == 'input_period_s' for p in params):
            self._input_timer.cancel()
            self.destroy_timer(self._input_timer)
            self._input_timer = self.create_timer(float(self._values['input_period_s']),
                                                  self._on_input_timer, clock=self._steady)

    def destroy_node(self) -> None:
        """Destroy the hidden input node with this one."""
        self._input_node.destroy_node()
        super().destroy_node()

    # -- model and gains from the other nodes ----------------------------------------------
    def _on_fetch_timer(self) -> None:
        waited_s = time.monotonic() - self._fetch_started_s
        if self._gains_future is None and self._controller_client.services_are_ready():
            self._gains_future = self._controller_client.get_parameters(list(GAIN_KEYS))
            self._gains_future.add_done_callback(self._on_gains_fetched)
        if self._model is None and self._model_future is None:
            if self._model_client.services_are_ready():
                self._fetch_model()
            elif waited_s >= MODEL_FETCH_TIMEOUT_S:
                self._set_model(self._own_model, 'own parameters')
                self.get_logger().warning(
                    f'{self._model_node} did not answer within {MODEL_FETCH_TIMEOUT_S:g} s: '
                    'using the own plant.*/drive.* parameters of this node')
        if self._model is not None and self._gains_future is not None:
            self._fetch_timer.cancel()

    def _fetch_model(self) -> None:
        self._model_future = self._model_client.get_parameters(list(MODEL_KEYS))
        self._model_future.add_done_callback(self._on_model_fetched)

    def _on_model_fetched(self, future: Future) -> None:
        self._model_future = None
        values = dict(self._values)
        try:
            response = future.result()
            for name, value in zip(MODEL_KEYS, response.values):
                python = parameter_value_to_python(value)
                if python is not None:
                    values[name] = _plain(python)
            model = build_model(values)
        except (EbacError, ValueError, TypeError, AttributeError) as err:
            if self._model is None:
                self._set_model(self._own_model, 'own parameters')
            self.get_logger().error(f'could not use the model of {self._model_node}: {err}')
            return
        self._set_model(model, self._model_node)

    def _set_model(self, model: LoopModel, source: str) -> None:
        first = self._model is None
        self._model = model
        self._model_source = source
        if first:
            self.get_logger().info(f'model from {source}')
        pending, self._pending = self._pending, []
        for stamp_ns, state_raw, joint_raw in pending:
            self._analyze(stamp_ns, state_raw, joint_raw)

    def _on_gains_fetched(self, future: Future) -> None:
        try:
            response = future.result()
            values = dict(self._gain_values)
            for name, value in zip(GAIN_KEYS, response.values):
                python = parameter_value_to_python(value)
                if python is not None:
                    values[name] = python
            self._gains = build_controller(values)
            self._gain_values = values
        except (EbacError, ValueError, TypeError, AttributeError) as err:
            self.get_logger().warning(f'could not read the gains of {self._controller_node}: '
                                      f'{err}')

    def _on_parameter_event(self, event: ParameterEvent) -> None:
        changed = list(event.new_parameters) + list(event.changed_parameters)
        if event.node == self._model_node:
            names = [p.name for p in changed] + [p.name for p in event.deleted_parameters]
            if any(name in MODEL_KEYS for name in names) and self._model_future is None:
                self._fetch_model()
        elif event.node == self._controller_node:
            gains = {p.name: parameter_value_to_python(p.value) for p in changed
                     if p.name in GAIN_KEYS}
            if not gains:
                return
            values = dict(self._gain_values)
            values.update(gains)
            try:
                self._gains = build_controller(values)
            except EbacError as err:
                self.get_logger().warning(f'ignoring controller gains {gains}: {err}')
                return
            self._gain_values = values
            self._recompute_last()

    # -- samples ---------------------------------------------------------------------------
    def _on_joint_state_raw(self, data: bytes) -> None:
        try:
            stamp_ns = conv.cdr_stamp_ns(data)
        except conv.MessageError:
            return
        self._last_joint_raw = data
        self._joint_raw[stamp_ns] = data
        if len(self._joint_raw) > PAIRING_WINDOW:
            self._joint_raw.popitem(last=False)
        state_raw = self._unpaired.pop(stamp_ns, None)
        if state_raw is not None:
            self._analyze(stamp_ns, state_raw, data)

    def _follow_joint_states(self) -> None:
        if self._joint_state_sub is None:
            self.get_logger().info('K_p(e) = 0: x3 is not recoverable from the controller '
                                   'state; following /joint_states from now on')
            self._joint_state_sub = self.create_subscription(
                JointState, '/joint_states', self._on_joint_state_raw, DATA_QOS, raw=True)

    def _on_input_timer(self) -> None:
        """Take every queued controller record, in arrival order."""
        sub = self._controller_state_sub
        with sub.handle:
            while True:
                taken = sub.handle.take_message(sub.msg_type, sub.raw)
                if taken is None:
                    return
                data, info = taken
                sequence = info.get('publication_sequence_number')
                if isinstance(sequence, int):
                    last = self._last_sequence
                    if last is not None and sequence > last + 1:
                        self._lost += sequence - last - 1
                        self._problem(DiagnosticStatus.WARN, f'{self._lost} controller records '
                                      'lost (input queue overflowed)')
                    self._last_sequence = sequence
                self._on_controller_state_raw(data)

    def _on_controller_state_raw(self, data: bytes) -> None:
        try:
            stamp_ns = conv.cdr_stamp_ns(data)
        except conv.MessageError:
            return
        self._last_state_raw = data
        last = self._last_published_ns
        if not (last is None or stamp_ns < last or stamp_ns >= last + self._period_ns):
            return
        self._last_published_ns = stamp_ns
        self._analyze(stamp_ns, data, None)

    def _pair(self, stamp_ns: int, data: bytes) -> None:
        """Analyze a sample with K_p(e) = 0 with its joint state, now or when it arrives."""
        self._follow_joint_states()
        joint_raw = self._joint_raw.get(stamp_ns)
        if joint_raw is None:
            # The joint state of this sample has not arrived yet (two publishers, no order).
            self._unpaired[stamp_ns] = data
            if len(self._unpaired) > PAIRING_WINDOW:
                self._unpaired.pop(next(iter(self._unpaired)))
            return
        self._analyze(stamp_ns, data, joint_raw)

    def _analyze(self, stamp_ns: int, state_raw: bytes, joint_raw: Optional[bytes]) -> None:
        if self._model is None:
            self._pending.append((stamp_ns, state_raw, joint_raw))
            del self._pending[:-PENDING_LIMIT]
            return
        try:
            state = conv.state_msg_to_control_output(deserialize_message(state_raw, JointState))
            x3 = self._x3_of(state, joint_raw)
        except conv.MessageError as err:
            self._problem(DiagnosticStatus.WARN, f'skipped the sample at {stamp_ns}: {err}')
            return
        if x3 is None:
            self._pair(stamp_ns, state_raw)
            return
        self._publish_report(stamp_ns, float(state.k_p), float(state.k_v), x3)

    @staticmethod
    def _x3_of(state: Any, joint_raw: Optional[bytes]) -> Optional[float]:
        """Return x3 of a sample: y / K_p(e) (eq. (7)), else from its joint state, else None."""
        x3 = link_angle_from_output(state.y, state.k_p)
        if math.isfinite(x3):
            return x3
        if joint_raw is None:
            return None
        sample = conv.joint_state_to_arrays(deserialize_message(joint_raw, JointState),
                                            (conv.LINK_JOINT,))
        return float(sample.position[0])

    def _recompute_last(self) -> None:
        """Re-evaluate the last sample with the controller's new gain parameters."""
        self._on_input_timer()   # the newest record first
        if self._model is None or self._last_state_raw is None:
            return
        stamp_ns = conv.cdr_stamp_ns(self._last_state_raw)
        try:
            state = conv.state_msg_to_control_output(
                deserialize_message(self._last_state_raw, JointState))
            x3 = self._x3_of(state, self._joint_raw.get(stamp_ns, self._last_joint_raw))
        except conv.MessageError:
            return
        if x3 is None:
            return
        # K_p(e) and K_v(e) depend on r and x3 only (x4 enters u and v, not used here).
        try:
            out = evaluate(self._gains, float(state.r), x3, 0.0)
        except NoRealSolutionError:
            out = evaluate(self._gains.with_changes(law='fixed'), float(state.r), x3, 0.0)
        self._publish_report(stamp_ns, float(out.k_p), float(out.k_v), x3)

    def _publish_report(self, stamp_ns: int, k_p: float, k_v: float, x3: float) -> None:
        assert self._model is not None
        try:
            report = analyze_poles(self._model, k_p, k_v, x3, str(self._values['pole_model']))
        except (EbacError, ArithmeticError, ValueError, RuntimeError) as err:
            self._problem(DiagnosticStatus.WARN, f'pole analysis failed at {stamp_ns}: {err}')
            return
        poles_msg, dominant_msg = conv.pole_report_to_msgs(report, stamp_ns)
        self._poles_pub.publish(poles_msg)
        self._dominant_pub.publish(dominant_msg)
        if self._markers_pub.get_subscription_count() > 0:
            self._markers_pub.publish(conv.pole_report_to_markers(report, stamp_ns))
        self._published += 1
        self._last_report = report
        level = self._level_of(report)
        if level != self._level:
            self._level = level
            self._publish_diagnostic()

    # -- diagnostics -----------------------------------------------------------------------
    def _level_of(self, report: PoleReport) -> bytes:
        margin = report.margin_rad_s
        if not math.isfinite(margin) or margin < 0.0:
            return DiagnosticStatus.ERROR
        if margin < float(self._values['warn_margin_rad_s']):
            return DiagnosticStatus.WARN
        return DiagnosticStatus.OK

    def _problem(self, level: bytes, message: str) -> None:
        self._last_problem = message
        self.get_logger().warning(message, throttle_duration_sec=1.0)

    def _on_diagnostics_timer(self) -> None:
        self._publish_diagnostic()

    def _publish_diagnostic(self) -> None:
        report = self._last_report
        level = self._level
        if report is None:
            message = 'no sample yet'
        else:
            d = report.dominant
            where = {DiagnosticStatus.OK: 'stable', DiagnosticStatus.WARN: 'margin below '
                     f'{float(self._values["warn_margin_rad_s"]):g} rad/s',
                     DiagnosticStatus.ERROR: 'a pole in the right half plane'}[level]
            message = (f'{where}: margin {report.margin_rad_s:.4g} rad/s, dominant zeta '
                       f'{d.zeta:.3f}, wn {d.wn_rad_s:.4g} rad/s')
        status = DiagnosticStatus(level=level, name=f'{self.get_name()}: dynamic poles',
                                  message=message, hardware_id='ebac_ros/dpm_monitor')
        status.values = [
            KeyValue(key='level', value=_LEVEL_WORDS.get(level, '?')),
            KeyValue(key='published', value=str(self._published)),
            KeyValue(key='lost_controller_records', value=str(self._lost)),
            KeyValue(key='model_source', value=self._model_source or 'pending'),
            KeyValue(key='pole_model', value=str(self._values['pole_model'])),
            KeyValue(key='last_problem', value=self._last_problem),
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


def _plain(value: Any) -> Any:
    """Return parameter values as the preset builders take them (lists, not arrays)."""
    if isinstance(value, (str, bytes, bool, int, float)):
        return value
    return list(value)


def main(args: Optional[List[str]] = None) -> int:
    """Run the node until Ctrl-C or shutdown; exit code 2 on bad parameters."""
    rclpy.init(args=args)
    node = None
    code = 0
    try:
        node = DpmMonitor()
        spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except EbacError as err:
        print(f'{NODE_NAME}: {err}', file=sys.stderr)
        code = 2
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == '__main__':
    sys.exit(main())
