"""
Coverage: how much of each run every recorded topic holds, and what the nodes say they sent.

Per run and topic (controller states, joint states, the monitor's poles and dominant pair) the
first and last sample time (seconds from the run's start), the count, and the count expected
at the topic's rate over the run's span (joint_sim's ``period_s``; the monitor reports one
sample per ``period_s`` of its own, :func:`ebac_ros.core.poles.is_reported`). A stream that
starts late or ends early against the run (by more than two of its periods) is a problem: a
monitor or recorder stopped before it had drained. The nodes' own counters on ``/diagnostics``
(joint_sim's and the controller's ``samples``, the monitor's ``published`` and
``lost_controller_records``) tell records lost on the way apart: a counter above what the bag
holds means the recorder lost messages, the monitor's lost records mean reports that were
never computed. A counter is compared only when the bag holds it from 0 (the recorder saw the
node start); a counter that goes down is a new process, whose count adds to the last one's.
"""

from dataclasses import dataclass
import struct
from typing import Dict, List, Optional, Sequence, Tuple

from ebac_ros.tools.analysis.runs import RunInfo, RunTracker
from ebac_ros.wire import topics
import numpy as np

#: The topics whose coverage is judged, and a short name for each.
COVERED = {
    topics.CONTROLLER_STATE: 'controller states',
    topics.JOINT_STATES: 'joint states',
    topics.POLES: 'pole reports',
    topics.DOMINANT: 'dominant-pair reports',
}
MONITOR_TOPICS = (topics.POLES, topics.DOMINANT)
#: A stream may start or end this many of its own periods away from the run's ends.
EDGE_PERIODS = 2.0
#: The counters read from /diagnostics: (node, key) and the topic the bag must hold them on.
COUNTERS = {
    ('joint_sim', 'samples'): topics.JOINT_STATES,
    ('ebac_controller', 'samples'): topics.CONTROLLER_STATE,
    ('dpm_monitor', 'published'): topics.POLES,
}
LOST_KEY = ('dpm_monitor', 'lost_controller_records')


def parse_diagnostics(data: bytes) -> List[Tuple[str, Dict[str, str]]]:
    """
    Return [(status name, {key: value})] of one CDR ``diagnostic_msgs/DiagnosticArray``.

    Raises ``ValueError`` for a message that is not one (bad header, a field past the end).
    """
    if len(data) < 4 or data[0] != 0 or data[1] not in (0, 1):
        raise ValueError('bad encapsulation header')
    endian = '<' if data[1] == 1 else '>'
    u32 = struct.Struct(endian + 'I')
    pos = 4

    def align(size: int) -> None:
        nonlocal pos
        pos += (-(pos - 4)) % size

    def uint() -> int:
        nonlocal pos
        align(4)
        if pos + 4 > len(data):
            raise ValueError('a field runs past the message')
        value = u32.unpack_from(data, pos)[0]
        pos += 4
        return int(value)

    def string() -> str:
        nonlocal pos
        n = uint()
        if n == 0 or pos + n > len(data):
            raise ValueError('bad string')
        text = bytes(data[pos:pos + n - 1]).decode('utf-8', errors='replace')
        pos += n
        return text

    uint()
    uint()          # header stamp
    string()        # frame_id
    out = []
    for _ in range(uint()):
        if pos + 1 > len(data):
            raise ValueError('a field runs past the message')
        pos += 1    # level (byte)
        name = string()
        string()    # message
        string()    # hardware_id
        values = {}
        for _ in range(uint()):
            key = string()
            values[key] = string()
        out.append((name, values))
    return out


@dataclass
class _Span:
    count: int = 0
    first_ns: int = 0
    last_ns: int = 0


class _Counter:
    """One node's counter over the bag: the first value seen and the total of its processes."""

    def __init__(self, first: int) -> None:
        self.first = first
        self.done = 0           # the counts of the processes that ended (the counter went down)
        self.last = first

    def add(self, value: int) -> None:
        if value < self.last:
            self.done += self.last
        self.last = value

    @property
    def total(self) -> int:
        return self.done + self.last


@dataclass(frozen=True)
class TopicCoverage:
    """
    One topic in one run.

    Attributes
    ----------
    topic, run, count
        The topic, the run, the messages of it the bag holds.
    first_s, last_s
        Sample times of its first and last message (seconds from the run's start; None: none).
    expected
        Messages at its rate over the run's span (None: the rate is not known).
    period_s
        That rate's period (s).

    """

    topic: str
    run: int
    count: int
    first_s: Optional[float]
    last_s: Optional[float]
    expected: Optional[int]
    period_s: Optional[float]


