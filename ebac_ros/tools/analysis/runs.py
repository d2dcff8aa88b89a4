"""
Runs of a bag: a reset or a new joint_sim starts a new one.

A run starts at the bag's first controller state, where the sample stamps go back to the start
(at most one period after 0: a lockstep reset or a new joint_sim, sim time from 0), and at a
reset that leaves the stamps going on (real time, wall clock): joint_sim publishes its
``/joint_sim/config`` again with ``stamp_ns: 0`` before the run's first sample, so the first
controller state logged after that record starts the run, unless its wall-clock stamp is before
the bound of :meth:`RunTracker.marker` (a late state of the old run). With sim-time stamps the
record only names the reason. A stamp that goes back elsewhere is out of order (dropped,
counted). A configuration record belongs to the run in whose log-time span it was recorded;
times are from the run's start (:attr:`RunInfo.origin_ns`).
"""

import bisect
from dataclasses import dataclass
from typing import List, Optional, Tuple

import numpy as np

#: Stamps above this are wall clock (after 1973), not sim time from 0.
WALL_CLOCK_NS = 100_000_000 * 1_000_000_000


@dataclass
class RunInfo:
    """
    One run.

    Attributes
    ----------
    index
        0-based number of the run in the bag.
    reason
        'start' (the bag's first sample), 'reset' (joint_sim's config record with stamp 0),
        'stamps restart' (the stamps went back to 0 without such a record: a new joint_sim).
    start_log_ns
        Log time from which records belong to this run.
    first_stamp_ns, last_stamp_ns
        Stamps of its first and last controller state.
    samples
        Controller states in it.

    """

    index: int
    reason: str
    start_log_ns: int
    first_stamp_ns: int
    last_stamp_ns: int
    samples: int = 0

    @property
    def origin_ns(self) -> int:
        """Return the stamp of the run's time 0 (0 for sim time, else its first stamp)."""
        return self.first_stamp_ns if self.first_stamp_ns >= WALL_CLOCK_NS else 0

    def relative_s(self, stamp_ns: Optional[int]) -> Optional[float]:
        """Return seconds from the run's start of ``stamp_ns`` (None stays None)."""
        return None if stamp_ns is None else (int(stamp_ns) - self.origin_ns) * 1e-9


class RunTracker:
    """Assign each controller state (in stream order) to a run."""

    def __init__(self) -> None:
        self.runs: List[RunInfo] = []
        self._markers: List[int] = []
        #: Each marker's bound on the samples' clock: the reset's clock time, else its publish
        #: time where that differs from its log time, else None.
        self._bounds: List[Optional[int]] = []
        self._last_stamp: Optional[int] = None
        self.out_of_order = 0

    def marker(self, log_ns: int, publish_ns: Optional[int] = None,
               clock_ns: Optional[int] = None) -> None:
        """
        Take a joint_sim config record with stamp 0 (a reset) logged at ``log_ns``.

        A wall-clock stamp below the bound stays in the old run. The bound is ``clock_ns``,
        the reset's time on the samples' clock (the record's ``reset_clock_ns``, kept by a
        conversion); without it ``publish_ns``, the record's source timestamp from the same
        clock; a publish time equal to the log time is none (no bound).
        """
        if self.runs:
            self._markers.append(int(log_ns))
            if clock_ns is None and publish_ns is not None and int(publish_ns) != int(log_ns):
                clock_ns = publish_ns
            self._bounds.append(None if clock_ns is None else int(clock_ns))

    def _drop_markers(self, log_ns: int) -> None:
        """Forget the markers logged up to ``log_ns`` (their run has started)."""
        kept = [i for i, m in enumerate(self._markers) if m > log_ns]
        self._markers = [self._markers[i] for i in kept]
        self._bounds = [self._bounds[i] for i in kept]

    def run_at_log(self, log_ns: Optional[int]) -> int:
        """Return the run whose log-time span holds ``log_ns`` (0 before the first)."""
        if log_ns is None or not self.runs:
            return len(self.runs) - 1 if self.runs else 0
        starts = [r.start_log_ns for r in self.runs]
        return max(0, bisect.bisect_right(starts, int(log_ns)) - 1)

    def assign(self, stamp_ns: np.ndarray, log_ns: np.ndarray, period_ns: int
               ) -> Tuple[np.ndarray, np.ndarray]:
        """
        Return (run index, keep) of each state; ``keep`` False for a state out of order.

        ``period_ns`` is the sample period (0: not known yet).
        """
        n = len(stamp_ns)
        runs = np.zeros(n, dtype=np.int64)
        keep = np.ones(n, dtype=bool)
        if n and self.runs and not self._markers and self._last_stamp is not None and \
                int(stamp_ns[0]) > self._last_stamp and bool(np.all(np.diff(stamp_ns) > 0)):
            run = self.runs[-1]       # the common case: one run goes on
            run.last_stamp_ns = self._last_stamp = int(stamp_ns[-1])
            run.samples += n
            runs[:] = run.index
            return runs, keep
        stamps = [int(s) for s in stamp_ns]
        logs = [int(v) for v in log_ns]
        for i in range(n):
            s, log = stamps[i], logs[i]
            pending = self._markers[0] if self._markers and self._markers[0] <= log else None
            if not self.runs:
                self._start('start', log, s)
            elif self._last_stamp is not None and s <= self._last_stamp:
                if s > period_ns:
                    keep[i] = False
                    self.out_of_order += 1
                    runs[i] = len(self.runs) - 1
                    continue
                self._start('stamps restart' if pending is None else 'reset',
                            log if pending is None else pending, s)
                self._drop_markers(log)
            elif pending is not None and s >= WALL_CLOCK_NS and (
                    self._bounds[0] is None or s >= self._bounds[0]):
                self._start('reset', pending, s)
                self._drop_markers(log)
            run = self.runs[-1]
            run.last_stamp_ns = s
            run.samples += 1
            runs[i] = run.index
            self._last_stamp = s
        return runs, keep

    def _start(self, reason: str, log_ns: int, stamp_ns: int) -> None:
        self.runs.append(RunInfo(index=len(self.runs), reason=reason, start_log_ns=log_ns,
                                 first_stamp_ns=stamp_ns, last_stamp_ns=stamp_ns))
