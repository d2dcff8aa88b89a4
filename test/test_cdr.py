"""
The hand-laid CDR layouts of the loop's topics against rclpy's and rosbags' serializers.

Oracles: ``rclpy.serialization`` (the rmw_fastrtps typesupport the nodes run on) and the rosbags
Jazzy typestore (an independent CDR implementation, also for big-endian data).
"""

import math

from ebac_ros.core import ControlOutput
from ebac_ros.nodes import conversions as conv
from ebac_ros.wire import cdr
import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.typesys import get_typestore, Stores
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

pytestmark = pytest.mark.node

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
NS_3 = 3_000_000_007


def _joint_state(names, position, velocity=(), effort=(), frame_id='', stamp_ns=0):
    msg = JointState(name=list(names), position=list(position), velocity=list(velocity),
                     effort=list(effort))
    msg.header.frame_id = frame_id
    msg.header.stamp = conv.ns_to_stamp(stamp_ns)
    return msg


SHAPES = [
    (('motor_joint', 'link_joint'), (1.5, 3.5), (2.5, 4.5), (5.5, 0.0), ''),
    (conv.STATE_NAMES, tuple(float(i) for i in range(7)), (), (), ''),
    (('a',), (1.0,), (), (2.0,), 'base_link'),
    (('j1', 'joint_two', 'x'), (1.0, -2.0, 3.0), (0.5, 0.25, -1e300), (), 'odd'),
    ((), (), (), (), ''),
]


@pytest.mark.parametrize('names, position, velocity, effort, frame_id', SHAPES)
def test_joint_state_layout_matches_rclpy(names, position, velocity, effort, frame_id):
    layout = cdr.JointStateLayout(names, len(position), len(velocity), len(effort), frame_id)
    data = layout.pack(1_234_567_891, position, velocity, effort)
    msg = deserialize_message(data, JointState)
    assert list(msg.name) == list(names)
    assert msg.header.frame_id == frame_id
    assert conv.stamp_to_ns(msg.header.stamp) == 1_234_567_891
    assert (tuple(msg.position), tuple(msg.velocity), tuple(msg.effort)) == (
        position, velocity, effort)
    # and what rclpy writes reads back (rclpy may append padding: allowed)
    theirs = serialize_message(_joint_state(names, position, velocity, effort, frame_id,
                                            7_000_000_001))
    assert layout.matches(theirs)
    assert layout.unpack(theirs) == (7_000_000_001, position, velocity, effort)


def test_joint_state_layout_reads_big_endian_from_rosbags():
    names, position, velocity, effort = ('motor_joint', 'link_joint'), (1.0, 2.0), (3.0, 4.0), ()
    ts = TYPESTORE.types
    stamp = ts['builtin_interfaces/msg/Time'](sec=3, nanosec=9)
    msg = ts['sensor_msgs/msg/JointState'](
        header=ts['std_msgs/msg/Header'](stamp=stamp, frame_id='f'),
        name=list(names), position=np.array(position), velocity=np.array(velocity),
        effort=np.array([]))
    data = bytes(TYPESTORE.serialize_cdr(msg, 'sensor_msgs/msg/JointState',
                                         little_endian=False))
    little = cdr.JointStateLayout(names, 2, 2, 0, 'f')
    big = cdr.JointStateLayout(names, 2, 2, 0, 'f', endian='>')
    assert not little.matches(data)
    assert big.unpack(data) == (3_000_000_009, position, velocity, effort)
    assert bytes(big.pack(3_000_000_009, position, velocity)) == data


def test_joint_state_layout_refuses_other_shapes():
    layout = cdr.JointStateLayout(('motor_joint', 'link_joint'), 2, 2, 2)
    for other in (_joint_state(('motor_joint', 'link_jointX'), (1, 2), (3, 4), (5, 6)),
                  _joint_state(('motor_joint', 'link_joint'), (1, 2), (3, 4), ()),
                  _joint_state(('motor_joint', 'link_joint'), (1, 2), (3, 4), (5, 6), 'x'),
                  _joint_state(('link_joint', 'motor_joint'), (1, 2), (3, 4), (5, 6))):
        data = serialize_message(other)
        assert not layout.matches(data)
        assert layout.unpack(data) is None
    assert layout.unpack(b'\x00\x01\x00\x00') is None
    with pytest.raises(ValueError):
        layout.pack(0, (1.0,), (2.0, 3.0), (4.0, 5.0))