class CoverageTracker:
    """Collect stamps per (topic, run) and the nodes' counters, chunk by chunk."""

    def __init__(self) -> None:
        self._spans: Dict[Tuple[str, int], _Span] = {}
        self._counters: Dict[Tuple[str, str], _Counter] = {}
        self.lost_records = 0
        #: The joint states' runs, told apart by the controller states' rule.
        self._joint_runs = RunTracker()
        self.diagnostics = 0
        self.undecodable = 0

    # -- data ------------------------------------------------------------------------------
    def add(self, topic: str, runs: np.ndarray, stamps_ns: np.ndarray) -> None:
        """Count messages of ``topic`` with their runs and sample stamps."""
        if len(stamps_ns) == 0:
            return
        runs = np.asarray(runs, dtype=np.int64)
        stamps_ns = np.asarray(stamps_ns, dtype=np.int64)
        for run in np.unique(runs).tolist():
            mine = stamps_ns[runs == run]
            span = self._spans.get((topic, run))
            low, high = int(mine.min()), int(mine.max())
            if span is None:
                self._spans[(topic, run)] = _Span(len(mine), low, high)
            else:
                span.count += len(mine)
                span.first_ns = min(span.first_ns, low)
                span.last_ns = max(span.last_ns, high)

    def marker(self, log_ns: int, publish_ns: Optional[int] = None,
               clock_ns: Optional[int] = None) -> None:
        """Take a reset (joint_sim's config with stamp 0), as :meth:`RunTracker.marker`."""
        self._joint_runs.marker(log_ns, publish_ns, clock_ns)

    def joint_states(self, stamps_ns: np.ndarray, log_ns: np.ndarray, period_ns: int) -> None:
        """Count joint states, each in its run (told apart as :class:`~.runs.RunTracker` does)."""
        if len(stamps_ns) == 0:
            return
        stamps = np.asarray(stamps_ns, dtype=np.int64)
        runs, keep = self._joint_runs.assign(stamps, np.asarray(log_ns, dtype=np.int64),
                                             max(period_ns, 0))
        self.add(topics.JOINT_STATES, runs[keep], stamps[keep])

    def diagnostic(self, data: bytes) -> None:
        """Take one ``/diagnostics`` message: the counters of joint_sim, controller, monitor."""
        try:
            statuses = parse_diagnostics(data)
        except (ValueError, UnicodeDecodeError):
            self.undecodable += 1
            return
        self.diagnostics += 1
        for name, values in statuses:
            node = name.split(':', 1)[0].strip()
            for (who, key) in COUNTERS:
                if who != node or key not in values:
                    continue
                try:
                    value = int(values[key])
                except ValueError:
                    continue
                counter = self._counters.get((who, key))
                if counter is None:
                    self._counters[(who, key)] = _Counter(value)
                else:
                    counter.add(value)
            if node == LOST_KEY[0] and LOST_KEY[1] in values:
                try:
                    self.lost_records = max(self.lost_records, int(values[LOST_KEY[1]]))
                except ValueError:
                    pass

    # -- the end ---------------------------------------------------------------------------
    def table(self, runs: Sequence[RunInfo], period_ns: Optional[int],
              monitor_period_ns: Optional[int], monitor_expected: bool
              ) -> List[TopicCoverage]:
        """
        Return the coverage of every topic in every run.

        The run's span is from its first to its last sample on the controller or joint
        states. ``monitor_expected``: the bag has a monitor (its config or a report), so a run
        without its reports counts them as 0.
        """
        out = []
        for run in runs:
            ends = [(s.first_ns, s.last_ns) for (t, r), s in self._spans.items()
                    if r == run.index and t in (topics.CONTROLLER_STATE, topics.JOINT_STATES)]
            if not ends:
                continue
            start = min(a for a, _ in ends)
            end = max(b for _, b in ends)
            for topic in COVERED:
                span = self._spans.get((topic, run.index))
                if span is None and topic in MONITOR_TOPICS and not monitor_expected:
                    continue
                step = period_ns
                if topic in MONITOR_TOPICS:
                    step = (None if not monitor_period_ns or not period_ns
                            else max(monitor_period_ns, period_ns))
                expected = None if not step else int((end - start) // step) + 1
                out.append(TopicCoverage(
                    topic=topic, run=run.index, count=0 if span is None else span.count,
                    first_s=None if span is None else run.relative_s(span.first_ns),
                    last_s=None if span is None else run.relative_s(span.last_ns),
                    expected=expected, period_s=None if not step else step * 1e-9))
        return out

    def problems(self, table: Sequence[TopicCoverage], runs: Sequence[RunInfo],
                 recorded: Dict[str, int]) -> List[Tuple[str, Optional[int]]]:
        """
        Return [(sentence, run)] for streams that start late or end early, and lost records.

        ``recorded`` is the bag's message count per topic (the counters are compared with
        it).
        """
        out: List[Tuple[str, Optional[int]]] = []
        by_run: Dict[int, List[TopicCoverage]] = {}
        for row in table:
            by_run.setdefault(row.run, []).append(row)
        for run, rows in by_run.items():
            info = runs[run]
            start_s = min(r.first_s for r in rows if r.first_s is not None
                          and r.topic not in MONITOR_TOPICS)
            end_s = max(r.last_s for r in rows if r.last_s is not None
                        and r.topic not in MONITOR_TOPICS)
            for row in rows:
                name = COVERED[row.topic]
                tol = EDGE_PERIODS * row.period_s if row.period_s else 0.0
                if row.count == 0:
                    out.append((f'{row.topic}: no {name} in run {run} ({start_s:.4f}-'
                                f'{end_s:.4f} s; {info.samples} controller states)', run))
                    continue
                assert row.first_s is not None and row.last_s is not None
                if row.last_s < end_s - tol - 1e-9:
                    out.append((f'{row.topic}: the {name} of run {run} end at {row.last_s:.4f} '
                                f's, the run at {end_s:.4f} s ({row.count} of about '
                                f'{row.expected} at its rate): stopped early', run))
                if row.first_s > start_s + tol + 1e-9:
                    out.append((f'{row.topic}: the {name} of run {run} start at '
                                f'{row.first_s:.4f} s, the run at {start_s:.4f} s: started late',
                                run))
        for (node, key), topic in COUNTERS.items():
            counter = self._counters.get((node, key))
            if counter is None or counter.first != 0:
                continue     # the bag does not hold the counter from the node's start
            have = recorded.get(topic, 0)
            if counter.total > have:
                out.append((f'{topic}: the bag holds {have} of the {counter.total} messages '
                            f'{node} counted on /diagnostics ({key}): the recorder lost '
                            f'{counter.total - have}', None))
        if self.lost_records:
            out.append((f'{topics.POLES}: the monitor lost {self.lost_records} controller '
                        'records (its input queue overflowed, lost_controller_records on '
                        '/diagnostics): no report was computed for them', None))
        return out
