"""
Pairing of messages by header stamp, in windows of a fixed number of samples.

The nodes stamp every message with the sample it belongs to, and the recorder stores each topic
in reception order, so a controller state usually follows its joint state within a few
messages. :class:`StampWindow` keeps the last rows of one topic for look-ups by stamp;
:class:`PendingRows` holds rows that wait for their partner, releasing them in order once the
partner topic has passed their stamp (or once too many wait: then the partner is missing).
"""

from typing import Any, Dict, Mapping, Optional, Sequence, Tuple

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
        self.max_stamp_ns: Optional[int] = None

    def extend(self, stamp_ns: np.ndarray, values: np.ndarray) -> None:
        """Add rows (``values`` is [n, len(names)])."""
        if len(stamp_ns) == 0:
            return
        stamps = np.concatenate([self.stamp_ns, np.asarray(stamp_ns, dtype=np.int64)])
        rows = np.concatenate([self.values, np.asarray(values, dtype=float)])
        if np.any(np.diff(stamps) < 0):
            order = np.argsort(stamps, kind='stable')
            stamps, rows = stamps[order], rows[order]
        self.stamp_ns = stamps[-self.capacity:]
        self.values = rows[-self.capacity:]
        self.max_stamp_ns = int(self.stamp_ns[-1])

    def lookup(self, stamp_ns: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """
        Return (found, values) for ``stamp_ns``: a mask and the rows (NaN where not found).

        With several rows of one stamp the last one added is used.
        """
        stamps = np.asarray(stamp_ns, dtype=np.int64)
        out = np.full((len(stamps), len(self.names)), np.nan)
        if len(self.stamp_ns) == 0 or len(stamps) == 0:
            return np.zeros(len(stamps), dtype=bool), out
        idx = np.searchsorted(self.stamp_ns, stamps, side='right') - 1
        valid = idx >= 0
        idx_c = np.clip(idx, 0, len(self.stamp_ns) - 1)
        found = valid & (self.stamp_ns[idx_c] == stamps)
        out[found] = self.values[idx_c[found]]
        return found, out


class PendingRows:
    """
    Rows of one topic waiting until a partner topic has passed their stamp.

    Parameters
    ----------
    columns
        {name: dtype} of the rows; ``stamp_ns`` and ``log_ns`` (int64) are always present.
    limit
        Rows that may wait; beyond it the oldest are released unpaired.

    """

    def __init__(self, columns: Mapping[str, Any], limit: int = 16384) -> None:
        self.columns: Dict[str, Any] = {'stamp_ns': np.int64, 'log_ns': np.int64,
                                        **dict(columns)}
        self.limit = int(limit)
        self._parts: Dict[str, list] = {name: [] for name in self.columns}
        self._n = 0

    def __len__(self) -> int:
        return self._n

    def add(self, rows: Mapping[str, np.ndarray]) -> None:
        """Queue rows (every column of ``columns``)."""
        n = len(rows['stamp_ns'])
        if n == 0:
            return
        for name in self.columns:
            self._parts[name].append(np.asarray(rows[name]))
        self._n += n

    def _joined(self) -> Dict[str, np.ndarray]:
        out = {}
        for name, parts in self._parts.items():
            if len(parts) != 1:
                parts[:] = [np.concatenate(parts)] if parts else []
            out[name] = parts[0] if parts else np.zeros(0, dtype=self.columns[name])
        return out

    def release(self, upto_ns: Optional[int], everything: bool = False
                ) -> Optional[Dict[str, np.ndarray]]:
        """
        Return (and drop) the leading rows with stamp <= ``upto_ns``, in queue order.

        Also releases the oldest rows beyond ``limit``, and every row with ``everything``;
        None when no row is released.
        """
        if self._n == 0:
            return None
        rows = self._joined()
        if everything:
            count = self._n
        else:
            count = 0
            if upto_ns is not None:
                waiting = np.nonzero(rows['stamp_ns'] > upto_ns)[0]
                # the leading run of ready rows: a waiting row holds back those after it
                count = int(waiting[0]) if len(waiting) else self._n
            count = max(count, self._n - self.limit)
        if count == 0:
            return None
        out = {name: values[:count] for name, values in rows.items()}
        for name, values in rows.items():
            self._parts[name] = [values[count:]] if count < len(values) else []
        self._n -= count
        return out
