"""
The vectorised path of :mod:`ebac_ros.wire.cdr`: many messages of a bag decoded at once.

Messages are grouped by length and byte order; each group's layout is read from its first
message, the rows whose constant fields match it are decoded together with numpy, and the others
one by one with their own layout. The layouts and their byte offsets are the codec's; this
module only groups, checks that the messages agree (names, array lengths) and names what is
wrong. Encoding many messages is the layouts' ``pack_many`` and ``pack_rows``.
"""

from dataclasses import dataclass
from typing import Callable, Dict, Iterator, List, Optional, Sequence, Tuple

from ebac_ros.core.errors import EbacValueError
from ebac_ros.wire import cdr
import numpy as np


@dataclass(frozen=True)
class JointStateBatch:
    """
    Many sensor_msgs/JointState messages of one layout, as arrays.

    ``position``, ``velocity`` and ``effort`` have one row per message and one column per
    entry; an array the messages leave empty has 0 columns.
    """

    stamp_ns: np.ndarray
    names: Tuple[str, ...]
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray

    def __len__(self) -> int:
        return int(self.stamp_ns.shape[0])

    def column(self, name: str, array: str = 'position') -> np.ndarray:
        """Return the column of entry ``name`` of ``array`` ('position', 'velocity', 'effort')."""
        try:
            index = self.names.index(name)
        except ValueError as err:
            raise EbacValueError('name', f'{name!r} is not one of {self.names}') from err
        return getattr(self, array)[:, index]


def _read(read: Callable[[bytes], cdr.AnyLayout], data: bytes, what: str) -> cdr.AnyLayout:
    try:
        return read(data)
    except ValueError as err:
        raise EbacValueError('data', f'not a {what} CDR message: {err}') from err


def _rows(messages: Sequence[bytes], indices: Sequence[int]) -> np.ndarray:
    """Return the messages (all of one length) as uint8[k, length]."""
    joined = np.frombuffer(b''.join(messages[i] for i in indices), dtype=np.uint8)
    return joined.reshape(len(indices), -1)


def _layout_groups(messages: Sequence[bytes], read: Callable[[bytes], cdr.AnyLayout],
                   what: str) -> Iterator[Tuple[cdr.AnyLayout, np.ndarray, np.ndarray]]:
    """
    Yield (layout, indices, rows) covering every message once, in order of first appearance.

    Messages of one length and byte order whose constant fields match the layout of the
    group's first message come as one block; every other message comes alone with its own.
    """
    groups: Dict[Tuple[int, int], List[int]] = {}
    for i, data in enumerate(messages):
        groups.setdefault((len(data), data[1] if len(data) > 1 else -1), []).append(i)
    for indices in groups.values():
        layout = _read(read, messages[indices[0]], what)
        rows = _rows(messages, indices)
        idx = np.asarray(indices)
        same = layout.rows_match(rows)
        yield layout, idx[same], rows[same]
        for i in idx[~same]:
            single = _read(read, messages[i], what)
            yield single, np.asarray([i]), rows[idx == i]


def decode_joint_states(messages: Sequence[bytes]) -> JointStateBatch:
    """
    Decode raw JointState CDR messages that share names and array lengths.

    Raises
    ------
    EbacValueError
        When a message is not a JointState or the messages differ in names or array lengths.

    """
    n = len(messages)
    stamp = np.zeros(n, dtype=np.int64)
    first: Optional[cdr.JointStateLayout] = None
    out: List[np.ndarray] = [np.zeros((n, 0))] * 3
    for layout, idx, rows in _layout_groups(messages, cdr.read_joint_state_layout,
                                            'sensor_msgs/JointState'):
        if first is None:
            first = layout
            out = [np.empty((n, count)) for count in layout.counts]
        elif layout.names != first.names:
            raise EbacValueError('messages', f'message {idx[0]} has names {layout.names}, '
                                 f'message 0 has {first.names}')
        elif layout.counts != first.counts:
            raise EbacValueError('messages', f'message {idx[0]} has array lengths '
                                 f'{layout.counts}, expected {first.counts}')
        stamp[idx], *arrays = layout.unpack_many(rows)
        for target, values in zip(out, arrays):
            target[idx] = values
    return JointStateBatch(stamp, first.names if first else (), *out)


def decode_float64_multiarray(messages: Sequence[bytes]) -> np.ndarray:
    """
    Decode raw Float64MultiArray messages of one length into a float64[N, k] array.

    Raises
    ------
    EbacValueError
        When a message is not a Float64MultiArray or the data lengths differ.

    """
    result: Optional[np.ndarray] = None
    for layout, idx, rows in _layout_groups(messages, cdr.read_float64_multiarray_layout,
                                            'std_msgs/Float64MultiArray'):
        if result is None:
            result = np.empty((len(messages), layout.n_data))
        elif layout.n_data != result.shape[1]:
            raise EbacValueError('messages', f'message {idx[0]} has {layout.n_data} values, '
                                 f'expected {result.shape[1]}')
        result[idx] = layout.unpack_rows(rows)
    return np.zeros((0, 0)) if result is None else result


def decode_float64(messages: Sequence[bytes]) -> np.ndarray:
    """Decode raw std_msgs/Float64 messages into a float64[N] array."""
    out = np.empty(len(messages))
    for layout, idx, rows in _layout_groups(messages, cdr.read_float64_layout,
                                            'std_msgs/Float64'):
        out[idx] = layout.unpack_rows(rows)[:, 0]
    return out
