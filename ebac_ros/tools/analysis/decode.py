"""
Decoding of the package's topics, one chunk of messages at a time.

Each function takes the raw CDR messages of one topic from one chunk and returns numpy arrays,
using the bag layer's vectorised decoders (one block per message layout). Messages of another
layout than the chunk's first are decoded one by one instead of failing the chunk: a monitor
whose number of poles changes, or a node restarted with other names, still reads.
"""

from typing import List, Sequence, Tuple

from ebac_ros.core.errors import EbacValueError
from ebac_ros.wire import topics
from ebac_ros.wire.cdr_batch import decode_joint_states, JointStateBatch
import numpy as np

JOINT_NAMES = topics.JOINT_NAMES
#: The controller state record as the analysis reads it: the evaluation, then x3, x4.
STATE_NAMES = topics.STATE_RECORD_NAMES
#: Those and the controller's per-cycle statistics (NaN in a bag of an older controller).
STATE_NAMES_WITH_STATS = STATE_NAMES + topics.STATE_STATS_NAMES
#: The controller state before x3/x4 were added (old bags).
STATE_NAMES_7 = topics.STATE_NAMES
DOMINANT_NAMES = topics.DOMINANT_NAMES


def _batches(messages: Sequence[bytes]) -> List[Tuple[np.ndarray, JointStateBatch]]:
    """Return [(row indices, batch)]: one batch for a uniform chunk, else one per message."""
    try:
        return [(np.arange(len(messages)), decode_joint_states(messages))]
    except EbacValueError:
        out = []
        for i, data in enumerate(messages):
            try:
                out.append((np.array([i]), decode_joint_states([data])))
            except EbacValueError:
                continue  # not a JointState at all: skipped, counted by the caller
        return out


def named_columns(messages: Sequence[bytes], names: Sequence[str],
                  arrays: Sequence[str] = ('position',)
                  ) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Return (stamp_ns, values, ok) of JointState-shaped records, columns picked by name.

    ``values`` is [n, len(names) * len(arrays)]: for each array ('position', 'velocity', ...)
    the entries ``names`` in that order; NaN where a message lacks a name. ``ok`` is False for
    messages that could not be decoded (their stamp is 0).
    """
    n = len(messages)
    stamp = np.zeros(n, dtype=np.int64)
    values = np.full((n, len(names) * len(arrays)), np.nan)
    ok = np.zeros(n, dtype=bool)
    for rows, batch in _batches(messages):
        stamp[rows] = batch.stamp_ns
        ok[rows] = True
        for a, array in enumerate(arrays):
            data = getattr(batch, array)
            for j, name in enumerate(names):
                if name in batch.names:
                    k = batch.names.index(name)
                    if k < data.shape[1]:
                        values[rows, a * len(names) + j] = data[:, k]
    return stamp, values, ok


def joint_states(messages: Sequence[bytes]) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return (stamp_ns, x [n, 4] = (x1, x2, x3, x4), ok) of ``/joint_states`` messages."""
    stamp, values, ok = named_columns(messages, JOINT_NAMES, ('position', 'velocity'))
    # position [x1, x3], velocity [x2, x4] -> (x1, x2, x3, x4)
    return stamp, values[:, [0, 2, 1, 3]], ok


def poles(messages: Sequence[bytes],
          width: int) -> Tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """
    Return (stamp_ns, poles [n, width] complex NaN-padded, count, ok) of ``~/poles`` messages.

    Poles are position + j velocity in message order (dominant first); ``count`` is the number
    each message carried (it may exceed ``width``: the rest is cut).
    """
    n = len(messages)
    stamp = np.zeros(n, dtype=np.int64)
    out = np.full((n, width), np.nan, dtype=complex)
    count = np.zeros(n, dtype=np.int64)
    ok = np.zeros(n, dtype=bool)
    for rows, batch in _batches(messages):
        k = batch.position.shape[1]
        if batch.velocity.shape[1] != k:
            continue
        stamp[rows] = batch.stamp_ns
        ok[rows] = True
        count[rows] = k
        m = min(k, width)
        out[rows, :m] = batch.position[:, :m] + 1j * batch.velocity[:, :m]
    return stamp, out, count, ok
