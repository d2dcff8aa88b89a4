"""ebac_controller in-process, with its own rclpy Context: samples, faults, parameter changes."""

import math
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from ebac_ros.core import evaluate
from ebac_ros.core.errors import EbacValueError
from ebac_ros.nodes import conversions as conv
from ebac_ros.nodes.ebac_controller import _record, EbacController
from ebac_ros.nodes.executor import make_executor
from ebac_ros.nodes.qos import COMMAND_QOS, CONFIG_QOS, DATA_QOS
from ebac_ros.preset import build_controller, defaults
from ebac_ros.wire.config import config_text, ConfigRecord, parse_config
import procutil
import pytest
from rcl_interfaces.srv import SetParameters
import rclpy
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray, String

pytestmark = pytest.mark.node

PAPER = build_controller(defaults('ebac_controller'))


class Harness:
    """
    The controller plus a probe node that feeds joint states and records the outputs.

    The probe also publishes joint_sim's latched config record (the paper's model), as a
    running joint_sim does, so the stability guard has a model; ``model=False`` leaves it out.
    """

    def __init__(self, context, overrides=(), model=True):
        self.controller = EbacController(context=context, parameter_overrides=list(overrides))
        self.probe = rclpy.create_node('probe', context=context)
        self.model_pub = self.probe.create_publisher(String, '/joint_sim/config', CONFIG_QOS)
        if model:
            self.model_pub.publish(String(data=config_text(
                ConfigRecord('joint_sim', 0, None, defaults('joint_sim')))))
        self.commands, self.states, self.diagnostics = [], [], []
        self.joint_pub = self.probe.create_publisher(JointState, '/joint_states', DATA_QOS)
        self.reference_pub = self.probe.create_publisher(Float64, '/ebac_controller/reference',
                                                         COMMAND_QOS)
        self.probe.create_subscription(Float64MultiArray, '/effort_controller/commands',
                                       self.commands.append, COMMAND_QOS)
        self.probe.create_subscription(JointState, '/ebac_controller/state', self.states.append,
                                       DATA_QOS)
        self.probe.create_subscription(DiagnosticArray, '/diagnostics', self.diagnostics.append,
                                       10)
        self.executor = make_executor(context)
        self.executor.add_node(self.controller)
        self.executor.add_node(self.probe)
        assert self.spin_until(lambda: self.joint_pub.get_subscription_count() >= 1
                               and self.probe.count_publishers('/ebac_controller/state') >= 1
                               and (not model or self.controller._model is not None))
        self.spin_for(0.3)

    def spin_until(self, condition, timeout_s=5.0):
        return procutil.spin_until(self.executor, condition, timeout_s)

    def spin_for(self, wall_s):
        procutil.spin_for(self.executor, wall_s)

    def sample(self, stamp_ns, x3, x4, msg=None):
        """Publish one joint state and wait for the command it gets."""
        n = len(self.commands)
        self.joint_pub.publish(msg or conv.arrays_to_joint_state(stamp_ns, [0, 0, x3, x4], 0.0))
        assert self.spin_until(lambda: len(self.commands) > n), 'no command'
        return self.commands[-1]

    def wait_state(self, stamp_ns):
        assert self.spin_until(lambda: any(
            conv.stamp_to_ns(s.header.stamp) == stamp_ns for s in self.states)), 'no state'
        return next(conv.state_msg_to_control_output(s) for s in self.states
                    if conv.stamp_to_ns(s.header.stamp) == stamp_ns)

    def diagnostics_of_controller(self, level=None):
        return [s for a in self.diagnostics for s in a.status
                if s.name.startswith('ebac_controller') and (level is None or s.level == level)]

    def close(self):
        self.executor.shutdown()
        self.probe.destroy_node()
        self.controller.destroy_node()


@pytest.fixture
def harness(context):
    h = Harness(context)
    yield h
    h.close()


def test_a_sample_gets_the_core_command_and_a_stamped_state(harness):
    command = harness.sample(5_000_000, 0.004, 0.1)
    expected = evaluate(PAPER, 1.0, 0.004, 0.1)
    assert list(command.data) == [float(expected.v)]
    state = harness.wait_state(5_000_000)
    for name in conv.STATE_NAMES:
        assert getattr(state, name) == float(getattr(expected, name))


