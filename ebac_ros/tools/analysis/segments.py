"""
Step segments of a streamed run, each in a buffer of at most ``max_segment_s`` of samples.

The semantics are those of :func:`ebac_ros.core.metrics.segment_metrics`: a step is a sample
where the reference changes (by more than ``MIN_CHANGE``; a reference that starts non-zero is a
step at the first sample), a segment runs from its step to the sample before the next one, its
initial value is the output at the sample before the step (0 at the first sample). Here a
segment also ends ``max_segment_s`` after its step, so a long hold costs bounded memory; the
samples after that until the next step belong to no segment.
"""

from dataclasses import dataclass
from typing import Callable, Dict, List, Optional

import numpy as np

#: The reference change that counts as a step (find_steps' default).
MIN_CHANGE = 1e-9
#: Columns kept per segment sample.
COLUMNS = ('t', 'y', 'r', 'e', 'k_p', 'k_v', 'x3')


@dataclass
class SegmentData:
    """
    The samples of one step segment.

    Attributes
    ----------
    index
        0-based number of the segment in the bag.
    columns
        {name: array} of :data:`COLUMNS`, from the step on.
    initial_value
        Output at the sample before the step (0 for a step at the bag's first sample).
    truncated
        True when the segment was cut at ``max_segment_s``.
    context
        What the caller attached when the segment opened (parameters in effect, ...).

    """

    index: int
    columns: Dict[str, np.ndarray]
    initial_value: float
    truncated: bool
    context: Dict[str, object]

    @property
    def samples(self) -> int:
        """Return the number of samples."""
        return int(len(self.columns['t']))


class SegmentTracker:
    """
    Find the steps of the reference in a stream of controller states and buffer each segment.

    Parameters
    ----------
    max_segment_s
        Longest segment kept (s, from its step).
    on_segment
        Called with each finished :class:`SegmentData` (with at least two samples).
    on_open
        Called when a segment opens, with its step time; returns the segment's context.

    """

    def __init__(self, max_segment_s: float, on_segment: Callable[[SegmentData], None],
                 on_open: Optional[Callable[[float], Dict[str, object]]] = None) -> None:
        self.max_segment_s = float(max_segment_s)
        self._on_segment = on_segment
        self._on_open = on_open
        self._prev_r: Optional[float] = None
        self._prev_y = 0.0
        self._parts: Optional[Dict[str, List[np.ndarray]]] = None
        self._step_t = 0.0
        self._y0 = 0.0
        self._full = False
        self._context: Dict[str, object] = {}
        self.count = 0
        self.steps = 0
        self.samples = 0

    def add(self, columns: Dict[str, np.ndarray]) -> None:
        """Take the next controller-state rows (in stamp order): every name of COLUMNS."""
        r = np.asarray(columns['r'], dtype=float)
        n = len(r)
        if n == 0:
            return
        prev = r[0] if self._prev_r is None else self._prev_r
        jumps = np.abs(np.diff(r, prepend=prev)) > MIN_CHANGE
        if self._prev_r is None and abs(r[0]) > MIN_CHANGE:
            jumps[0] = True
        y = np.asarray(columns['y'], dtype=float)
        bounds = [int(i) for i in np.nonzero(jumps)[0]]
        first = self.samples == 0
        start = 0
        for step in bounds + [n]:
            if step > start:
                self._append(columns, start, step)
            if step == n:
                break
            self._close()
            if step > 0:
                y0 = float(y[step - 1])
            else:
                y0 = 0.0 if first else self._prev_y
            self._open(float(columns['t'][step]), y0)
            start = step
        self._prev_r = float(r[-1])
        self._prev_y = float(y[-1])
        self.samples += n

    def _open(self, step_t: float, y0: float) -> None:
        self.steps += 1
        self._parts = {name: [] for name in COLUMNS}
        self._step_t = step_t
        self._y0 = y0
        self._full = False
        self._context = self._on_open(step_t) if self._on_open is not None else {}

    def _append(self, columns: Dict[str, np.ndarray], start: int, stop: int) -> None:
        if self._parts is None or self._full:
            return
        t = np.asarray(columns['t'][start:stop], dtype=float)
        # keep samples up to max_segment_s after the step (a tolerance for rounded stamps)
        keep = int(np.searchsorted(t - self._step_t, self.max_segment_s + 1e-9, side='right'))
        if keep < len(t):
            self._full = True
        for name in COLUMNS:
            self._parts[name].append(np.asarray(columns[name][start:start + keep], dtype=float))

    def _close(self) -> None:
        if self._parts is None:
            return
        cols = {name: (np.concatenate(parts) if parts else np.zeros(0))
                for name, parts in self._parts.items()}
        self._parts = None
        if len(cols['t']) >= 2:
            self._on_segment(SegmentData(index=self.count, columns=cols,
                                         initial_value=self._y0, truncated=self._full,
                                         context=self._context))
            self.count += 1

    def finish(self) -> None:
        """Close the last segment."""
        self._close()
