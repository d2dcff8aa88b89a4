"""dpm_monitor in-process, with its own rclpy Context: decimation, model, gains, refusals."""

import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from ebac_ros.core import analyze_poles, evaluate
from ebac_ros.core.errors import EbacValueError
from ebac_ros.nodes import conversions as conv
from ebac_ros.nodes import dpm_monitor
from ebac_ros.nodes.dpm_monitor import DpmMonitor
from ebac_ros.nodes.executor import make_executor
from ebac_ros.nodes.params import ConfigPublisher, declare_from_table, read_all
from ebac_ros.nodes.qos import DATA_QOS
from ebac_ros.preset import build_controller, build_model, defaults, PARAMETERS
import numpy as np
import procutil
import pytest
import rclpy
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState

pytestmark = pytest.mark.node

MODEL = build_model(defaults('dpm_monitor'))
PAPER = build_controller(defaults('ebac_controller'))
MS = 1_000_000


class Harness:
    """The monitor, optional stand-ins for joint_sim / ebac_controller, and a probe node."""

    def __init__(self, context, overrides=(), model_overrides=None):
        self.context = context
        self.nodes = []
        if model_overrides is not None:
            # A stand-in for joint_sim: its latched ~/config record is the model.
            sim = rclpy.create_node('joint_sim', context=context)
            declare_from_table(sim, PARAMETERS['joint_sim'], overrides=model_overrides)
            ConfigPublisher(sim).publish(read_all(sim, PARAMETERS['joint_sim']))
            self.nodes.append(sim)
        # idle_priority off: it would lower this (pytest's) thread for the rest of the suite
        self.monitor = DpmMonitor(context=context, parameter_overrides=[
            Parameter('idle_priority', value=False), *overrides])
        self.probe = rclpy.create_node('probe', context=context)
        self.nodes += [self.monitor, self.probe]
        self.poles, self.dominant, self.diagnostics = [], [], []
        self.joint_pub = self.probe.create_publisher(JointState, '/joint_states', DATA_QOS)
        self.state_pub = self.probe.create_publisher(JointState, '/ebac_controller/state',
                                                     DATA_QOS)
        self.probe.create_subscription(JointState, '/dpm_monitor/poles', self.poles.append,
                                       DATA_QOS)
        self.probe.create_subscription(JointState, '/dpm_monitor/dominant',
                                       self.dominant.append, DATA_QOS)
        self.probe.create_subscription(DiagnosticArray, '/diagnostics', self.diagnostics.append,
                                       10)
        self.executor = make_executor(context)
        for node in self.nodes:
            self.executor.add_node(node)
        # The monitor follows the controller state alone (its k_p, k_v and x3), not
        # /joint_states.
        assert self.spin_until(lambda: self.state_pub.get_subscription_count() >= 1
                               and self.probe.count_publishers('/dpm_monitor/poles') >= 1)
        self.spin_for(0.3)

    def spin_until(self, condition, timeout_s=6.0):
        return procutil.spin_until(self.executor, condition, timeout_s)

    def spin_for(self, wall_s):
        procutil.spin_for(self.executor, wall_s)

    def sample(self, stamp_ns, x3, x4=0.0, r=1.0, params=PAPER, state_first=False):
        """Publish a joint state and the controller state answering it."""
        joint = conv.arrays_to_joint_state(stamp_ns, [0.0, 0.0, x3, x4], 0.0)
        out = evaluate(params, r, x3, x4)
        state = conv.control_output_to_state_msg(out, stamp_ns, x3, x4)
        order = [(self.joint_pub, joint), (self.state_pub, state)]
        for pub, msg in (order[::-1] if state_first else order):
            pub.publish(msg)
        return out

    def stamps(self):
        return [conv.stamp_to_ns(m.header.stamp) for m in self.poles]

    def report_at(self, stamp_ns):
        poles = [m for m in self.poles if conv.stamp_to_ns(m.header.stamp) == stamp_ns]
        dominant = [m for m in self.dominant if conv.stamp_to_ns(m.header.stamp) == stamp_ns]
        return conv.msgs_to_pole_report(poles[-1], dominant[-1])

    def levels(self):
        return [s.level for a in self.diagnostics for s in a.status
                if s.name.startswith('dpm_monitor') and s.values and
                any(kv.key == 'margin_rad_s' for kv in s.values)]

    def close(self):
        self.executor.shutdown()
        for node in reversed(self.nodes):
            node.destroy_node()


def _x3(k):
    return 1e-3 * (1.0 - np.exp(-k / 20.0))


