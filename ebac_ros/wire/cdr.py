"""
The CDR codec of the package's messages: one layout per message shape, two paths over it.

A layout (:class:`_Builder`) is one message shape: the constant fields (encapsulation,
frame_id, names, array lengths) and where the numbers are. The scalar path packs and unpacks one
message with two ``struct.Struct`` (the live loop; rclpy message objects cost more than their
bytes, docs/performance.md); the vectorised path reads and writes many messages of the layout
at once with numpy (bags, synthetic bags: :mod:`ebac_ros.wire.cdr_batch`). A message has the
layout when its length and constant fields match; padding is never compared (Fast DDS leaves it
uninitialised). The loop learns layouts from messages rclpy deserialized and the node validated
(:class:`LayoutCache`); a bag's layouts are read from its bytes (:func:`read_joint_state_layout`).
No ROS import: the tests check every layout against rclpy's and rosbags' serialization.
"""

import functools
import struct
from typing import Generic, List, Optional, Sequence, Tuple, TypeVar

import numpy as np

ENCAPSULATION = {'<': b'\x00\x01\x00\x00', '>': b'\x00\x00\x00\x00'}
NS_PER_S = 1_000_000_000

Numbers = Tuple[float, ...]
# (stamp_ns [k], position [k, n_p], velocity [k, n_v], effort [k, n_e])
JointStateArrays = Tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]


class _Builder:
    """
    Accumulates a layout: format codes of the constants and of the numbers, in step.

    CDR (XCDR1, as rmw_fastrtps writes it): a 4-byte encapsulation header (``00 01 00 00``
    little-endian, ``00 00 00 00`` big-endian), then the body, every primitive aligned to its
    size relative to the body's first byte; a string is a uint32 length (NUL included) and its
    bytes; a sequence is a uint32 count and its elements (an empty float64 sequence adds no
    padding). :class:`_Reader` walks the same rules to learn a layout from a message.
    """

    def __init__(self, endian: str) -> None:
        self.endian = endian
        self.pos = 0                      # body offset (after the encapsulation header)
        self.key_fmt = [endian, '4s']     # reads the constants, skips the numbers
        self.value_fmt = [endian, '4x']   # reads the numbers, skips the constants
        self.full_fmt = [endian, '4s']    # writes both
        self.key: List[object] = [ENCAPSULATION[endian]]
        self.slots: List[int] = []        # where the numbers go among the full fields
        self.key_columns: List[int] = [0, 1, 2, 3]    # byte offsets of the constants
        self.fields: List[Tuple[int, str, int]] = []  # (byte offset, struct code, count)

    def _pad(self, size: int) -> None:
        padding = (-self.pos) % size
        if padding:
            for fmt in (self.key_fmt, self.value_fmt, self.full_fmt):
                fmt.append(f'{padding}x')
            self.pos += padding

    def _constant(self, code: str, size: int, value: object) -> None:
        self.key_fmt.append(code)
        self.value_fmt.append(f'{size}x')
        self.full_fmt.append(code)
        self.key.append(value)
        self.key_columns.extend(range(4 + self.pos, 4 + self.pos + size))
        self.pos += size

    def constant_u32(self, value: int) -> None:
        self._pad(4)
        self._constant('I', 4, value)

    def constant_string(self, text: str) -> None:
        raw = text.encode('utf-8') + b'\x00'
        self.constant_u32(len(raw))
        self._constant(f'{len(raw)}s', len(raw), raw)

    def value(self, code: str, size: int, count: int = 1) -> None:
        if count == 0:
            return
        self._pad(size)
        self.key_fmt.append(f'{size * count}x')
        self.value_fmt.append(f'{count}{code}')
        self.full_fmt.append(f'{count}{code}')
        self.fields.append((4 + self.pos, code, count))
        for _ in range(count):
            self.slots.append(len(self.key) + len(self.slots))
        self.pos += size * count

    def float64_sequence(self, count: int) -> None:
        self.constant_u32(count)
        self.value('d', 8, count)

    def build(self) -> Tuple[struct.Struct, struct.Struct, struct.Struct, Tuple[object, ...]]:
        key = struct.Struct(''.join(self.key_fmt))
        values = struct.Struct(''.join(self.value_fmt))
        full = struct.Struct(''.join(self.full_fmt))
        assert key.size == values.size == full.size == 4 + self.pos
        return key, values, full, tuple(self.key)


