"""Message <-> numpy conversions: layouts of the contract table and validation of inputs."""

import math

from ebac_ros.core import analyze_poles, ControlOutput, evaluate, PoleReport
from ebac_ros.nodes import conversions as conv
from ebac_ros.preset import build_controller, build_model, load_preset
import numpy as np
import pytest
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from visualization_msgs.msg import Marker

pytestmark = pytest.mark.node


@pytest.fixture(scope='module')
def paper():
    values = load_preset('paper')
    return build_model(values['joint_sim']), build_controller(values['ebac_controller'])


def _joint_state(names=('motor_joint', 'link_joint'), position=(0.1, 0.2),
                 velocity=(0.3, 0.4), effort=(5.0, 0.0), stamp_ns=1_500_000_000):
    msg = JointState()
    msg.header.stamp = conv.ns_to_stamp(stamp_ns)
    msg.name = list(names)
    msg.position = list(position)
    msg.velocity = list(velocity)
    msg.effort = list(effort)
    return msg


def test_stamps_round_trip_in_integer_nanoseconds():
    for ns in (0, 1, 999_999_999, 1_000_000_000, 123_456_789_012_345):
        assert conv.stamp_to_ns(conv.ns_to_stamp(ns)) == ns
    stamp = conv.ns_to_stamp(2_000_000_001)
    assert (stamp.sec, stamp.nanosec) == (2, 1)
    assert conv.clock_msg(5_000_000).clock.nanosec == 5_000_000


def test_the_stamp_is_read_from_serialized_messages():
    msg = _joint_state(stamp_ns=7_250_000_123)
    assert conv.cdr_stamp_ns(serialize_message(msg)) == 7_250_000_123
    with pytest.raises(conv.MessageError):
        conv.cdr_stamp_ns(b'\x00\x01')


def test_joint_state_layout_of_the_contract():
    msg = conv.arrays_to_joint_state(3_000_000, [1.0, 2.0, 3.0, 4.0], 9.0)
    assert list(msg.name) == ['motor_joint', 'link_joint']
    assert list(msg.position) == [1.0, 3.0]
    assert list(msg.velocity) == [2.0, 4.0]
    assert list(msg.effort) == [9.0, 0.0]
    assert conv.stamp_to_ns(msg.header.stamp) == 3_000_000
    assert msg.header.frame_id == ''
    sample = conv.joint_state_to_arrays(msg)
    np.testing.assert_array_equal(sample.plant_state(), [1.0, 2.0, 3.0, 4.0])
    np.testing.assert_array_equal(sample.effort, [9.0, 0.0])
    # A reused message is filled in place.
    again = conv.arrays_to_joint_state(4_000_000, [0.0, 0.0, 5.0, 0.0], 1.0, msg)
    assert again is msg and list(msg.position) == [0.0, 5.0]


def test_feedback_is_found_by_name_in_any_order():
    msg = _joint_state(names=('link_joint', 'motor_joint'), position=(0.2, 0.1),
                       velocity=(0.4, 0.3))
    assert conv.feedback_of(msg, 'link_joint') == (1_500_000_000, 0.2, 0.4)
    sample = conv.joint_state_to_arrays(msg)
    np.testing.assert_array_equal(sample.position, [0.1, 0.2])


@pytest.mark.parametrize('kwargs, words', [
    ({'names': ('motor_joint',), 'position': (0.1,), 'velocity': (0.3,), 'effort': (0.0,)},
     'no joint'),
    ({'position': (0.1,)}, 'do not match'),
    ({'velocity': ()}, 'do not match'),
    ({'effort': (1.0,)}, 'do not match'),
    ({'position': (0.1, math.nan)}, 'non-finite'),
    ({'velocity': (0.3, math.inf)}, 'non-finite'),
])
def test_malformed_joint_states_raise_message_error(kwargs, words):
    msg = _joint_state(**kwargs)
    with pytest.raises(conv.MessageError, match=words):
        conv.feedback_of(msg, 'link_joint')
    with pytest.raises(conv.MessageError):
        conv.joint_state_to_arrays(msg)


def test_effort_may_be_empty():
    sample = conv.joint_state_to_arrays(_joint_state(effort=()))
    assert np.all(np.isnan(sample.effort))


