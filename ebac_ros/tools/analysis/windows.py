"""
Pairing of messages by header stamp, in a window of a fixed number of samples.

The nodes stamp every message with the sample it belongs to; the monitor's messages follow the
controller state of their stamp within a few hundred messages. :class:`StampWindow` keeps the
last rows of one topic for look-ups by stamp. After a lockstep reset the same stamps come
again: a look-up with the message's log time takes the last row of that stamp logged before it
(the monitor's message follows the state of its own run).
"""

from typing import Optional, Sequence, Tuple

import numpy as np


class StampWindow:
    """
    The last ``capacity`` rows of a topic, sorted by stamp, for look-ups by stamp.

    Parameters
    ----------
    names
        Column names (float64).
    capacity
        Rows kept.

    """

    def __init__(self, names: Sequence[str], capacity: int = 16384) -> None:
        self.names = tuple(names)
        self.capacity = int(capacity)
        self.stamp_ns = np.zeros(0, dtype=np.int64)
        self.values = np.zeros((0, len(self.names)))
        self.log_ns = np.zeros(0, dtype=np.int64)
        self._arrival = np.zeros(0, dtype=np.int64)
        self._added = 0
        self.max_stamp_ns: Optional[int] = None

    def extend(self, stamp_ns: np.ndarray, values: np.ndarray,
               log_ns: Optional[np.ndarray] = None) -> None:
        """Add rows (``values`` is [n, len(names)]; ``log_ns`` their log times)."""
        if len(stamp_ns) == 0:
            return
        logs = (np.zeros(len(stamp_ns), dtype=np.int64) if log_ns is None
                else np.asarray(log_ns, dtype=np.int64))
        arrival = np.arange(self._added, self._added + len(stamp_ns), dtype=np.int64)
        self._added += len(stamp_ns)
        stamps = np.concatenate([self.stamp_ns, np.asarray(stamp_ns, dtype=np.int64)])
        rows = np.concatenate([self.values, np.asarray(values, dtype=float)])
        logs = np.concatenate([self.log_ns, logs])
        arrival = np.concatenate([self._arrival, arrival])
        if len(stamps) > self.capacity:
            # keep the newest rows (after a reset the newest have the smallest stamps)
            newest = arrival >= self._added - self.capacity
            stamps, rows, logs, arrival = (stamps[newest], rows[newest], logs[newest],
                                           arrival[newest])
        if np.any(np.diff(stamps) < 0):
            order = np.lexsort((arrival, stamps))
            stamps, rows, logs, arrival = (stamps[order], rows[order], logs[order],
                                           arrival[order])
        self.stamp_ns, self.values, self.log_ns, self._arrival = stamps, rows, logs, arrival
        self.max_stamp_ns = int(self.stamp_ns[-1])

    def lookup(self, stamp_ns: np.ndarray, log_ns: Optional[np.ndarray] = None
               ) -> Tuple[np.ndarray, np.ndarray]:
        """
        Return (found, values) for ``stamp_ns``: a mask and the rows (NaN where not found).

        With several rows of one stamp the last one added is used; with ``log_ns``, the last
        one logged at or before it (the first one when all are later).
        """
        stamps = np.asarray(stamp_ns, dtype=np.int64)
        out = np.full((len(stamps), len(self.names)), np.nan)
        if len(self.stamp_ns) == 0 or len(stamps) == 0:
            return np.zeros(len(stamps), dtype=bool), out
        idx = np.searchsorted(self.stamp_ns, stamps, side='right') - 1
        valid = idx >= 0
        idx_c = np.clip(idx, 0, len(self.stamp_ns) - 1)
        found = valid & (self.stamp_ns[idx_c] == stamps)
        if log_ns is not None:
            logs = np.asarray(log_ns, dtype=np.int64)
            for i in np.nonzero(found & (self.log_ns[idx_c] > logs))[0]:
                j = int(idx_c[i])
                while j > 0 and self.stamp_ns[j - 1] == stamps[i] and self.log_ns[j] > logs[i]:
                    j -= 1
                idx_c[i] = j
        out[found] = self.values[idx_c[found]]
        return found, out