def test_decimated_by_sample_stamp_with_the_core_poles(context):
    h = Harness(context, model_overrides={})
    try:
        outs = {}
        for k in range(0, 46):
            outs[k] = h.sample(k * MS, _x3(k), 0.01, state_first=k % 3 == 0)
            h.spin_for(0.002)
        assert h.spin_until(lambda: len(h.poles) >= 5 and len(h.dominant) >= 5)
        h.spin_for(0.3)
        assert h.stamps() == [0, 10 * MS, 20 * MS, 30 * MS, 40 * MS]
        for k in (0, 20, 40):
            expected = analyze_poles(MODEL, float(outs[k].k_p), float(outs[k].k_v), _x3(k))
            got = h.report_at(k * MS)
            np.testing.assert_allclose(got.poles, expected.poles, rtol=1e-12)
            assert got.dominant.zeta == expected.dominant.zeta
            assert got.margin_rad_s == expected.margin_rad_s
    finally:
        h.close()


def test_a_period_below_the_sample_period_publishes_every_sample_and_a_time_jump_restarts(
        context):
    h = Harness(context, overrides=[Parameter('period_s', value=1e-4)], model_overrides={})
    try:
        for k in (0, 1, 2, 3, 1):
            h.sample(k * MS, _x3(k))
            h.spin_for(0.01)
        assert h.spin_until(lambda: len(h.poles) >= 5)
        assert h.stamps() == [0, MS, 2 * MS, 3 * MS, MS]
    finally:
        h.close()


def test_the_model_comes_from_the_model_node(context):
    h = Harness(context, model_overrides={'drive.gain': 12.0})
    try:
        out = h.sample(0, 0.0)
        assert h.spin_until(lambda: h.poles and h.dominant)
        other = build_model({**defaults('joint_sim'), 'drive.gain': 12.0})
        expected = analyze_poles(other, float(out.k_p), float(out.k_v), 0.0)
        np.testing.assert_allclose(h.report_at(0).poles, expected.poles, rtol=1e-12)
        own = analyze_poles(MODEL, float(out.k_p), float(out.k_v), 0.0)
        assert abs(own.poles[0] - expected.poles[0]) > 0.1
    finally:
        h.close()


def test_without_the_model_node_its_own_parameters_are_used(context):
    h = Harness(context, overrides=[Parameter('drive.gain', value=11.0)])
    try:
        out = h.sample(0, 0.0)  # waits for the model-node timeout, then is analysed
        assert h.spin_until(lambda: h.poles and h.dominant, timeout_s=10.0)
        own = build_model({**defaults('dpm_monitor'), 'drive.gain': 11.0})
        expected = analyze_poles(own, float(out.k_p), float(out.k_v), 0.0)
        np.testing.assert_allclose(h.report_at(0).poles, expected.poles, rtol=1e-12)
    finally:
        h.close()


def test_the_gains_come_from_the_record_and_a_zero_period_is_refused(context):
    h = Harness(context, model_overrides={})
    try:
        h.sample(0, _x3(0), 0.02)
        changed = PAPER.with_changes(k_pf=90.0)
        out = h.sample(10 * MS, _x3(10), 0.02, params=changed)
        assert h.spin_until(lambda: h.stamps() == [0, 10 * MS] and len(h.dominant) == 2)
        expected = analyze_poles(MODEL, float(out.k_p), float(out.k_v), _x3(10))
        np.testing.assert_allclose(h.report_at(10 * MS).poles, expected.poles, rtol=1e-12)
        # A zero period would make the monitor analyse every record as fast as they come.
        result = h.monitor.set_parameters([Parameter('period_s', value=0.0)])[0]
        assert not result.successful and 'period_s' in result.reason
        assert h.monitor.get_parameter('period_s').value == 0.01
    finally:
        h.close()


@pytest.mark.parametrize('value, why', [
    ('4096', 'cpus: CPU 4096 is not one this process may run on'),
    (1, 'expecting type \'STRING\': cpus (quote it: -p "cpus:=\'<text>\'")')])
def test_a_cpu_list_it_cannot_use_is_refused_at_start(context, value, why):
    with pytest.raises(EbacValueError) as refused:
        DpmMonitor(context=context, parameter_overrides=[Parameter('cpus', value=value)])
    assert why in str(refused.value)


def test_diagnostics_warn_on_a_small_margin_and_error_on_an_unstable_pole(context):
    h = Harness(context, overrides=[Parameter('period_s', value=1e-4),
                                    Parameter('warn_margin_rad_s', value=15.0)],
                model_overrides={})
    try:
        h.sample(0, 0.0)  # margin about 10.2 rad/s at t = 0
        assert h.spin_until(lambda: DiagnosticStatus.WARN in h.levels())
        report = analyze_poles(MODEL, -50.0, 0.0, 0.0)
        assert report.margin_rad_s < 0.0  # a negative position gain: a pole in the RHP
        state = conv.control_output_to_state_msg(evaluate(PAPER, 1.0, 0.0, 0.0), 2 * MS, 0.0,
                                                 0.0)
        state.position = [-50.0 if name == 'k_p' else (0.0 if name == 'k_v' else value)
                          for name, value in zip(state.name, state.position)]
        h.joint_pub.publish(conv.arrays_to_joint_state(2 * MS, [0, 0, 0, 0], 0.0))
        h.state_pub.publish(state)
        assert h.spin_until(lambda: DiagnosticStatus.ERROR in h.levels())
    finally:
        h.close()


