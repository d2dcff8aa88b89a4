"""Figure traces decimated to a fixed budget of points, whatever the length of the bag."""

from typing import Dict, Mapping, Optional, Sequence

import numpy as np


def bucket_extremes(index: np.ndarray, values: Sequence[np.ndarray], stride: int) -> np.ndarray:
    """
    Return the rows to keep of rows with running ``index``: per bucket of ``stride`` indices.

    Each bucket keeps its first and last row and, for each column of ``values``, the rows of
    its minimum and maximum (NaN ignored), so the extremes of every such column survive any
    number of rounds (a min/max-preserving decimation, as plotting tools' M4). ``index`` is
    ascending; the result is sorted row positions.
    """
    n = len(index)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    bucket = np.asarray(index, dtype=np.int64) // max(int(stride), 1)
    starts = np.flatnonzero(np.r_[True, bucket[1:] != bucket[:-1]])
    ends = np.r_[starts[1:], n] - 1
    keep = [starts, ends]
    for column in values:
        column = np.asarray(column, dtype=float)
        for fill, pick in ((np.inf, starts), (-np.inf, ends)):
            order = np.lexsort((np.where(np.isnan(column), fill, column), bucket))
            # in (bucket, value) order the first of a bucket is its min, the last its max
            keep.append(order[pick])
    return np.unique(np.concatenate(keep))


class DecimatedTrace:
    """
    Keep a bounded, decimated copy of a stream, doubling the decimation when the budget fills.

    Without ``keys`` the rows kept are those whose running index is a multiple of the current
    stride (uniform at every moment). With ``keys`` each bucket of ``stride`` rows keeps its
    first and last row and the rows of the minimum and maximum of each key column
    (:func:`bucket_extremes`): the extremes of y or K_p survive, a reset's dip included. The
    trace holds at most ``budget`` rows.

    Parameters
    ----------
    names
        Column names; each column is float64 (1-D) unless ``widths`` gives it a width.
    budget
        Maximum number of rows kept (>= 2; with keys at least 4 per key and bucket).
    widths
        Optional {name: k} for 2-D columns of k values per row (complex columns are named in
        ``complex_names``).
    complex_names
        Columns stored as complex128.
    keys
        1-D columns whose extremes every bucket keeps.

    """

    def __init__(self, names: Sequence[str], budget: int = 4000,
                 widths: Optional[Mapping[str, int]] = None,
                 complex_names: Sequence[str] = (), keys: Sequence[str] = ()) -> None:
        self.names = tuple(names)
        self.keys = tuple(keys)
        self.budget = max(2 + 2 * len(self.keys), int(budget))
        self.stride = 1
        self.seen = 0
        self._widths = dict(widths or {})
        self._complex = set(complex_names)
        self._count = 0
        self._capacity = 2 * self.budget
        self._index = np.empty(self._capacity, dtype=np.int64)
        self._columns: Dict[str, np.ndarray] = {}
        for name in self.names:
            dtype = np.complex128 if name in self._complex else np.float64
            shape = (self._capacity,) + ((self._widths[name],) if name in self._widths else ())
            self._columns[name] = np.full(shape, np.nan, dtype=dtype)

    def __len__(self) -> int:
        return self._count

    def extend(self, columns: Mapping[str, np.ndarray]) -> None:
        """Append rows (every column has the same length); missing columns stay NaN."""
        n = len(next(iter(columns.values()))) if columns else 0
        base = self.seen
        self.seen += n
        if not self.keys:
            self._extend_uniform(columns, n, base)
            return
        index = base + np.arange(n, dtype=np.int64)
        arrays = {name: np.asarray(values) for name, values in columns.items()}
        pos = 0
        while pos < n:
            # a piece that fits the free room even if the current stride keeps every row
            stop = min(n, pos + max(self._capacity - self._count, 1))
            piece = slice(pos, stop)
            take = pos + bucket_extremes(index[piece], self._key_values(arrays, piece),
                                         self.stride)
            self._append(index[take], {name: a[take] for name, a in arrays.items()})
            pos = stop
            while self._count > self.budget:
                self._compact()

    def _key_values(self, arrays: Mapping[str, np.ndarray], rows: slice) -> list:
        return [arrays[k][rows] if k in arrays else np.full(rows.stop - rows.start, np.nan)
                for k in self.keys]

    def _append(self, index: np.ndarray, columns: Mapping[str, np.ndarray]) -> None:
        start, stop = self._count, self._count + len(index)
        self._index[start:stop] = index
        for name, values in columns.items():
            self._put(name, values, start, stop)
        self._count = stop

    def _extend_uniform(self, columns: Mapping[str, np.ndarray], n: int, base: int) -> None:
        pos = 0
        while pos < n:
            index = base + np.arange(pos, n, dtype=np.int64)
            selected = np.nonzero(index % self.stride == 0)[0] + pos
            take = selected[:self._capacity - self._count]
            self._append(base + take, {name: np.asarray(values)[take]
                                       for name, values in columns.items()})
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
        index = self._index[:self._count]
        if self.keys:
            # The newest bucket fills row by row: reduce at the same stride first, and widen
            # the buckets only while that leaves less than a quarter of the budget free.
            values = [self._columns[k][:self._count] for k in self.keys]
            kept = bucket_extremes(index, values, self.stride)
            while len(kept) > 3 * self.budget // 4:
                self.stride *= 2
                kept = bucket_extremes(index, values, self.stride)
        else:
            self.stride *= 2
            kept = np.nonzero(index % self.stride == 0)[0]
        n = len(kept)
        self._index[:n] = self._index[kept]
        for column in self._columns.values():
            column[:n] = column[kept]
            column[n:] = np.nan
        self._count = n

    def arrays(self) -> Dict[str, np.ndarray]:
        """Return copies of the kept rows, per column."""
        return {name: column[:self._count].copy() for name, column in self._columns.items()}


