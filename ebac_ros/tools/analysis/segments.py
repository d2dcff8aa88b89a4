"""
Segments of a streamed run: a segment follows the experiment, and knows whether it is whole.

A segment opens at a step of the reference (a change by more than ``MIN_CHANGE``; a reference
that starts non-zero is a step at the first sample) or at an accepted change of the
controller's configuration, and ends at the next of these, at the start of a new run (a reset,
a new joint_sim: the caller's run index, or sample times going back), at the end of the data,
or ``max_segment_s`` after it opened (bounded memory). Its initial value is the output at the
sample before it (0 at a run's first sample).

A gap in the samples (more than ``GAP_PERIODS`` sample periods between two stamps) is data
quality, not the end of a step: the segment goes on across it and lists it in ``gaps``; the
metrics say how much each gap can change them (:mod:`ebac_ros.tools.analysis.bounds`). Only a
reference that changed inside a gap opens a segment whose start is unknown.
"""

from dataclasses import dataclass, field
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

#: The reference change that counts as a step (find_steps' default).
MIN_CHANGE = 1e-9
#: Columns kept per segment sample.
COLUMNS = ('t', 'y', 'r', 'e', 'k_p', 'k_v', 'x3', 'x4', 'state_age_s', 'periodicity_s',
           'dropped_states')
#: A stamp difference above this many periods is a gap (samples missing).
GAP_PERIODS = 1.5


@dataclass
class SegmentData:
    """
    The samples of one segment.

    Attributes
    ----------
    index
        0-based number of the segment in the bag.
    kind
        'step' (opened by a reference change) or 'change' (by a configuration change).
    columns
        {name: array} of :data:`COLUMNS`, from the segment's first sample on.
    initial_value
        Output at the sample before the segment (0 at a run's first sample).
    start_known
        False when the segment opened after a gap across which r changed: its step lies in
        the missing data.
    end
        'step', 'change', 'reset' (a new run), 'end' (the data ends) or 'max_segment'.
    context
        What the caller attached when the segment opened (configuration in effect, ...).
    run
        The run the segment belongs to.
    gaps
        (before, after) stamps (ns) of each gap inside the segment.

    """

    index: int
    kind: str
    columns: Dict[str, np.ndarray]
    initial_value: float
    start_known: bool
    end: str
    context: Dict[str, object]
    run: int = 0
    gaps: List[Tuple[int, int]] = field(default_factory=list)

    @property
    def samples(self) -> int:
        """Return the number of samples."""
        return int(len(self.columns['t']))

    @property
    def truncated(self) -> bool:
        """Return True when the segment was cut at max_segment_s."""
        return self.end == 'max_segment'