def test_the_step_counts_from_the_first_sample_of_the_run(context):
    # Real-time stamps are wall clock: step_time_s is a time of the run, from its first sample.
    h = Harness(context, [Parameter('step_time_s', value=0.01),
                          Parameter('step_final', value=0.5)])
    try:
        for stamp_ns in (9_000_000, 18_000_000, 19_000_000):
            h.sample(stamp_ns, 0.0, 0.0)
        assert h.wait_state(9_000_000).r == 0.0
        assert h.wait_state(18_000_000).r == 0.0
        assert h.wait_state(19_000_000).r == 0.5
    finally:
        h.close()


def test_the_topic_reference_is_used_when_selected(harness):
    ok = harness.controller.set_parameters([Parameter('reference_source', value='topic')])
    assert ok[0].successful
    harness.reference_pub.publish(Float64(data=0.25))
    harness.spin_for(0.2)
    harness.sample(1_000_000, 0.001, 0.0)
    assert harness.wait_state(1_000_000).r == 0.25


def test_a_gain_change_applies_from_the_next_sample(harness):
    harness.sample(1_000_000, 0.004, 0.1)
    assert harness.controller.set_parameters([Parameter('k_pf', value=80.0)])[0].successful
    harness.sample(2_000_000, 0.004, 0.1)
    new = evaluate(PAPER.with_changes(k_pf=80.0), 1.0, 0.004, 0.1)
    assert harness.wait_state(1_000_000).k_p == float(evaluate(PAPER, 1.0, 0.004, 0.1).k_p)
    assert harness.wait_state(2_000_000).k_p == float(new.k_p)


def test_the_parameter_services_are_served_off_the_loop_executor(harness):
    # The loop's executor (the harness's) no longer spins the controller, yet SetParameters is
    # answered: its services run on the controller's parameter thread. The change acts from
    # the next sample once the loop runs again, and the config record names that sample.
    h = harness
    services = dict(h.probe.get_service_names_and_types())
    for name in ('describe_parameters', 'get_parameters', 'get_parameter_types',
                 'list_parameters', 'set_parameters', 'set_parameters_atomically'):
        assert f'/ebac_controller/{name}' in services
    h.sample(1_000_000, 0.004, 0.1)
    h.executor.remove_node(h.controller)
    client = h.probe.create_client(SetParameters, '/ebac_controller/set_parameters')
    assert client.wait_for_service(timeout_sec=5.0)
    future = client.call_async(SetParameters.Request(
        parameters=[Parameter('k_pf', value=80.0).to_parameter_msg()]))
    assert h.spin_until(future.done), 'SetParameters not answered while the loop is not spun'
    assert [r.successful for r in future.result().results] == [True]
    assert h.controller.get_parameter('k_pf').value == 80.0
    records = []
    h.probe.create_subscription(String, '/ebac_controller/config',
                                lambda m: records.append(parse_config(m.data)), CONFIG_QOS)
    h.executor.add_node(h.controller)
    h.sample(2_000_000, 0.004, 0.1)
    new = evaluate(PAPER.with_changes(k_pf=80.0), 1.0, 0.004, 0.1)
    assert h.wait_state(2_000_000).k_p == float(new.k_p)
    assert h.spin_until(lambda: any(r.parameters['k_pf'] == 80.0 for r in records))
    assert [r.stamp_ns for r in records if r.parameters['k_pf'] == 80.0] == [2_000_000]


@pytest.mark.parametrize('param, value', [
    ('k_pf', -1.0), ('k_pf', 0.0), ('alpha', 5), ('alpha', 'two'), ('alpha', math.nan),
    ('beta', -0.5), ('law', 'pid'), ('kp_law', 'cubic'), ('effort_limit', 0.0),
    ('feedback_joint', 'motor_joint'),
])
def test_invalid_values_are_refused_by_name_and_nothing_changes(harness, param, value):
    before = harness.controller.get_parameter(param).value
    result = harness.controller.set_parameters([Parameter(param, value=value)])[0]
    assert not result.successful
    assert result.reason.startswith(f'{param}: ')
    assert harness.controller.get_parameter(param).value == before
    harness.sample(3_000_000, 0.004, 0.1)
    assert harness.wait_state(3_000_000).k_p == float(evaluate(PAPER, 1.0, 0.004, 0.1).k_p)