class _Reader:
    """
    Walks the body of one message by :class:`_Builder`'s rules, to learn its layout.

    Raises ``ValueError`` for a bad encapsulation header or a field that runs past the data.
    """

    def __init__(self, data: bytes) -> None:
        if len(data) < 4 or data[0] != 0 or data[1] not in (0, 1):
            raise ValueError('bad encapsulation header')
        self.data = data
        self.endian = '<' if data[1] == 1 else '>'
        self.pos = 0
        self._u32 = struct.Struct(self.endian + 'I')

    def skip(self, size: int, count: int = 1) -> None:
        if count:
            self.pos += (-self.pos) % size
        self.pos += size * count
        if 4 + self.pos > len(self.data):
            raise ValueError(f'a field runs past the message ({len(self.data)} bytes)')

    def u32(self) -> int:
        self.skip(4)
        return self._u32.unpack_from(self.data, 4 + self.pos - 4)[0]   # header + body offset

    def string(self) -> str:
        length = self.u32()
        if length == 0:
            raise ValueError('a string without its NUL')
        self.skip(1, length)
        return bytes(self.data[4 + self.pos - length:4 + self.pos - 1]).decode('utf-8')

    def float64_sequence(self) -> int:
        count = self.u32()
        self.skip(8, count)
        return count


class Layout:
    """A compiled message shape (see the module docstring); the base of the layouts below."""

    def __init__(self, builder: _Builder) -> None:
        self._key_struct, self._value_struct, self._full_struct, self._key = builder.build()
        self.size = self._key_struct.size
        self.endian = builder.endian
        self.fields = tuple(builder.fields)
        self.n_values = len(builder.slots)
        # Packing writes every field (struct writes padding as zeros): the constants stay in
        # a template argument list, the numbers go into their slots.
        self._slots = tuple(builder.slots)
        self._args: List[object] = list(self._key)
        for slot in self._slots:
            self._args.insert(slot, 0)
        self._template = np.frombuffer(self._full_struct.pack(*self._args), dtype=np.uint8)
        self._key_columns = np.asarray(builder.key_columns, dtype=np.intp)
        self._key_bytes = self._template[self._key_columns]

    def matches(self, data: bytes) -> bool:
        """
        Return True when ``data`` has this layout.

        Its constant fields must equal the layout's; bytes past the layout's end are allowed
        (rmw may pad the buffer: rclpy's ``serialize_message`` of a JointState with empty
        trailing arrays returns 8 more bytes than the message needs). CDR is sequential, so
        when every length and count matches, every number is where the layout says.
        """
        return len(data) >= self.size and self._key_struct.unpack_from(data) == self._key

    def _unpack(self, data: bytes) -> Optional[Tuple[float, ...]]:
        if not self.matches(data):
            return None
        return self._value_struct.unpack_from(data)

    def _pack(self, values: Sequence[float]) -> bytes:
        args = self._args.copy()
        for slot, value in zip(self._slots, values):
            args[slot] = value
        return self._full_struct.pack(*args)

    # ---- the vectorised path: rows are uint8[k, length >= size], one message each
    def rows_match(self, rows: np.ndarray) -> np.ndarray:
        """Return, per row, whether its constant fields equal the layout's (:meth:`matches`)."""
        return (rows[:, self._key_columns] == self._key_bytes).all(axis=1)

    def unpack_rows(self, rows: np.ndarray) -> np.ndarray:
        """Return the numbers of each row as float64[k, n_values] (rows of this layout)."""
        out = np.empty((rows.shape[0], self.n_values))
        column = 0
        for offset, code, count in self.fields:
            dtype = np.dtype(self.endian + code)
            block = np.ascontiguousarray(rows[:, offset:offset + dtype.itemsize * count])
            out[:, column:column + count] = block.view(dtype)
            column += count
        return out

    def pack_rows(self, values: np.ndarray) -> List[bytes]:
        """Return one message per row of float64[k, n_values] (the numbers in slot order)."""
        values = np.asarray(values, dtype=np.float64)
        rows = np.tile(self._template, (values.shape[0], 1))
        column = 0
        for offset, code, count in self.fields:
            dtype = np.dtype(self.endian + code)
            block = np.ascontiguousarray(values[:, column:column + count].astype(dtype))
            rows[:, offset:offset + dtype.itemsize * count] = block.view(np.uint8)
            column += count
        return [row.tobytes() for row in rows]


