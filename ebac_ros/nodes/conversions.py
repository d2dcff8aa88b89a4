"""
Message <-> numpy: the one module that knows both the ROS messages and the core's types.

The layouts of the topics (names, units, which array holds what, N joints in one
``/joint_states``: :func:`joint_names`) are the README's topic table. Incoming messages are
validated here; anything malformed raises :class:`MessageError`, which the nodes catch at the
ROS boundary (log, diagnostic, safe output), so that a bad message never stops a node.

The loop's hot path (joint state -> controller -> command -> joint_sim, and the controller's
state record) moves serialized bytes: :data:`JOINT_STATE_LAYOUT`, :data:`STATE_LAYOUT` and
:func:`command_bytes` write them, :class:`FeedbackReader` (:class:`FeedbacksReader` for several
joints) and :class:`CommandReader` read them (:mod:`ebac_ros.wire.cdr`), on a fast path only for
a layout learnt from a message rclpy deserialized and the message-object function validated;
any other message takes that exact path, so both accept and refuse the same messages.
"""

from dataclasses import dataclass
import math
import struct
from typing import Any, Dict, List, Optional, Sequence, Tuple

from builtin_interfaces.msg import Time
from ebac_ros.core import ControlOutput, DominantPair, PoleReport
from ebac_ros.core.errors import EbacError
from ebac_ros.core.poles import dominant_pair_of
from ebac_ros.wire import cdr
from ebac_ros.wire.topics import (  # noqa: F401  (also the names users of this module know)
    DOMINANT_NAMES, JOINT_NAMES, LINK_JOINT, MOTOR_JOINT, STATE_FULL_NAMES, STATE_NAMES,
    STATE_RECORD_NAMES, STATE_STATS_NAMES)
from geometry_msgs.msg import Point
import numpy as np
from numpy.typing import ArrayLike, NDArray
from rclpy.serialization import deserialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import ColorRGBA, Float64MultiArray
from visualization_msgs.msg import Marker, MarkerArray

FloatArray = NDArray[np.float64]

NS_PER_S = 1_000_000_000


class MessageError(EbacError, ValueError):
    """A message that does not have the layout or values its topic requires."""


# -- stamps -------------------------------------------------------------------------------------

def stamp_to_ns(stamp: Time) -> int:
    """Return a ``builtin_interfaces/Time`` as integer nanoseconds."""
    return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)


def ns_to_stamp(stamp_ns: int) -> Time:
    """Return integer nanoseconds as a ``builtin_interfaces/Time``."""
    sec, nanosec = divmod(int(stamp_ns), NS_PER_S)
    return Time(sec=sec, nanosec=nanosec)


def set_stamp(stamp: Time, stamp_ns: int) -> None:
    """Write integer nanoseconds into an existing ``Time`` (no new message)."""
    sec, nanosec = divmod(int(stamp_ns), NS_PER_S)
    stamp.sec = sec
    stamp.nanosec = nanosec


def clock_msg(stamp_ns: int) -> Clock:
    """Return the ``/clock`` message of a sample time."""
    return Clock(clock=ns_to_stamp(stamp_ns))


def clock_bytes(stamp_ns: int) -> bytes:
    """Return :func:`clock_msg`'s message serialized (a Time is the whole message)."""
    return cdr.pack_time(stamp_ns)


def cdr_stamp_ns(data: bytes) -> int:
    """
    Return the header stamp of a serialized message whose first field is a std_msgs/Header.

    So a raw subscription can decide by stamp whether a message is worth deserializing
    (:func:`ebac_ros.wire.cdr.stamp_ns_of`). Raises :class:`MessageError` for a too short message.
    """
    try:
        return cdr.stamp_ns_of(data)
    except ValueError as err:
        raise MessageError(str(err)) from None


def _deserialize(data: bytes, msg_type: type, what: str) -> Any:
    try:
        return deserialize_message(data, msg_type)
    except RuntimeError as err:
        raise MessageError(f'not a {what} ({len(data)} bytes): {err}') from None


# -- joint states -------------------------------------------------------------------------------

@dataclass(frozen=True)
class JointSample:
    """
    One joint state as arrays, ordered by ``names``.

    Attributes
    ----------
    stamp_ns
        Header stamp.
    names
        Joint names, in the order of the arrays.
    position, velocity, effort
        Values (rad, rad/s, drive units); effort is NaN where the message had none.

    """

    stamp_ns: int
    names: Tuple[str, ...]
    position: FloatArray
    velocity: FloatArray
    effort: FloatArray

    def plant_state(self) -> FloatArray:
        """Return (x1, x2, x3, x4) when names are motor_joint, link_joint."""
        return np.array([self.position[0], self.velocity[0], self.position[1],
                         self.velocity[1]])