class PlaneTrace(DecimatedTrace):
    """
    Keep rows whose complex ``key`` column's first entry lands in a new cell of the plane.

    For the pole map (Fig. 11a): the dominant pole's place decides, per run, on a grid of
    ``cell`` (rad/s) that doubles whenever the budget fills, so a branch that a long bag runs
    through hundreds of times is kept once, its whole shape, instead of every k-th report
    (which in a long bag keeps only the poles at rest). Rows stay in arrival order.
    """

    def __init__(self, names: Sequence[str], budget: int, key: str, run: str = 'run',
                 cell: float = 0.05, **kwargs: object) -> None:
        super().__init__(names, budget, **kwargs)  # type: ignore[arg-type]
        self._key = key
        self._run = run
        self.cell = float(cell)
        self._seen_cells: set = set()

    def _cells(self, values: np.ndarray, runs: np.ndarray) -> list:
        first = np.asarray(values)
        first = first[:, 0] if first.ndim == 2 else first
        re = np.round(np.nan_to_num(first.real) / self.cell).astype(np.int64)
        im = np.round(np.nan_to_num(first.imag) / self.cell).astype(np.int64)
        return list(zip(np.nan_to_num(runs).astype(np.int64).tolist(), re.tolist(),
                        im.tolist()))

    def extend(self, columns: Mapping[str, np.ndarray]) -> None:
        """Append the rows that reach a new cell (every column has the same length)."""
        n = len(next(iter(columns.values()))) if columns else 0
        base = self.seen
        self.seen += n
        if n == 0:
            return
        runs = columns.get(self._run, np.zeros(n))
        take = []
        for i, cell in enumerate(self._cells(columns[self._key], np.asarray(runs))):
            if cell not in self._seen_cells:
                self._seen_cells.add(cell)
                take.append(i)
        pos = 0
        while pos < len(take):
            rows = np.asarray(take[pos:pos + self._capacity - self._count], dtype=np.int64)
            self._append(base + rows, {name: np.asarray(v)[rows] for name, v in columns.items()})
            pos += len(rows)
            while self._count > self.budget:
                self._coarsen()

    def _coarsen(self) -> None:
        self.cell *= 2.0
        self._seen_cells = set()
        count = self._count
        cells = self._cells(self._columns[self._key][:count], self._columns[self._run][:count])
        kept = []
        for i, cell in enumerate(cells):
            if cell not in self._seen_cells:
                self._seen_cells.add(cell)
                kept.append(i)
        rows = np.asarray(kept, dtype=np.int64)
        n = len(rows)
        self._index[:n] = self._index[rows]
        for column in self._columns.values():
            column[:n] = column[rows]
            column[n:] = np.nan
        self._count = n
