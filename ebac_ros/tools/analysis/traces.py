"""Figure traces decimated to a fixed budget of points, whatever the length of the bag."""

from typing import Dict, Mapping, Optional, Sequence

import numpy as np


class DecimatedTrace:
    """
    Keep every ``stride``-th row of a stream, doubling the stride when the budget is full.

    The rows kept are those whose running index is a multiple of the current stride, so the
    trace is uniformly decimated at every moment and holds between ``budget / 2`` and
    ``budget`` rows once the stream is longer than the budget.

    Parameters
    ----------
    names
        Column names; each column is float64 (1-D) unless ``widths`` gives it a width.
    budget
        Maximum number of rows kept (>= 2).
    widths
        Optional {name: k} for 2-D columns of k values per row (complex columns are named in
        ``complex_names``).
    complex_names
        Columns stored as complex128.

    """

    def __init__(self, names: Sequence[str], budget: int = 4000,
                 widths: Optional[Mapping[str, int]] = None,
                 complex_names: Sequence[str] = ()) -> None:
        self.names = tuple(names)
        self.budget = max(2, int(budget))
        self.stride = 1
        self.seen = 0
        self._widths = dict(widths or {})
        self._complex = set(complex_names)
        self._count = 0
        self._index = np.empty(2 * self.budget, dtype=np.int64)
        self._columns: Dict[str, np.ndarray] = {}
        for name in self.names:
            dtype = np.complex128 if name in self._complex else np.float64
            shape = (2 * self.budget,) + ((self._widths[name],) if name in self._widths else ())
            self._columns[name] = np.full(shape, np.nan, dtype=dtype)

    def __len__(self) -> int:
        return self._count

    def extend(self, columns: Mapping[str, np.ndarray]) -> None:
        """Append rows (every column has the same length); missing columns stay NaN."""
        n = len(next(iter(columns.values()))) if columns else 0
        base = self.seen
        self.seen += n
        pos = 0
        while pos < n:
            index = base + np.arange(pos, n, dtype=np.int64)
            selected = np.nonzero(index % self.stride == 0)[0] + pos
            take = selected[:2 * self.budget - self._count]
            stop = self._count + len(take)
            self._index[self._count:stop] = base + take
            for name, values in columns.items():
                self._put(name, np.asarray(values)[take], self._count, stop)
            self._count = stop
            pos = n if len(take) == len(selected) else int(take[-1]) + 1
            while self._count > self.budget:
                self._compact()

    def _put(self, name: str, values: np.ndarray, start: int, stop: int) -> None:
        column = self._columns[name]
        if column.ndim == 2 and values.ndim == 2 and values.shape[1] != column.shape[1]:
            width = min(values.shape[1], column.shape[1])
            column[start:stop] = np.nan
            column[start:stop, :width] = values[:, :width]
        else:
            column[start:stop] = values

    def _compact(self) -> None:
        self.stride *= 2
        kept = np.nonzero(self._index[:self._count] % self.stride == 0)[0]
        n = len(kept)
        self._index[:n] = self._index[kept]
        for column in self._columns.values():
            column[:n] = column[kept]
            column[n:] = np.nan
        self._count = n

    def arrays(self) -> Dict[str, np.ndarray]:
        """Return copies of the kept rows, per column."""
        return {name: column[:self._count].copy() for name, column in self._columns.items()}