def _check_lengths(msg: JointState) -> int:
    n = len(msg.name)
    if len(msg.position) != n or len(msg.velocity) != n or len(msg.effort) not in (0, n):
        raise MessageError(
            f'joint state arrays do not match its {n} names (position {len(msg.position)}, '
            f'velocity {len(msg.velocity)}, effort {len(msg.effort)})')
    return n


def _index(msg: JointState, joint: str) -> int:
    try:
        return list(msg.name).index(joint)
    except ValueError:
        raise MessageError(f'joint state has no joint {joint!r} (names: {list(msg.name)})') \
            from None


def feedback_of(msg: JointState, joint: str) -> Tuple[int, float, float]:
    """
    Return (stamp_ns, position, velocity) of ``joint``: the controller's x3, x4.

    Raises
    ------
    MessageError
        When the joint is missing, the arrays do not match the names, or a value is not finite.

    """
    _check_lengths(msg)
    i = _index(msg, joint)
    position = float(msg.position[i])
    velocity = float(msg.velocity[i])
    if not (math.isfinite(position) and math.isfinite(velocity)):
        raise MessageError(f'joint {joint!r} has a non-finite position or velocity '
                           f'({position}, {velocity})')
    return stamp_to_ns(msg.header.stamp), position, velocity


def joint_state_to_arrays(msg: JointState,
                          names: Sequence[str] = JOINT_NAMES) -> JointSample:
    """
    Return the joints ``names`` of a joint state as arrays (validated, finite).

    Raises
    ------
    MessageError
        When a joint is missing, the arrays do not match the names, or a position or velocity
        of the requested joints is not finite.

    """
    _check_lengths(msg)
    idx = [_index(msg, joint) for joint in names]
    position = np.array([msg.position[i] for i in idx], dtype=float)
    velocity = np.array([msg.velocity[i] for i in idx], dtype=float)
    effort = (np.array([msg.effort[i] for i in idx], dtype=float) if len(msg.effort)
              else np.full(len(idx), np.nan))
    if not (np.all(np.isfinite(position)) and np.all(np.isfinite(velocity))):
        raise MessageError(f'joint state has non-finite values (position {position.tolist()}, '
                           f'velocity {velocity.tolist()})')
    return JointSample(stamp_to_ns(msg.header.stamp), tuple(names), position, velocity, effort)


def arrays_to_joint_state(stamp_ns: int, x: ArrayLike, tau: float,
                          msg: Optional[JointState] = None) -> JointState:
    """
    Return the ``/joint_states`` message of plant state x = (x1..x4) and drive output tau.

    ``msg``, when given, is filled in place and returned (the simulator reuses one message).
    """
    if msg is None:
        msg = JointState()
        msg.name = list(JOINT_NAMES)
    x1, x2, x3, x4 = (float(v) for v in np.asarray(x, dtype=float)[:4])
    set_stamp(msg.header.stamp, stamp_ns)
    msg.position = [x1, x3]
    msg.velocity = [x2, x4]
    msg.effort = [float(tau), 0.0]
    return msg


#: The ``/joint_states`` layout joint_sim writes (names motor_joint, link_joint; 2 + 2 + 2).
JOINT_STATE_LAYOUT = cdr.JointStateLayout(JOINT_NAMES, 2, 2, 2)


def joint_state_bytes(stamp_ns: int, x: Sequence[float], tau: float) -> bytes:
    """Return :func:`arrays_to_joint_state`'s message serialized (plant state x, drive tau)."""
    x1, x2, x3, x4 = (float(v) for v in x[:4])
    return JOINT_STATE_LAYOUT.pack(stamp_ns, (x1, x3), (x2, x4), (float(tau), 0.0))


def joint_names(joint_count: int) -> Tuple[str, ...]:
    """
    Return the ``/joint_states`` names of ``joint_count`` simulated joints.

    One joint: :data:`JOINT_NAMES`; N > 1: ``motor_joint_1, link_joint_1, ..., motor_joint_N,
    link_joint_N`` (pairs in joint order, numbered from 1).
    """
    if joint_count == 1:
        return JOINT_NAMES
    return tuple(f'{name}_{i}' for i in range(1, joint_count + 1) for name in JOINT_NAMES)