def test_the_first_report_waits_for_wait_for_readers_and_loses_no_record(context):
    # The probe reads ~/poles and ~/dominant; wait_for_readers 2 holds the reports until a
    # second reader matches, and then the held records are reported from sample 0.
    h = Harness(context, overrides=[Parameter('wait_for_readers', value=2)], model_overrides={})
    try:
        for k in range(0, 46):
            h.sample(k * MS, _x3(k), 0.01)
            h.spin_for(0.002)
        h.spin_for(0.5)
        assert h.poles == [] and h.dominant == []
        late = []
        h.probe.create_subscription(JointState, '/dpm_monitor/poles', late.append, DATA_QOS)
        h.probe.create_subscription(JointState, '/dpm_monitor/dominant', lambda m: None,
                                    DATA_QOS)
        assert h.spin_until(lambda: len(late) >= 5)
        h.spin_for(0.3)
        assert [conv.stamp_to_ns(m.header.stamp) for m in late] == [k * 10 * MS for k in range(5)]
        assert h.stamps() == [k * 10 * MS for k in range(5)]
    finally:
        h.close()


def test_readers_that_never_come_hold_the_reports_at_most_the_timeout(context):
    h = Harness(context, overrides=[Parameter('wait_for_readers', value=3)], model_overrides={})
    try:
        h.sample(0, _x3(0))
        started = time.monotonic()
        assert h.spin_until(lambda: h.poles, timeout_s=dpm_monitor.READERS_TIMEOUT_S + 3.0)
        assert time.monotonic() - started >= dpm_monitor.READERS_TIMEOUT_S - 0.5
        assert h.stamps() == [0]
    finally:
        h.close()


def test_a_monitor_whose_inputs_stop_says_stale_not_stable(context):
    h = Harness(context, overrides=[Parameter('input_timeout_s', value=0.3)], model_overrides={})
    try:
        h.sample(0, 0.0)
        assert h.spin_until(lambda: len(h.poles) >= 1)
        # No record for input_timeout_s: the next report is STALE, and says for how long.
        assert h.spin_until(lambda: DiagnosticStatus.STALE in h.levels(), timeout_s=4.0)
        stale = [s for a in h.diagnostics for s in a.status if s.level == DiagnosticStatus.STALE]
        assert 'no controller record for' in stale[-1].message
        n = len(h.diagnostics)
        for k in range(1, 40):        # records again: the level is the poles' own again
            h.sample(k * 10 * MS, 0.0)
            h.spin_for(0.05)
        assert DiagnosticStatus.OK in [s.level for a in h.diagnostics[n:] for s in a.status
                                       if s.name.startswith('dpm_monitor')]
    finally:
        h.close()


def _diagnostic_value(h, key):
    values = [kv.value for a in h.diagnostics for s in a.status
              if s.name.startswith('dpm_monitor') for kv in s.values if kv.key == key]
    return values[-1] if values else None


def test_newest_takes_the_newest_record_and_counts_the_rest_as_skipped(context):
    # input_policy newest (the launch's real-time setting): a burst of 400 records between
    # two takes leaves the newest one; the first record is held while the readers are missing.
    h = Harness(context, overrides=[Parameter('input_policy', value='newest'),
                                    Parameter('input_period_s', value=0.2),
                                    Parameter('wait_for_readers', value=2)], model_overrides={})
    try:
        h.sample(0, _x3(0), 0.01)
        h.spin_for(0.5)                    # a take holds it
        for k in range(1, 400):
            h.sample(k * MS, _x3(k), 0.01)
        h.spin_for(0.5)
        assert h.poles == []
        h.probe.create_subscription(JointState, '/dpm_monitor/poles', lambda m: None, DATA_QOS)
        h.probe.create_subscription(JointState, '/dpm_monitor/dominant', lambda m: None,
                                    DATA_QOS)
        assert h.spin_until(lambda: len(h.poles) >= 2), (h.stamps(), h.monitor._taken)
        for k in range(400, 800):
            h.sample(k * MS, _x3(k), 0.01)
        assert h.spin_until(lambda: len(h.poles) >= 3)
        h.spin_for(1.2)                    # a diagnostics period
        # the run's first record, the newest of the first burst, the newest of the second
        assert h.stamps() == [0, 399 * MS, 799 * MS]
        got = h.report_at(799 * MS)
        out = evaluate(PAPER, 1.0, _x3(799), 0.01)
        expected = analyze_poles(MODEL, float(out.k_p), float(out.k_v), _x3(799))
        np.testing.assert_allclose(got.poles, expected.poles, rtol=1e-12)
        assert _diagnostic_value(h, 'records_taken') == '3'
        assert _diagnostic_value(h, 'skipped_controller_records') == '797'
        assert _diagnostic_value(h, 'lost_controller_records') == '0'
        assert h.monitor.losses().missed == 0
    finally:
        h.close()