def test_float64_multiarray_layout_matches_rclpy():
    layout = cdr.Float64MultiArrayLayout(1)
    data = layout.pack((7.25,))
    assert list(deserialize_message(data, Float64MultiArray).data) == [7.25]
    assert layout.unpack(serialize_message(Float64MultiArray(data=[-3.0]))) == (-3.0,)
    msg = Float64MultiArray(data=[1.0, 2.0])
    msg.layout.dim = [MultiArrayDimension(label='joints', size=2, stride=2)]
    msg.layout.data_offset = 3
    with_dims = cdr.Float64MultiArrayLayout(2, [('joints', 2, 2)], 3)
    assert with_dims.unpack(serialize_message(msg)) == (1.0, 2.0)
    back = deserialize_message(with_dims.pack((1.0, 2.0)), Float64MultiArray)
    assert back.layout.dim[0].label == 'joints' and back.layout.data_offset == 3
    assert layout.unpack(serialize_message(msg)) is None
    assert cdr.Float64MultiArrayLayout(0).unpack(
        serialize_message(Float64MultiArray())) == ()


def test_time_and_stamp():
    data = cdr.pack_time(12_000_000_345)
    assert conv.stamp_to_ns(deserialize_message(data, Clock).clock) == 12_000_000_345
    assert conv.stamp_to_ns(deserialize_message(conv.clock_bytes(5), Clock).clock) == 5
    assert cdr.stamp_ns_of(serialize_message(_joint_state((), (), stamp_ns=42))) == 42
    with pytest.raises(ValueError):
        cdr.stamp_ns_of(b'\x00\x01')


@pytest.mark.parametrize('endian', ['<', '>'])
@pytest.mark.parametrize('names, position, velocity, effort, frame_id', SHAPES)
def test_the_vectorised_path_equals_the_scalar_path(names, position, velocity, effort,
                                                    frame_id, endian):
    """pack_many/unpack_many and the layout read back from bytes, against pack and rosbags."""
    layout = cdr.JointStateLayout(names, len(position), len(velocity), len(effort), frame_id,
                                  endian)
    k = 4
    stamps = np.array([0, 1, NS_3, 2 ** 31 * 10 ** 9 - 1])
    scale = np.arange(1, k + 1)[:, None]
    arrays = [scale * np.array(a, dtype=float).reshape(1, -1) for a in (position, velocity,
                                                                        effort)]
    many = layout.pack_many(stamps, *arrays)
    for i in range(k):
        assert many[i] == layout.pack(int(stamps[i]), *(tuple(a[i]) for a in arrays))
        msg = TYPESTORE.deserialize_cdr(many[i], 'sensor_msgs/msg/JointState')
        assert list(msg.name) == list(names) and msg.header.frame_id == frame_id
        assert msg.header.stamp.sec * 10 ** 9 + msg.header.stamp.nanosec == stamps[i]
    read = cdr.read_joint_state_layout(many[0])
    assert (read.names, read.counts, read.frame_id, read.endian) == (
        layout.names, layout.counts, layout.frame_id, endian)
    rows = np.frombuffer(b''.join(many), dtype=np.uint8).reshape(k, -1)
    assert layout.rows_match(rows).all()
    stamp, *back = layout.unpack_many(rows)
    np.testing.assert_array_equal(stamp, stamps)
    for ours, theirs in zip(back, arrays):
        np.testing.assert_array_equal(ours, theirs.reshape(k, -1))
    changed = rows.copy()
    changed[1, 12] ^= 1                   # a byte of frame_id's length: another shape
    assert list(layout.rows_match(changed)) == [True, False, True, True]