def joints_to_joint_state(stamp_ns: int, xs: Sequence[ArrayLike],
                          taus: Sequence[float]) -> JointState:
    """
    Return the ``/joint_states`` message of several joints (plant states xs, drive outputs).

    The message-object form of :func:`joints_state_bytes`: names :func:`joint_names`, per joint
    position ``[x1, x3]``, velocity ``[x2, x4]``, effort ``[tau, 0.0]`` (one joint: exactly
    :func:`arrays_to_joint_state`).
    """
    msg = JointState()
    msg.name = list(joint_names(len(xs)))
    set_stamp(msg.header.stamp, stamp_ns)
    states = [[float(v) for v in np.asarray(x, dtype=float)[:4]] for x in xs]
    msg.position = [v for x in states for v in (x[0], x[2])]
    msg.velocity = [v for x in states for v in (x[1], x[3])]
    msg.effort = [v for tau in taus for v in (float(tau), 0.0)]
    return msg


_JOINTS_LAYOUTS: Dict[int, cdr.JointStateLayout] = {}


def joints_state_bytes(stamp_ns: int, xs: Sequence[Sequence[float]],
                       taus: Sequence[float]) -> bytes:
    """Return :func:`joints_to_joint_state`'s message serialized (N plant states, N taus)."""
    n = len(xs)
    layout = _JOINTS_LAYOUTS.get(n)
    if layout is None:
        layout = _JOINTS_LAYOUTS[n] = cdr.JointStateLayout(joint_names(n), 2 * n, 2 * n, 2 * n)
    position: List[float] = []
    velocity: List[float] = []
    effort: List[float] = []
    for x, tau in zip(xs, taus):
        position += (float(x[0]), float(x[2]))
        velocity += (float(x[1]), float(x[3]))
        effort += (float(tau), 0.0)
    return layout.pack(stamp_ns, position, velocity, effort)


class FeedbackReader:
    """
    :func:`feedback_of` for serialized joint states: (stamp_ns, position, velocity) of a joint.

    A message of a learnt layout is read with two ``struct`` calls; any other is deserialized
    and validated by :func:`feedback_of`, and its layout learnt once it passed.
    """

    def __init__(self, joint: str) -> None:
        self.joint = joint
        self._layouts: cdr.LayoutCache[cdr.JointStateLayout] = cdr.LayoutCache()

    def read(self, data: bytes) -> Tuple[int, float, float]:
        """Return (stamp_ns, position, velocity); raises :class:`MessageError` as feedback_of."""
        layout = self._layouts.find(data)
        if layout is None:
            return self._read_exact(data)
        stamp_ns, position, velocity, _ = layout.unpack(data)  # type: ignore[misc]
        i = layout.names.index(self.joint)   # present: the layout was learnt with it
        p, v = position[i], velocity[i]
        if not (math.isfinite(p) and math.isfinite(v)):
            raise MessageError(f'joint {self.joint!r} has a non-finite position or velocity '
                               f'({p}, {v})')
        return stamp_ns, p, v

    def _read_exact(self, data: bytes) -> Tuple[int, float, float]:
        msg = _deserialize(data, JointState, 'sensor_msgs/JointState')
        result = feedback_of(msg, self.joint)
        layout = cdr.JointStateLayout(list(msg.name), len(msg.position), len(msg.velocity),
                                      len(msg.effort), msg.header.frame_id,
                                      '<' if data[1] & 1 else '>')
        i = list(msg.name).index(self.joint)
        unpacked = layout.unpack(data)
        # Learn the layout only when it reads this very message back exactly.
        if unpacked is not None and (unpacked[0], unpacked[1][i], unpacked[2][i]) == result:
            self._layouts.learn(layout)
        return result