class JointStateLayout(Layout):
    """
    ``sensor_msgs/JointState`` with fixed frame_id, names and array lengths.

    Parameters
    ----------
    names
        Joint (or record entry) names.
    n_position, n_velocity, n_effort
        Array lengths.
    frame_id
        ``header.frame_id``.
    endian
        ``'<'`` (what rmw_fastrtps writes on this machine) or ``'>'``.

    """

    def __init__(self, names: Sequence[str], n_position: int, n_velocity: int, n_effort: int,
                 frame_id: str = '', endian: str = '<') -> None:
        b = _Builder(endian)
        b.value('i', 4)                   # header.stamp.sec
        b.value('I', 4)                   # header.stamp.nanosec
        b.constant_string(frame_id)
        b.constant_u32(len(names))
        for name in names:
            b.constant_string(name)
        for count in (n_position, n_velocity, n_effort):
            b.float64_sequence(count)
        super().__init__(b)
        self.names = tuple(names)
        self.counts = (n_position, n_velocity, n_effort)
        self.frame_id = frame_id
        self._ends = (2 + n_position, 2 + n_position + n_velocity)

    def pack(self, stamp_ns: int, position: Sequence[float], velocity: Sequence[float] = (),
             effort: Sequence[float] = ()) -> bytes:
        """Return the serialized message (struct raises on a wrong count or a non-number)."""
        if (len(position), len(velocity), len(effort)) != self.counts:
            raise ValueError(f'array lengths {(len(position), len(velocity), len(effort))} '
                             f'do not match the layout {self.counts}')
        sec, nanosec = divmod(int(stamp_ns), NS_PER_S)
        return self._pack((sec, nanosec, *position, *velocity, *effort))

    def unpack(self, data: bytes) -> Optional[Tuple[int, Numbers, Numbers, Numbers]]:
        """Return (stamp_ns, position, velocity, effort); None when ``data`` is not this shape."""
        values = self._unpack(data)
        if values is None:
            return None
        p_end, v_end = self._ends
        return (values[0] * NS_PER_S + values[1], values[2:p_end], values[p_end:v_end],
                values[v_end:])

    def unpack_many(self, rows: np.ndarray) -> JointStateArrays:
        """Return :meth:`unpack` of every row of this layout, as arrays."""
        values = self.unpack_rows(rows)
        p_end, v_end = self._ends
        stamp = values[:, 0].astype(np.int64) * NS_PER_S + values[:, 1].astype(np.int64)
        return stamp, values[:, 2:p_end], values[:, p_end:v_end], values[:, v_end:]

    def pack_many(self, stamp_ns: np.ndarray, position: Optional[np.ndarray] = None,
                  velocity: Optional[np.ndarray] = None,
                  effort: Optional[np.ndarray] = None) -> List[bytes]:
        """Return :meth:`pack` of each stamp and row ([k, count] arrays; None: zeros)."""
        k = len(stamp_ns)
        sec, nanosec = np.divmod(np.asarray(stamp_ns, dtype=np.int64), NS_PER_S)
        columns = [sec[:, None], nanosec[:, None]]
        for values, count in zip((position, velocity, effort), self.counts):
            columns.append(np.zeros((k, count)) if values is None
                           else np.asarray(values, dtype=np.float64).reshape(k, count))
        return self.pack_rows(np.hstack(columns))


class Float64MultiArrayLayout(Layout):
    """
    ``std_msgs/Float64MultiArray`` with a fixed ``layout`` and data length.

    Parameters
    ----------
    n_data
        Length of ``data``.
    dims
        ``layout.dim`` as (label, size, stride) triples (ros2_control leaves it empty).
    data_offset
        ``layout.data_offset``.
    endian
        ``'<'`` or ``'>'``.

    """

    def __init__(self, n_data: int, dims: Sequence[Tuple[str, int, int]] = (),
                 data_offset: int = 0, endian: str = '<') -> None:
        b = _Builder(endian)
        b.constant_u32(len(dims))
        for label, size, stride in dims:
            b.constant_string(label)
            b.constant_u32(size)
            b.constant_u32(stride)
        b.constant_u32(data_offset)
        b.float64_sequence(n_data)
        super().__init__(b)
        self.n_data = n_data

    def pack(self, data: Sequence[float]) -> bytes:
        """Return the serialized message."""
        if len(data) != self.n_data:
            raise ValueError(f'{len(data)} entries do not match the layout ({self.n_data})')
        return self._pack(data)

    def unpack(self, data: bytes) -> Optional[Numbers]:
        """Return ``data``, or None when the bytes are not this shape."""
        return self._unpack(data)


class Float64Layout(Layout):
    """``std_msgs/Float64``."""

    def __init__(self, endian: str = '<') -> None:
        b = _Builder(endian)
        b.value('d', 8)
        super().__init__(b)


class StringLayout(Layout):
    """``std_msgs/String`` with a fixed text (no numbers: :meth:`pack` is the message)."""

    def __init__(self, text: str, endian: str = '<') -> None:
        b = _Builder(endian)
        b.constant_string(text)
        super().__init__(b)

    def pack(self) -> bytes:
        """Return the serialized message."""
        return self._pack(())