def test_layouts_read_from_bytes_refuse_what_is_not_the_message():
    for bad in (b'', b'\x01\x01\x00\x00', b'\x00\x01\x00\x00\x01',
                b'\x00\x01\x00\x00' + bytes(8) + b'\xff\x00\x00\x00'):
        with pytest.raises(ValueError):
            cdr.read_joint_state_layout(bad)
    with pytest.raises(ValueError):
        cdr.read_float64_layout(b'\x00\x01\x00\x00' + bytes(7))
    msg = Float64MultiArray(data=[1.0, 2.0])
    msg.layout.dim = [MultiArrayDimension(label='joints', size=2, stride=2)]
    read = cdr.read_float64_multiarray_layout(serialize_message(msg))
    assert read.n_data == 2 and read.unpack(serialize_message(msg)) == (1.0, 2.0)


def test_string_and_restamp_against_rclpy():
    from std_msgs.msg import String
    for text in ('', 'a', 'node: /x\nsequence: 3\n', 'fünf'):
        data = cdr.pack_string(text)
        assert deserialize_message(data, String).data == text
        assert cdr.unpack_string(serialize_message(String(data=text))) == text
    with pytest.raises(ValueError):
        cdr.unpack_string(b'\x00\x01\x00\x00\x09\x00\x00\x00abc')
    data = serialize_message(_joint_state(('a',), (1.0,), stamp_ns=5))
    moved = deserialize_message(cdr.restamp(data, 7_000_000_009), JointState)
    assert conv.stamp_to_ns(moved.header.stamp) == 7_000_000_009 and list(moved.position) == [1.0]


def test_layout_cache_most_recent_first_and_bounded():
    cache = cdr.LayoutCache(limit=2)
    layouts = [cdr.Float64MultiArrayLayout(n) for n in (1, 2, 3)]
    for layout in layouts:
        cache.learn(layout)
    assert len(cache) == 2
    assert cache.find(layouts[0].pack((1.0,))) is None            # pushed out
    assert cache.find(layouts[1].pack((1.0, 2.0))) is layouts[1]
    assert cache.find(layouts[2].pack((1.0, 2.0, 3.0))) is layouts[2]


# -- the nodes' readers and writers ------------------------------------------------------------

def test_loop_writers_equal_the_message_functions():
    x, tau = (0.1, -0.2, 0.3, -0.4), 0.5
    ours = deserialize_message(conv.joint_state_bytes(5_000_000, x, tau), JointState)
    ref = conv.arrays_to_joint_state(5_000_000, x, tau)
    # Field by field: rclpy's own serialization leaves alignment padding unset.
    assert ours == ref
    out = ControlOutput(e=0.1, k_p=70.2, k_v=5.4, u=0.3, v=0.7, r=1.0, y=0.9)
    stats = (0.0012, 3e-5, 0.001, 4.0)
    state = deserialize_message(conv.control_output_to_state_bytes(out, 9, 0.01, -0.2, stats),
                                JointState)
    assert state == conv.control_output_to_state_msg(out, 9, 0.01, -0.2, stats=stats)
    command = deserialize_message(conv.command_bytes((0.25, 0.0)), Float64MultiArray)
    assert list(command.data) == [0.25, 0.0]


def test_feedback_reader_equals_feedback_of_on_both_paths():
    reader = conv.FeedbackReader('link_joint')
    good = serialize_message(conv.arrays_to_joint_state(3_000_000, (1, 2, 3, 4), 0.0))
    expected = conv.feedback_of(deserialize_message(good, JointState), 'link_joint')
    assert reader.read(good) == expected      # exact path, learns the layout
    assert len(reader._layouts) == 1
    assert reader.read(good) == expected      # fast path
    other = serialize_message(_joint_state(('link_joint',), (0.5,), (0.25,), (), 'f', 7))
    assert reader.read(other) == (7, 0.5, 0.25)
    bad = {
        'nan': conv.arrays_to_joint_state(1, (0, 0, math.nan, 0), 0.0),
        'inf velocity': conv.arrays_to_joint_state(1, (0, 0, 0, math.inf), 0.0),
        'no joint': _joint_state(('motor_joint',), (1.0,), (2.0,)),
        'short': _joint_state(('motor_joint', 'link_joint'), (1.0, 2.0), (2.0,)),
    }
    for name, msg in bad.items():
        data = serialize_message(msg)
        with pytest.raises(conv.MessageError) as ours:
            reader.read(data)
        with pytest.raises(conv.MessageError) as theirs:
            conv.feedback_of(msg, 'link_joint')
        assert str(ours.value) == str(theirs.value), name
    # NaN in a learnt layout is refused on the fast path too
    nan_same_layout = serialize_message(conv.arrays_to_joint_state(2, (0, 0, math.nan, 0), 0.0))
    assert reader._layouts.find(nan_same_layout) is not None
    with pytest.raises(conv.MessageError, match='non-finite'):
        reader.read(nan_same_layout)
    with pytest.raises(conv.MessageError, match='not a sensor_msgs/JointState'):
        reader.read(b'\x00\x01\x00\x00garbage!')