class FeedbacksReader:
    """
    :class:`FeedbackReader` for several joints: (stamp_ns, positions, velocities) in their order.

    A message of a learnt layout is read with two ``struct`` calls and the joints' indices
    known for that layout; any other is deserialized and each joint validated by
    :func:`feedback_of` (so both paths refuse with the same words), and its layout learnt once
    it passed.
    """

    def __init__(self, joints: Sequence[str]) -> None:
        self.joints = tuple(joints)
        self._layouts: cdr.LayoutCache[cdr.JointStateLayout] = cdr.LayoutCache()
        self._indices: Dict[cdr.JointStateLayout, Tuple[int, ...]] = {}

    def read(self, data: bytes) -> Tuple[int, Tuple[float, ...], Tuple[float, ...]]:
        """Return (stamp_ns, positions, velocities); raises :class:`MessageError` as above."""
        layout = self._layouts.find(data)
        if layout is None:
            return self._read_exact(data)
        stamp_ns, position, velocity, _ = layout.unpack(data)  # type: ignore[misc]
        indices = self._indices.get(layout)
        if indices is None:
            # Present: the layout was learnt with every joint. The map is bounded: layouts
            # the cache let go are forgotten here too, now and then.
            if len(self._indices) > 32:
                self._indices.clear()
            indices = self._indices[layout] = tuple(layout.names.index(j) for j in self.joints)
        p = tuple(position[i] for i in indices)
        v = tuple(velocity[i] for i in indices)
        if not all(map(math.isfinite, p + v)):
            for joint, pj, vj in zip(self.joints, p, v):
                if not (math.isfinite(pj) and math.isfinite(vj)):
                    raise MessageError(f'joint {joint!r} has a non-finite position or '
                                       f'velocity ({pj}, {vj})')
        return stamp_ns, p, v

    def _read_exact(self, data: bytes) -> Tuple[int, Tuple[float, ...], Tuple[float, ...]]:
        msg = _deserialize(data, JointState, 'sensor_msgs/JointState')
        each = [feedback_of(msg, joint) for joint in self.joints]
        result = (each[0][0], tuple(f[1] for f in each), tuple(f[2] for f in each))
        layout = cdr.JointStateLayout(list(msg.name), len(msg.position), len(msg.velocity),
                                      len(msg.effort), msg.header.frame_id,
                                      '<' if data[1] & 1 else '>')
        indices = tuple(list(msg.name).index(joint) for joint in self.joints)
        unpacked = layout.unpack(data)
        # Learn the layout only when it reads this very message back exactly.
        if unpacked is not None and (unpacked[0], tuple(unpacked[1][i] for i in indices),
                                     tuple(unpacked[2][i] for i in indices)) == result:
            self._layouts.learn(layout)
        return result


# -- controller state ---------------------------------------------------------------------------

#: No timing figures (a record made outside a loop): every statistic NaN.
NO_STATS = (math.nan,) * len(STATE_FULL_NAMES[len(STATE_RECORD_NAMES):])


def control_output_to_state_msg(out: ControlOutput, stamp_ns: int, x3: float, x4: float,
                                msg: Optional[JointState] = None,
                                stats: Sequence[float] = NO_STATS) -> JointState:
    """
    Return the ``~/state`` record of one controller evaluation, stamped with its sample.

    ``x3``, ``x4`` are the link angle and rate the evaluation used, ``stats`` the cycle's
    timing (:data:`ebac_ros.wire.topics.STATE_STATS_NAMES`). ``msg``, when given, is filled in
    place and returned (the controller reuses one message).
    """
    if msg is None:
        msg = JointState()
        msg.name = list(STATE_FULL_NAMES)
    set_stamp(msg.header.stamp, stamp_ns)
    msg.position = ([float(getattr(out, name)) for name in STATE_NAMES] + [float(x3), float(x4)]
                    + [float(s) for s in stats])
    return msg


#: The ``~/state`` layout (names :data:`STATE_FULL_NAMES`, values in position).
STATE_LAYOUT = cdr.JointStateLayout(STATE_FULL_NAMES, len(STATE_FULL_NAMES), 0, 0)
_MARKER = 0.1234567890123
_MARKED = STATE_LAYOUT.pack(0, (0.0,) * len(STATE_RECORD_NAMES) + (_MARKER,) * len(NO_STATS))
#: Size of a (little-endian) ``~/state`` record of this package's controller.
STATE_RECORD_BYTES = len(_MARKED)
#: Byte offset of its first statistic, ``state_age_s`` (:func:`state_age_s`).
STATE_AGE_OFFSET = _MARKED.find(struct.pack('<d', _MARKER))
#: Byte offset of ``dropped_states``: the statistics are consecutive doubles.
STATE_DROPPED_OFFSET = STATE_AGE_OFFSET + 8 * STATE_STATS_NAMES.index('dropped_states')


def state_dropped(data: bytes) -> float:
    """Return the ``dropped_states`` of a serialized ``~/state`` record (NaN: another layout)."""
    if len(data) != STATE_RECORD_BYTES or not data[1] & 1:
        return math.nan
    return float(struct.unpack_from('<d', data, STATE_DROPPED_OFFSET)[0])