class SegmentTracker:
    """
    Split a stream of controller states (in stamp order) into segments.

    Parameters
    ----------
    max_segment_s
        Longest segment kept (s, from its start).
    on_segment
        Called with each finished :class:`SegmentData` (with at least two samples).
    on_open
        Called when a segment opens, with its first sample's stamp (ns) and its run; returns
        its context.

    """

    def __init__(self, max_segment_s: float, on_segment: Callable[[SegmentData], None],
                 on_open: Optional[Callable[[int, int], Dict[str, object]]] = None) -> None:
        self.max_segment_s = float(max_segment_s)
        self._on_segment = on_segment
        self._on_open = on_open
        self.period_ns: Optional[int] = None
        self._prev_r: Optional[float] = None
        self._prev_y = 0.0
        self._prev_stamp: Optional[int] = None
        self._parts: Optional[Dict[str, List[np.ndarray]]] = None
        self._kind = 'step'
        self._start_ns = 0
        self._start_t = 0.0
        self._y0 = 0.0
        self._start_known = True
        self._full = False
        self._context: Dict[str, object] = {}
        self._run = 0
        self._prev_run: Optional[int] = None
        self._seg_run = 0
        self._seg_gaps: List[Tuple[int, int]] = []
        self.count = 0
        self.gaps: List[Tuple[int, int]] = []
        self.gap_runs: List[int] = []
        self.resets = 0
        self.samples = 0

    def add(self, stamp_ns: np.ndarray, columns: Dict[str, np.ndarray],
            changes: Sequence[int] = (), runs: Optional[np.ndarray] = None) -> None:
        """
        Take the next rows: ``stamp_ns`` (int64, increasing but for resets), every COLUMNS name.

        ``changes`` are the row indices at which a new controller configuration starts;
        ``runs`` the run index of each row (None: a new run where the stamps go back).
        """
        stamp = np.asarray(stamp_ns, dtype=np.int64)
        n = len(stamp)
        if n == 0:
            return
        if self.period_ns is None and n > 1:
            diffs = np.diff(stamp)
            diffs = diffs[diffs > 0]
            if len(diffs):
                self.period_ns = int(np.median(diffs[:1000]))
        r = np.asarray(columns['r'], dtype=float)
        y = np.asarray(columns['y'], dtype=float)
        prev_stamp = np.concatenate([[self._prev_stamp if self._prev_stamp is not None
                                      else stamp[0]], stamp[:-1]])
        step_ns = stamp - prev_stamp
        if runs is None:
            run = np.cumsum(step_ns < 0) + self._run
        else:
            run = np.asarray(runs, dtype=np.int64)
        prev_run = np.concatenate([[run[0] if self._prev_run is None else self._prev_run],
                                   run[:-1]])
        new_run = run != prev_run
        reset = new_run.copy()
        if self._prev_stamp is None:
            new_run[0] = True
        gap = np.zeros(n, dtype=bool)
        if self.period_ns:
            gap = (step_ns > GAP_PERIODS * self.period_ns) & ~new_run
        prev_r = np.concatenate([[r[0] if self._prev_r is None else self._prev_r], r[:-1]])
        jump = np.abs(r - prev_r) > MIN_CHANGE
        jump[new_run] = np.abs(r[new_run]) > MIN_CHANGE
        change = np.zeros(n, dtype=bool)
        change[[int(i) for i in changes if 0 <= int(i) < n]] = True
        for i in np.nonzero(gap)[0]:
            self.gaps.append((int(prev_stamp[i]), int(stamp[i])))
            self.gap_runs.append(int(run[i]))
        bounds = np.nonzero(jump | new_run | change)[0]
        inner_gaps = gap & ~(jump | new_run | change)
        start = 0
        for b in [int(i) for i in bounds] + [n]:
            if b > start:
                self._append(columns, start, b, stamp, prev_stamp, inner_gaps)
            if b == n:
                break
            if reset[b]:
                self.resets += 1
                self._close('reset')
            elif jump[b] or new_run[b]:
                self._close('step')
            else:
                self._close('change')
            y0 = 0.0 if new_run[b] else (float(y[b - 1]) if b > 0 else self._prev_y)
            self._run = int(run[b])
            if jump[b]:
                # a reference that changed inside a gap: the step's time is not known
                self._open('step', int(stamp[b]), float(columns['t'][b]), y0,
                           start_known=not gap[b])
            elif change[b]:
                self._open('change', int(stamp[b]), float(columns['t'][b]), y0,
                           start_known=True)
            start = b
        self._prev_r = float(r[-1])
        self._prev_y = float(y[-1])
        self._prev_stamp = int(stamp[-1])
        self._prev_run = int(run[-1])
        self._run = int(run[-1])
        self.samples += n

    def _open(self, kind: str, start_ns: int, start_t: float, y0: float,
              start_known: bool) -> None:
        self._parts = {name: [] for name in COLUMNS}
        self._kind = kind
        self._start_ns = start_ns
        self._start_t = start_t
        self._y0 = y0
        self._start_known = start_known
        self._full = False
        self._seg_run = self._run
        self._seg_gaps = []
        self._context = (self._on_open(start_ns, self._run) if self._on_open is not None
                         else {})

    def _append(self, columns: Dict[str, np.ndarray], start: int, stop: int,
                stamp: np.ndarray, prev_stamp: np.ndarray, gap: np.ndarray) -> None:
        if self._parts is None or self._full:
            return
        t = np.asarray(columns['t'][start:stop], dtype=float)
        # keep samples up to max_segment_s after the start (a tolerance for rounded stamps)
        keep = int(np.searchsorted(t - self._start_t, self.max_segment_s + 1e-9,
                                   side='right'))
        if keep < len(t):
            self._full = True
        for i in np.nonzero(gap[start:start + keep])[0] + start:
            self._seg_gaps.append((int(prev_stamp[i]), int(stamp[i])))
        for name in COLUMNS:
            self._parts[name].append(np.asarray(columns[name][start:start + keep], dtype=float))

    def _close(self, end: str) -> None:
        if self._parts is None:
            return
        cols = {name: (np.concatenate(parts) if parts else np.zeros(0))
                for name, parts in self._parts.items()}
        self._parts = None
        if len(cols['t']) >= 2:
            self._on_segment(SegmentData(index=self.count, kind=self._kind, columns=cols,
                                         initial_value=self._y0, start_known=self._start_known,
                                         end='max_segment' if self._full else end,
                                         context=self._context, run=self._seg_run,
                                         gaps=list(self._seg_gaps)))
            self.count += 1

    def finish(self) -> None:
        """Close the last segment (its end is the end of the data)."""
        self._close('end')