def test_command_reader_equals_command_from_msg():
    reader = conv.CommandReader(1)
    assert reader.read(conv.command_bytes((0.5,))) == (0.5,)
    assert reader.read(serialize_message(Float64MultiArray(data=[-1.5]))) == (-1.5,)
    for data in ([math.nan], [1.0, 2.0], []):
        msg = Float64MultiArray(data=data)
        with pytest.raises(conv.MessageError) as ours:
            reader.read(serialize_message(msg))
        with pytest.raises(conv.MessageError) as theirs:
            conv.command_from_msg(msg, 1)
        assert str(ours.value) == str(theirs.value)
    with pytest.raises(conv.MessageError, match='non-finite'):
        reader.read(conv.command_bytes((math.inf,)))
    with pytest.raises(conv.MessageError, match='not a std_msgs/Float64MultiArray'):
        reader.read(b'\x00\x01\x00\x00\xff\xff\xff\xff')


def test_several_joints_writer_and_readers_equal_the_message_functions():
    xs = [(0.1, -0.2, 0.3, -0.4), (1.5, 2.5, -3.5, 4.5), (0.0, 0.0, 1e-3, -1e300)]
    taus = (0.5, -0.25, 7.0)
    ours = deserialize_message(conv.joints_state_bytes(5_000_000, xs, taus), JointState)
    ref = conv.joints_to_joint_state(5_000_000, xs, taus)
    for field in ('name', 'position', 'velocity', 'effort'):
        assert list(getattr(ours, field)) == list(getattr(ref, field))
    assert conv.stamp_to_ns(ours.header.stamp) == 5_000_000
    joints = ('link_joint_3', 'link_joint_1')
    reader = conv.FeedbacksReader(joints)
    good = serialize_message(ref)
    expected = (5_000_000, (1e-3, 0.3), (-1e300, -0.4))
    assert reader.read(good) == expected      # exact path, learns the layout
    assert len(reader._layouts) == 1
    assert reader.read(good) == expected      # fast path
    ok = conv.joints_to_joint_state(1, [(0, 0, 0, 0)] * 3, (0.0,) * 3)
    bad = {
        'nan': conv.joints_to_joint_state(1, [(0, 0, 0, 0), (0, 0, 0, 0), (0, 0, math.nan, 0)],
                                          (0.0,) * 3),
        'no joint': conv.joints_to_joint_state(1, [(0, 0, 0, 0)] * 2, (0.0,) * 2),
        'short': _joint_state(ok.name, ok.position, ok.velocity[:-1]),
    }
    for name, msg in bad.items():
        data = serialize_message(msg)
        with pytest.raises(conv.MessageError) as ours_error:
            reader.read(data)
        with pytest.raises(conv.MessageError) as theirs:
            for joint in joints:
                conv.feedback_of(msg, joint)
        assert str(ours_error.value) == str(theirs.value), name
    assert reader._layouts.find(serialize_message(bad['nan'])) is not None   # the fast path
    commands = conv.CommandReader(3)
    assert commands.read(conv.command_bytes((0.25, -1.0, 2.0))) == (0.25, -1.0, 2.0)
    with pytest.raises(conv.MessageError, match='1 entries, expected 3'):
        commands.read(conv.command_bytes((0.25,)))