def state_age_s(data: bytes) -> float:
    """
    Return the ``state_age_s`` of a serialized ``~/state`` record; NaN if not of that layout.

    A read at a fixed offset, cheap enough for every record at 1 kHz.
    """
    if len(data) != STATE_RECORD_BYTES or not data[1] & 1:
        return math.nan
    return float(struct.unpack_from('<d', data, STATE_AGE_OFFSET)[0])


def control_output_to_state_bytes(out: ControlOutput, stamp_ns: int, x3: float,
                                  x4: float, stats: Sequence[float] = NO_STATS) -> bytes:
    """Return :func:`control_output_to_state_msg`'s message serialized."""
    return STATE_LAYOUT.pack(stamp_ns, (out.e, out.k_p, out.k_v, out.u, out.v, out.r, out.y,
                                        x3, x4, *stats))


def named_values(msg: JointState, names: Sequence[str]) -> Dict[str, float]:
    """
    Return ``{name: position value}`` of a stamped record (controller state, dominant).

    Raises
    ------
    MessageError
        When a name is missing or the record's values do not match its names.

    """
    if len(msg.position) != len(msg.name):
        raise MessageError(f'record has {len(msg.name)} names and {len(msg.position)} values')
    values = dict(zip(msg.name, (float(v) for v in msg.position)))
    missing = [name for name in names if name not in values]
    if missing:
        raise MessageError(f'record lacks {missing} (names: {list(msg.name)})')
    return {name: values[name] for name in names}


def state_msg_to_control_output(msg: JointState) -> ControlOutput:
    """Return the ControlOutput a ``~/state`` record carries."""
    return ControlOutput(**named_values(msg, STATE_NAMES))


def state_msg_link_state(msg: JointState) -> Tuple[float, float]:
    """Return the (x3, x4) a ``~/state`` record says its evaluation used."""
    values = named_values(msg, ('x3', 'x4'))
    return values['x3'], values['x4']


# -- commands -----------------------------------------------------------------------------------

def command_msg(values: Sequence[float],
                msg: Optional[Float64MultiArray] = None) -> Float64MultiArray:
    """
    Return the ``/effort_controller/commands`` message (one entry per joint).

    ``msg``, when given, is filled in place and returned.
    """
    if msg is None:
        msg = Float64MultiArray()
    msg.data = [float(v) for v in values]
    return msg


def command_from_msg(msg: Float64MultiArray, n_joints: int = 1) -> Tuple[float, ...]:
    """
    Return the command entries, validated.

    Raises
    ------
    MessageError
        When the message does not have ``n_joints`` entries or one is not finite.

    """
    data = tuple(float(v) for v in msg.data)
    if len(data) != n_joints:
        raise MessageError(f'command has {len(data)} entries, expected {n_joints}')
    if not all(math.isfinite(v) for v in data):
        raise MessageError(f'command has non-finite entries {list(data)}')
    return data


_COMMAND_LAYOUTS: Dict[int, cdr.Float64MultiArrayLayout] = {}


def command_bytes(values: Sequence[float]) -> bytes:
    """Return :func:`command_msg`'s message serialized (empty ``layout``, as ros2_control's)."""
    layout = _COMMAND_LAYOUTS.get(len(values))
    if layout is None:
        layout = _COMMAND_LAYOUTS[len(values)] = cdr.Float64MultiArrayLayout(len(values))
    return layout.pack(values)


class CommandReader:
    """
    :func:`command_from_msg` for serialized commands.

    A message of a learnt layout is read with two ``struct`` calls; any other is deserialized
    and validated by :func:`command_from_msg`, and its layout learnt once it passed.
    """

    def __init__(self, n_joints: int = 1) -> None:
        self.n_joints = n_joints
        self._layouts: cdr.LayoutCache[cdr.Float64MultiArrayLayout] = cdr.LayoutCache()

    def read(self, data: bytes) -> Tuple[float, ...]:
        """Return the command entries; raises :class:`MessageError` as command_from_msg."""
        layout = self._layouts.find(data)
        if layout is None:
            return self._read_exact(data)
        values = layout.unpack(data)
        assert values is not None
        if not all(math.isfinite(v) for v in values):
            raise MessageError(f'command has non-finite entries {list(values)}')
        return values

    def _read_exact(self, data: bytes) -> Tuple[float, ...]:
        msg = _deserialize(data, Float64MultiArray, 'std_msgs/Float64MultiArray')
        result = command_from_msg(msg, self.n_joints)
        dims = [(d.label, d.size, d.stride) for d in msg.layout.dim]
        layout = cdr.Float64MultiArrayLayout(len(msg.data), dims, msg.layout.data_offset,
                                             '<' if data[1] & 1 else '>')
        if layout.unpack(data) == result:
            self._layouts.learn(layout)
        return result