def test_the_effort_limit_clips_the_command(harness):
    assert harness.controller.set_parameters([Parameter('effort_limit', value=0.1)])[0]\
        .successful
    assert list(harness.sample(1_000_000, 0.0, 0.0).data) == [0.1]


def test_malformed_joint_states_get_a_safe_command_and_a_diagnostic(harness):
    missing = conv.arrays_to_joint_state(1_000_000, [0, 0, 0.001, 0], 0.0)
    missing.name = ['motor_joint', 'other_joint']
    assert list(harness.sample(0, 0, 0, msg=missing).data) == [0.0]
    nan = conv.arrays_to_joint_state(2_000_000, [0, 0, math.nan, 0], 0.0)
    assert list(harness.sample(0, 0, 0, msg=nan).data) == [0.0]
    assert harness.spin_until(lambda: harness.diagnostics_of_controller(DiagnosticStatus.WARN))
    warn = harness.diagnostics_of_controller(DiagnosticStatus.WARN)[0]
    assert 'malformed' in warn.message
    # No state record for a malformed sample, and the node keeps working.
    assert not harness.states
    command = harness.sample(3_000_000, 0.004, 0.1)
    assert list(command.data) == [float(evaluate(PAPER, 1.0, 0.004, 0.1).v)]


def test_no_real_error_root_falls_back_to_fixed_gains(harness):
    x3 = 0.02  # beyond the 0.015891 where e = r - K_p(e) x3 has a real root (docs/model.md)
    command = harness.sample(1_000_000, x3, 0.0)
    fixed = evaluate(PAPER.with_changes(law='fixed'), 1.0, x3, 0.0)
    assert list(command.data) == [float(fixed.v)]
    assert harness.wait_state(1_000_000).k_p == 70.0
    assert harness.spin_until(lambda: any('fixed gains' in s.message for s in
                                          harness.diagnostics_of_controller()))


def test_missing_joint_states_give_a_safe_command_and_an_error(context):
    h = Harness(context, [Parameter('state_timeout_s', value=0.05)])
    try:
        h.sample(1_000_000, 0.004, 0.1)
        n = len(h.commands)
        assert h.spin_until(lambda: h.diagnostics_of_controller(DiagnosticStatus.ERROR), 3.0)
        assert len(h.commands) > n and list(h.commands[-1].data) == [0.0]
        assert 'no joint state' in h.diagnostics_of_controller(DiagnosticStatus.ERROR)[0].message
        # States come back: commands follow the law again.
        command = h.sample(2_000_000, 0.004, 0.1)
        assert list(command.data) == [float(evaluate(PAPER, 1.0, 0.004, 0.1).v)]
    finally:
        h.close()


def test_a_second_joint_gets_zero(context):
    h = Harness(context, [Parameter('joints', value=['motor_joint', 'spare_joint'])])
    try:
        data = list(h.sample(1_000_000, 0.004, 0.1).data)
        assert data == [float(evaluate(PAPER, 1.0, 0.004, 0.1).v), 0.0]
    finally:
        h.close()


JOINTS_3 = [f'motor_joint_{i}' for i in (1, 2, 3)]
FEEDBACK_3 = [f'link_joint_{i}' for i in (1, 2, 3)]