@functools.lru_cache(maxsize=64)
def _joint_state_layout(names: Tuple[str, ...], counts: Tuple[int, int, int], frame_id: str,
                        endian: str) -> JointStateLayout:
    return JointStateLayout(names, *counts, frame_id=frame_id, endian=endian)


@functools.lru_cache(maxsize=64)
def _float64_multiarray_layout(n_data: int, dims: Tuple[Tuple[str, int, int], ...],
                               data_offset: int, endian: str) -> Float64MultiArrayLayout:
    return Float64MultiArrayLayout(n_data, dims, data_offset, endian)


FLOAT64 = {endian: Float64Layout(endian) for endian in ENCAPSULATION}


def read_joint_state_layout(data: bytes) -> JointStateLayout:
    """Return the layout of one serialized JointState (``ValueError`` when it is not one)."""
    r = _Reader(data)
    r.skip(4, 2)                          # header.stamp
    frame_id = r.string()
    names = tuple(r.string() for _ in range(r.u32()))
    counts = (r.float64_sequence(), r.float64_sequence(), r.float64_sequence())
    return _joint_state_layout(names, counts, frame_id, r.endian)


def read_float64_multiarray_layout(data: bytes) -> Float64MultiArrayLayout:
    """Return the layout of one serialized Float64MultiArray (``ValueError`` if not one)."""
    r = _Reader(data)
    dims = tuple((r.string(), r.u32(), r.u32()) for _ in range(r.u32()))
    data_offset = r.u32()
    return _float64_multiarray_layout(r.float64_sequence(), dims, data_offset, r.endian)


def read_float64_layout(data: bytes) -> Float64Layout:
    """Return the layout of one serialized Float64 (``ValueError`` when it is not one)."""
    r = _Reader(data)
    r.skip(8)
    return FLOAT64[r.endian]


def pack_string(text: str) -> bytes:
    """Return a little-endian ``std_msgs/String`` message."""
    return StringLayout(text).pack()


def unpack_string(data: bytes) -> str:
    """Return the text of a ``std_msgs/String`` message (``ValueError`` when it is not one)."""
    return _Reader(data).string()


_TIME = struct.Struct('<4siI')


def pack_time(stamp_ns: int) -> bytes:
    """Return a message that is one ``builtin_interfaces/Time`` (``rosgraph_msgs/Clock``)."""
    sec, nanosec = divmod(int(stamp_ns), NS_PER_S)
    return _TIME.pack(ENCAPSULATION['<'], sec, nanosec)


def restamp(data: bytes, stamp_ns: int) -> bytes:
    """Return a little-endian message whose first field is a std_msgs/Header, with a new stamp."""
    return data[:4] + _TIME.pack(data[:4], *divmod(int(stamp_ns), NS_PER_S))[4:] + data[12:]


def stamp_ns_of(data: bytes) -> int:
    """
    Return the header stamp of a serialized message whose first field is a std_msgs/Header.

    Reads the encapsulation (byte 1: 1 little-endian, 0 big-endian) and the header's ``int32
    sec, uint32 nanosec``. Raises ``ValueError`` for fewer than 12 bytes.
    """
    if len(data) < 12:
        raise ValueError(f'serialized message too short for a header ({len(data)} bytes)')
    sec, nanosec = struct.unpack_from('<iI' if data[1] & 1 else '>iI', data, 4)
    return sec * NS_PER_S + nanosec


#: Any one of the layouts (the type of a cache's or a reader's layouts).
AnyLayout = TypeVar('AnyLayout', bound=Layout)


class LayoutCache(Generic[AnyLayout]):
    """
    The layouts seen on one subscription, most recently used first (at most ``limit``).

    A node looks a message up with :meth:`find`; on a miss it takes the exact path
    (deserialize, validate) and offers the layout of the validated message with :meth:`learn`.
    A steady topic has one layout, found by the first comparison.
    """

    def __init__(self, limit: int = 8) -> None:
        self._layouts: List[AnyLayout] = []
        self._limit = limit

    def find(self, data: bytes) -> Optional[AnyLayout]:
        """Return the cached layout ``data`` has, or None."""
        for i, layout in enumerate(self._layouts):
            if layout.matches(data):
                if i:
                    self._layouts.insert(0, self._layouts.pop(i))
                return layout
        return None

    def learn(self, layout: AnyLayout) -> None:
        """Keep ``layout`` first (the least recently used one goes past the limit)."""
        self._layouts.insert(0, layout)
        del self._layouts[self._limit:]

    def __len__(self) -> int:
        return len(self._layouts)