def test_controller_state_round_trip(paper):
    _, params = paper
    out = evaluate(params, 1.0, 0.005, 0.2)
    msg = conv.control_output_to_state_msg(out, 42_000_000, 0.005, 0.2,
                                           stats=(0.0012, 3e-5, 0.001, 4.0))
    assert list(msg.name) == ['e', 'k_p', 'k_v', 'u', 'v', 'r', 'y', 'x3', 'x4', 'state_age_s',
                              'execution_time_s', 'periodicity_s', 'dropped_states']
    assert list(msg.position)[-4:] == [0.0012, 3e-5, 0.001, 4.0]
    assert conv.state_age_s(conv.control_output_to_state_bytes(
        out, 42_000_000, 0.005, 0.2, (0.0012, 3e-5, 0.001, 4.0))) == 0.0012
    assert conv.state_msg_link_state(msg) == (0.005, 0.2)
    assert len(msg.velocity) == 0 and len(msg.effort) == 0
    assert conv.stamp_to_ns(msg.header.stamp) == 42_000_000
    back = conv.state_msg_to_control_output(msg)
    for name in conv.STATE_NAMES:
        assert getattr(back, name) == float(getattr(out, name))
    msg.name, msg.position = list(msg.name)[:9], list(msg.position)[:8]
    with pytest.raises(conv.MessageError):
        conv.state_msg_link_state(msg)
    msg.name, msg.position = list(msg.name)[:7], list(msg.position)[:6]
    with pytest.raises(conv.MessageError):
        conv.state_msg_to_control_output(msg)


def test_commands_are_validated():
    msg = conv.command_msg([0.5])
    assert isinstance(msg, Float64MultiArray) and list(msg.data) == [0.5]
    assert conv.command_from_msg(msg) == (0.5,)
    for data, words in (([], '0 entries'), ([1.0, 2.0], '2 entries'),
                        ([math.nan], 'non-finite'), ([math.inf], 'non-finite')):
        with pytest.raises(conv.MessageError, match=words):
            conv.command_from_msg(conv.command_msg(data))


def test_pole_messages_round_trip(paper):
    model, _ = paper
    report = analyze_poles(model, 210.0, 2.02, 0.0)
    poles_msg, dominant_msg = conv.pole_report_to_msgs(report, 10_000_000)
    assert list(poles_msg.name) == [f'p{i}' for i in range(len(report.poles))]
    assert list(dominant_msg.name) == list(conv.DOMINANT_NAMES)
    assert poles_msg.header.stamp == dominant_msg.header.stamp
    # Hidden (cancelled) modes are not published.
    for hidden in report.hidden:
        assert np.min(np.abs(conv.poles_from_msg(poles_msg) - hidden)) > 1e-3
    back = conv.msgs_to_pole_report(poles_msg, dominant_msg)
    assert isinstance(back, PoleReport)
    np.testing.assert_allclose(back.poles, report.poles)
    np.testing.assert_allclose(back.dominant.poles, report.dominant.poles)
    assert back.dominant.zeta == report.dominant.zeta
    assert back.margin_rad_s == report.margin_rad_s
    assert back.dominant.bandwidth_3db_rad_s == report.dominant.bandwidth_3db_rad_s


def test_pole_markers_are_points(paper):
    model, _ = paper
    report = analyze_poles(model, 70.0, 5.5, 0.0)
    markers = conv.pole_report_to_markers(report, 0)
    assert [m.type for m in markers.markers] == [Marker.POINTS, Marker.POINTS]
    assert len(markers.markers[0].points) == len(report.poles)
    assert markers.markers[1].points[0].x == pytest.approx(report.dominant.poles[0].real * 0.01)


def test_control_output_fields_are_the_state_names():
    assert tuple(ControlOutput.__dataclass_fields__) == conv.STATE_NAMES


def test_joint_names_of_several_joints_are_numbered_pairs():
    assert conv.joint_names(1) == ('motor_joint', 'link_joint')
    assert conv.joint_names(3) == ('motor_joint_1', 'link_joint_1', 'motor_joint_2',
                                   'link_joint_2', 'motor_joint_3', 'link_joint_3')


def test_a_joint_state_of_several_joints_has_every_pair():
    xs = [[1.0, 2.0, 3.0, 4.0], [5.0, 6.0, 7.0, 8.0]]
    msg = conv.joints_to_joint_state(3_000_000, xs, [9.0, 10.0])
    assert list(msg.position) == [1.0, 3.0, 5.0, 7.0]
    assert list(msg.velocity) == [2.0, 4.0, 6.0, 8.0]
    assert list(msg.effort) == [9.0, 0.0, 10.0, 0.0]
    for i, x in enumerate(xs, start=1):
        sample = conv.joint_state_to_arrays(msg, (f'motor_joint_{i}', f'link_joint_{i}'))
        np.testing.assert_array_equal(sample.plant_state(), x)
    one = conv.joints_to_joint_state(3_000_000, xs[:1], [9.0])
    assert serialize_message(one) == serialize_message(
        conv.arrays_to_joint_state(3_000_000, xs[0], 9.0))