# -- poles --------------------------------------------------------------------------------------

def pole_report_to_msgs(report: PoleReport, stamp_ns: int) -> Tuple[JointState, JointState]:
    """Return (``~/poles``, ``~/dominant``) of a pole report, stamped with its sample."""
    poles = JointState()
    set_stamp(poles.header.stamp, stamp_ns)
    poles.name = [f'p{i}' for i in range(len(report.poles))]
    poles.position = [float(p.real) for p in report.poles]
    poles.velocity = [float(p.imag) for p in report.poles]
    dominant = JointState()
    dominant.header.stamp = poles.header.stamp
    d = report.dominant
    dominant.name = list(DOMINANT_NAMES)
    dominant.position = [float(d.zeta), float(d.wn_rad_s), float(d.bandwidth_rad_s),
                         float(d.bandwidth_3db_rad_s), float(report.margin_rad_s)]
    return poles, dominant


def sampled_poles_msg(poles_z: NDArray[np.complex128], stamp_ns: int) -> JointState:
    """Return ``~/sampled_poles``: name ``[z0, z1, ...]``, position Re z, velocity Im z."""
    msg = JointState()
    set_stamp(msg.header.stamp, stamp_ns)
    msg.name = [f'z{i}' for i in range(len(poles_z))]
    msg.position = [float(p.real) for p in poles_z]
    msg.velocity = [float(p.imag) for p in poles_z]
    return msg


def poles_from_msg(msg: JointState) -> NDArray[np.complex128]:
    """Return the poles of a ``~/poles`` message (dominant first)."""
    if len(msg.position) != len(msg.name) or len(msg.velocity) != len(msg.name):
        raise MessageError('poles message arrays do not match its names')
    return np.asarray(msg.position, dtype=float) + 1j * np.asarray(msg.velocity, dtype=float)


def msgs_to_pole_report(poles_msg: JointState, dominant_msg: JointState) -> PoleReport:
    """
    Return the PoleReport that a ``~/poles`` and ``~/dominant`` pair describes.

    The hidden modes are not published, so ``hidden`` is empty; the dominant pair's poles are
    chosen from the published poles by the core's own rule.
    """
    poles = poles_from_msg(poles_msg)
    values = named_values(dominant_msg, DOMINANT_NAMES)
    pair = dominant_pair_of(poles)[0]
    dominant = DominantPair(poles=pair, zeta=values['zeta'], wn_rad_s=values['wn_rad_s'],
                            bandwidth_rad_s=values['bandwidth_rad_s'],
                            bandwidth_3db_rad_s=values['bandwidth_3db_rad_s'])
    return PoleReport(poles=poles, hidden=np.zeros(0, dtype=complex), dominant=dominant,
                      margin_rad_s=values['margin_rad_s'])


def pole_report_to_markers(report: PoleReport, stamp_ns: int, frame_id: str = 'dpm',
                           scale_m_per_rad_s: float = 0.01) -> MarkerArray:
    """
    Return a pole map for RViz: loop poles (blue) and the dominant pair (red) as POINTS.

    x = Re(p), y = Im(p), both scaled by ``scale_m_per_rad_s`` (1 m per 100 rad/s).
    """
    markers = MarkerArray()
    groups = (('poles', report.poles, ColorRGBA(r=0.2, g=0.4, b=1.0, a=1.0), 0.04),
              ('dominant', report.dominant.poles, ColorRGBA(r=1.0, g=0.1, b=0.1, a=1.0), 0.08))
    for marker_id, (ns, poles, color, size) in enumerate(groups):
        marker = Marker()
        marker.header.frame_id = frame_id
        set_stamp(marker.header.stamp, stamp_ns)
        marker.ns = ns
        marker.id = marker_id
        marker.type = Marker.POINTS
        marker.action = Marker.ADD
        marker.pose.orientation.w = 1.0
        marker.scale.x = size
        marker.scale.y = size
        marker.color = color
        marker.points = [Point(x=float(p.real) * scale_m_per_rad_s,
                               y=float(p.imag) * scale_m_per_rad_s, z=0.0)
                         for p in np.asarray(poles, dtype=complex) if np.isfinite(p)]
        markers.markers.append(marker)
    return markers