def test_one_ebac_per_feedback_joint_and_the_state_of_the_first(context):
    h = Harness(context, [Parameter('joints', value=JOINTS_3),
                          Parameter('feedback_joints', value=FEEDBACK_3)])
    try:
        # Three different joints in one message, their pairs out of order: paired by name.
        links = [(0.004, 0.1), (0.001, -0.2), (0.02, 0.0)]   # the last: fixed-gain fallback
        msg = conv.joints_to_joint_state(
            7_000_000, [[0.0, 0.0, x3, x4] for x3, x4 in links], [0.0] * 3)
        order = [4, 5, 0, 1, 2, 3]
        for field in ('name', 'position', 'velocity', 'effort'):
            values = list(getattr(msg, field))
            setattr(msg, field, [values[i] for i in order])
        data = list(h.sample(0, 0, 0, msg=msg).data)
        fallback = PAPER.with_changes(law='fixed')
        expected = [float(evaluate(PAPER, 1.0, *links[0]).v),
                    float(evaluate(PAPER, 1.0, *links[1]).v),
                    float(evaluate(fallback, 1.0, *links[2]).v)]
        assert data == expected
        state = h.wait_state(7_000_000)
        assert state.v == expected[0]
        assert h.spin_until(lambda: any('fixed gains' in s.message for s in
                                        h.diagnostics_of_controller()))
        # The fast path (the layout learnt) gives the same; a NaN in any joint: all safe.
        assert list(h.sample(0, 0, 0, msg=msg).data) == expected
        bad = conv.joints_to_joint_state(8_000_000, [[0.0, 0.0, 0.0, 0.0],
                                                     [0.0, 0.0, math.nan, 0.0],
                                                     [0.0, 0.0, 0.0, 0.0]], [0.0] * 3)
        assert list(h.sample(0, 0, 0, msg=bad).data) == [0.0] * 3
    finally:
        h.close()


@pytest.mark.parametrize('feedback', [FEEDBACK_3[:2], ['link_joint_1', '', 'link_joint_3']])
def test_feedback_joints_that_do_not_pair_with_joints_are_refused_at_start(context, feedback):
    with pytest.raises(EbacValueError, match='feedback_joints: .* does not pair'):
        EbacController(context=context, parameter_overrides=[
            Parameter('joints', value=JOINTS_3), Parameter('feedback_joints', value=feedback)])


def test_the_config_record_names_feedback_joints_only_when_set():
    values = defaults('ebac_controller')
    assert set(_record(values)) == set(values) - {'feedback_joints'}
    values['feedback_joints'] = FEEDBACK_3
    assert _record(values) == values


def _now_ns():
    return time.time_ns()


def test_a_state_older_than_max_state_age_gets_the_safe_command_and_no_answer(context):
    h = Harness(context, [Parameter('max_state_age_s', value=0.01)])
    try:
        fresh = _now_ns()
        h.sample(fresh, 0.004, 0.1)
        old = _now_ns() - 50_000_000            # 50 ms old when it arrives
        assert list(h.sample(old, 0.004, 0.1).data) == [0.0]
        h.spin_for(0.2)
        stamps = [conv.stamp_to_ns(s.header.stamp) for s in h.states]
        assert fresh in stamps and old not in stamps
        assert h.controller._too_old == 1 and h.controller._dropped == 1
        record = h.wait_state(fresh)
        assert record.v == float(evaluate(PAPER, 1.0, 0.004, 0.1).v)
    finally:
        h.close()


def test_the_record_carries_the_cycle_timing(context):
    h = Harness(context)
    try:
        stamp = _now_ns()
        h.sample(stamp, 0.004, 0.1)
        h.wait_state(stamp)
        msg = next(s for s in h.states if conv.stamp_to_ns(s.header.stamp) == stamp)
        values = dict(zip(msg.name, msg.position))
        assert 0.0 <= values['state_age_s'] < 5.0
        assert 0.0 < values['execution_time_s'] < 1.0
        assert values['dropped_states'] == 0.0
    finally:
        h.close()


def test_after_a_pause_the_step_restarts_from_the_current_output(context):
    # Bumpless: the first state after the controller went stale starts the run again with
    # r = K_p(0) x3 (e = 0), and the step to step_final follows step_time_s later.
    h = Harness(context, [Parameter('state_timeout_s', value=0.05),
                          Parameter('step_time_s', value=0.02)])
    try:
        t0 = _now_ns()
        h.sample(t0, 0.0, 0.0)
        h.sample(t0 + 30_000_000, 0.0, 0.0)
        assert h.wait_state(t0 + 30_000_000).r == 1.0
        assert h.spin_until(lambda: h.controller._stale, timeout_s=3.0)
        t1 = _now_ns()
        r = []
        for stamp in (t1, t1 + 10_000_000, t1 + 25_000_000):
            h.sample(stamp, 0.01, 0.0)
            r.append(h.wait_state(stamp))     # one at a time: a newer one would supersede it
        assert r[0].r == pytest.approx(70.0 * 0.01) and abs(r[0].e) < 1e-12
        assert r[1].r == pytest.approx(0.7)
        assert r[2].r == 1.0
    finally:
        h.close()
