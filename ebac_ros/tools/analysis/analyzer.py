"""
One pass over one bag: integrity, segments and their metrics, the pole check, figure traces.

:func:`analyze_bag` streams the bag chunk by chunk (:func:`ebac_ros.bag.iter_batches`, every
chunk checked) and keeps only bounded state, so a 60-minute bag needs the memory of a 1-minute
one. The model, gains and reference come from the nodes' config topics and the controller
state (x3, x4 included); every number comes from the core: :func:`~ebac_ros.core.step_metrics`
per segment, :func:`~ebac_ros.core.analyze_poles` for the poles. A number is given only when
the bag holds the data it needs; otherwise it is NaN (``null`` in JSON) and the reason is
listed in ``problems``. So is every nonzero loss count of a reader, from the last
``/mcap_recorder/losses`` and ``/dpm_monitor/losses`` record in the bag
(:mod:`ebac_ros.wire.losses`): messages the recorder's or the monitor's publishers sent that it
never took.
"""

from dataclasses import dataclass, field, replace
import math
from pathlib import Path
import time
from typing import Any, Dict, List, Optional, TextIO, Tuple

from ebac_ros.bag import bag_files, Integrity, iter_batches
from ebac_ros.core import analyze_poles, DominantPair, PoleReport, step_metrics, StepMetrics
from ebac_ros.core.errors import EbacError
from ebac_ros.tools.analysis import decode
from ebac_ros.tools.analysis.bounds import MAX_GAP_FRACTION, metric_bounds, MetricBounds, \
    too_wide
from ebac_ros.tools.analysis.checks import PoleCheck
from ebac_ros.tools.analysis.config import (config_topics, ConfigTracker, CONTROLLER_NODE,
                                            FROM_PRESET, MISSING, MODEL_NODE, MONITOR_NODE, NODES,
                                            parse_config)
from ebac_ros.tools.analysis.coverage import CoverageTracker, TopicCoverage
from ebac_ros.tools.analysis.reference import run_references, RunReference
from ebac_ros.tools.analysis.runs import RunInfo, RunTracker
from ebac_ros.tools.analysis.segments import SegmentData, SegmentTracker
from ebac_ros.tools.analysis.traces import DecimatedTrace, PlaneTrace
from ebac_ros.tools.analysis.windows import StampWindow
from ebac_ros.tools.report import build_result, ReproductionResult
from ebac_ros.wire import cdr, topics
from ebac_ros.wire.config import model_period_s
from ebac_ros.wire.losses import loss_counts, LOSS_KINDS, loss_problems, LossRecord, \
    parse_losses
import numpy as np

TOPICS = {
    'state': topics.CONTROLLER_STATE,
    'joint': topics.JOINT_STATES,
    'poles': topics.POLES,
    'dominant': topics.DOMINANT,
}
#: The readers' loss counts (wire/losses.py).
LOSS_TOPICS = (topics.RECORDER_LOSSES, topics.MONITOR_LOSSES)


def read_topics(model_node: str = MODEL_NODE) -> Tuple[str, ...]:
    """Return the topics read from a bag whose model comes from ``model_node``."""
    return (tuple(TOPICS.values()) + tuple(config_topics(model_node))
            + (topics.DIAGNOSTICS,) + LOSS_TOPICS)


#: The topics read from a bag whose model comes from joint_sim.
READ_TOPICS = read_topics()
#: Poles kept per monitor message (the paper's loop has 4 after the hidden pair is removed).
POLE_WIDTH = 12
#: Controller states kept for pairing the monitor's messages by stamp.
WINDOW = 16384
#: Minimum time between two progress lines (s), and the run time before the first.
PROGRESS_PERIOD_S = 0.5
#: Times after each segment's start at which the poles are recomputed (t0, t05).
POLE_TIMES_S = (0.0, 0.5)
#: A pole time's state may be this fraction of the step's rise time away from it.
POLE_TIME_FRACTION = 0.05
_CS_COLUMNS = ('e', 'k_p', 'k_v', 'r', 'x3', 'x4', 'run')
#: Joint-state stamps kept (arrival order) to tell the loop's skipped samples from lost states.
JOINT_RING = 65536
#: Default number of monitor messages recomputed per bag, spread evenly: a wrong model or gain
#: makes every message differ, so an even sample finds it (a 100 Hz monitor: 2.5 s of them).
DEFAULT_POLE_CHECK_MAX = 250
#: The step metrics that need the whole response (its final value).
STEP_FIELDS = ('final_value', 'rise_time_s', 'settling_time_s', 'overshoot_pct', 'peak_value',
               'peak_time_s', 'steady_state_error')


@dataclass(frozen=True)
class AnalysisOptions:
    """
    Settings of one analysis.

    Attributes
    ----------
    preset
        A preset for nodes whose config topic the bag lacks (None: none; an explicit choice,
        labelled as such in the report).
    band
        Settling band (0.02: 2 %).
    max_segment_s
        Longest segment kept (s).
    min_hold_s
        Data that must follow the settling time for the step's metrics to be given (s).
    pole_check_max
        Most monitor messages to recompute, spread evenly over the bag (0: every one).
    trace_budget, pole_trace_budget
        Points kept for the figures.
    progress
        Where to print progress (None: nowhere).
    label
        Name of the bag in tables (default: the file's stem).
    model_node
        The node whose ``~/config`` record is the model (default joint_sim; mujoco_joint,
        dpm_monitor or any node that publishes ``plant.*``/``drive.*``).
    namespace
        The arm to analyze in a bag of several: its nodes' topics are read under it
        (``/arm1/joint_states``, ``/arm1/joint_sim/config``, ...); '' is the root.

    """

    preset: Optional[str] = None
    band: float = 0.02
    max_segment_s: float = 10.0
    min_hold_s: float = 0.1
    pole_check_max: int = DEFAULT_POLE_CHECK_MAX
    trace_budget: int = 4000
    pole_trace_budget: int = 2000
    progress: Optional[TextIO] = None
    label: Optional[str] = None
    model_node: str = MODEL_NODE
    namespace: str = ''


@dataclass
class SegmentResult:
    """
    One segment: metrics (NaN where the bag lacks the data), poles, the reproduction keys.

    Attributes
    ----------
    index, kind, metrics, samples, duration_s, end, whole
        Number, 'step' or 'change', step metrics, samples, time from the start to the last
        sample, end reason, whether its data is whole (start known, no gap, a real end).
    report_times_s
        Times after the start of the pole reports (None: no sample there).
    result
        The ReproductionResult of the segment: the poles at POLE_TIMES_S (empty: no sample
        there, or no model or x3).
    controller, sequence
        The controller's gains and its configuration's sequence number in effect.
    missing
        Why metrics are absent (empty when all are given).

    """

    index: int
    kind: str
    metrics: StepMetrics
    samples: int
    duration_s: float
    end: str
    whole: bool
    report_times_s: List[Optional[float]]
    result: ReproductionResult
    controller: Optional[Dict[str, Any]]
    sequence: Optional[int]
    last_log_ns: int = 0
    missing: List[str] = field(default_factory=list)
    run: int = 0
    bounds: MetricBounds = field(default_factory=MetricBounds)
    gaps: List[Tuple[float, float]] = field(default_factory=list)
    #: The loop's timing over the segment (:func:`loop_timing`); empty for a bag without it.
    timing: Dict[str, float] = field(default_factory=dict)
    #: Its first sample (e, r, y, x3, x4, k_p, k_v and its stamp_ns): the operating point a
    #: change is judged at; empty when the start is not known.
    start_state: Dict[str, float] = field(default_factory=dict)

    @property
    def truncated(self) -> bool:
        """Return True when the segment was cut at max_segment_s."""
        return self.end == 'max_segment'


@dataclass(frozen=True)
class Gap:
    """
    Controller states missing between two samples of a run.

    Attributes
    ----------
    run, start_s, end_s
        The run and the sample times (from its start) before and after the gap.
    missing
        Samples missing (by the period).
    kind
        'loop' (absent from /joint_states too: never published, joint_sim skipped them when
        it woke late, or lost on every topic) or 'recorder' (joint_sim published them, the
        controller states were lost on the way to the bag).

    """

    run: int
    start_s: float
    end_s: float
    missing: int
    kind: str


#: Why a gap's samples are missing (the problem's wording).
GAP_LOOP = ('absent from /joint_states too: not published, joint_sim skipped them, or lost on '
            'every topic')
GAP_RECORDER = 'published on /joint_states: the recorder lost the controller states'


@dataclass(frozen=True)
class Problem:
    """
    One problem of a bag.

    Attributes
    ----------
    kind
        What the summary counts it with ('gap loop', 'gap recorder', 'metrics absent', ...;
        the text itself when it stands alone).
    text
        The full sentence.
    run, start_s, end_s
        Where it is (run, seconds from its start), when it has a place.
    count
        Samples or messages it concerns.

    """

    kind: str
    text: str
    run: Optional[int] = None
    start_s: Optional[float] = None
    end_s: Optional[float] = None
    count: int = 1


def summarize(problems: List[Problem], worst: int = 3) -> List[str]:
    """
    Return one line per kind of problem (its texts when there are at most ``worst``).

    A kind with more is one line: how many, the samples they concern, and the ``worst``
    longest ranges (by ``end_s - start_s``, then the count).
    """
    groups: Dict[str, List[Problem]] = {}
    for problem in problems:
        groups.setdefault(problem.kind, []).append(problem)
    lines = []
    for kind, group in groups.items():
        if len(group) <= worst:
            lines.extend(p.text for p in group)
            continue
        total = sum(p.count for p in group)

        def size(p: Problem) -> Tuple[float, int]:
            span = (p.end_s - p.start_s) if p.start_s is not None and p.end_s is not None \
                else 0.0
            return (span, p.count)
        ranked = sorted(group, key=size, reverse=True)[:worst]
        where = []
        for p in ranked:
            if p.start_s is None:
                continue
            span = f'{p.start_s:.4f}' + (f'-{p.end_s:.4f}' if p.end_s is not None else '')
            where.append(f'run {p.run} {span} s')
        label = {'gap loop': 'gaps in the controller states, ' + GAP_LOOP,
                 'gap recorder': 'gaps in the controller states, ' + GAP_RECORDER}.get(kind, kind)
        counted = (f', {total} samples' if kind.startswith('gap') else
                   f', {total} messages' if kind.endswith(LOSS_KINDS) else '')
        lines.append(f'{label}: {len(group)} times{counted}'
                     + (f'; longest: {", ".join(where)}' if where else '')
                     + ' (all in report.json)')
    return lines


@dataclass
class BagAnalysis:
    """Everything :func:`analyze_bag` found in one bag."""

    path: Path
    label: str
    options: AnalysisOptions
    size_bytes: int = 0
    integrity: Integrity = field(default_factory=Integrity)
    counts: Dict[str, int] = field(default_factory=dict)
    undecodable: Dict[str, int] = field(default_factory=dict)
    first_stamp_s: float = math.nan
    last_stamp_s: float = math.nan
    samples: int = 0
    out_of_order: int = 0
    gaps: List[Gap] = field(default_factory=list)
    runs: List[RunInfo] = field(default_factory=list)
    coverage: List[TopicCoverage] = field(default_factory=list)
    references: List[RunReference] = field(default_factory=list)
    state_has_x3: Optional[bool] = None
    segments: List[SegmentResult] = field(default_factory=list)
    pole_check: Dict[str, Any] = field(default_factory=dict)
    config: Optional[ConfigTracker] = None
    preset_label: str = ''
    traces: Dict[str, Dict[str, np.ndarray]] = field(default_factory=dict)
    problems: List[str] = field(default_factory=list)
    problem_records: List[Problem] = field(default_factory=list)
    #: The last loss record of each reader node in the bag (its totals).
    losses: Dict[str, LossRecord] = field(default_factory=dict)
    elapsed_s: float = 0.0
    messages_read: int = 0
    model_zeros: List[complex] = field(default_factory=list)

    @property
    def complete(self) -> bool:
        """Return True when every chunk of every file was read and the files ended properly."""
        return self.integrity.complete

    @property
    def problem_summary(self) -> List[str]:
        """Return one line per kind of problem (:func:`summarize`)."""
        return summarize(self.problem_records)

    @property
    def result(self) -> Optional[ReproductionResult]:
        """Return the first step segment's ReproductionResult (None without a step)."""
        steps = [s for s in self.segments if s.kind == 'step']
        return steps[0].result if steps else None


def loop_timing(columns: Dict[str, np.ndarray]) -> Dict[str, float]:
    """
    Return a segment's loop timing from the controller's per-cycle statistics, in ms.

    ``state_age_p50_ms``/``_p99_ms``/``_max_ms`` (the age of the state each command answered),
    ``periodicity_p99_ms``/``_max_ms`` (the period kept) and ``dropped_states`` (joint states
    the controller dropped for a newer one within the segment); empty when the records carry
    no statistics (a bag of an older controller).
    """
    out: Dict[str, float] = {}
    for name, key in (('state_age_s', 'state_age'), ('periodicity_s', 'periodicity')):
        values = columns[name][np.isfinite(columns[name])] * 1e3
        if values.size:
            if key == 'state_age':
                out[f'{key}_p50_ms'] = float(np.percentile(values, 50))
            out[f'{key}_p99_ms'] = float(np.percentile(values, 99))
            out[f'{key}_max_ms'] = float(values.max())
    dropped = columns['dropped_states'][np.isfinite(columns['dropped_states'])]
    if dropped.size:
        out['dropped_states'] = float(dropped[-1] - dropped[0])
    return out


def nan_report() -> PoleReport:
    """Return a PoleReport of NaNs (no data to compute it from)."""
    nan = math.nan
    empty = np.zeros(0, dtype=complex)
    return PoleReport(poles=empty, hidden=empty,
                      dominant=DominantPair(poles=np.array([complex(nan, nan)] * 2),
                                            zeta=nan, wn_rad_s=nan, bandwidth_rad_s=nan,
                                            bandwidth_3db_rad_s=nan),
                      margin_rad_s=nan)


class _Progress:
    """Progress lines on a stream: after the first second, at most every PROGRESS_PERIOD_S."""

    def __init__(self, stream: Optional[TextIO], label: str) -> None:
        self._stream = stream
        self._label = label
        self._start = time.monotonic()
        self._last = self._start
        self.printed = False

    def update(self, offset: int, size: int, messages: int, final: bool = False) -> None:
        if self._stream is None:
            return
        now = time.monotonic()
        if not final and (now - self._start < 1.0 or now - self._last < PROGRESS_PERIOD_S):
            return
        if final and not self.printed:
            return
        self._last = now
        self.printed = True
        pct = 100.0 * offset / size if size else 100.0
        print(f'ebac_analyze: {self._label}: {pct:5.1f} % of {size / 1e6:.1f} MB, '
              f'{messages} messages, {now - self._start:.1f} s', file=self._stream, flush=True)


class BagAnalyzer:
    """The streaming stages of one bag (use :func:`analyze_bag`)."""

    def __init__(self, path: Path, options: AnalysisOptions) -> None:
        self.path = path
        self.options = options
        label = options.label or (path.stem if path.is_file() else path.name)
        self.out = BagAnalysis(path=path, label=label, options=options)
        self.config = ConfigTracker(options.preset, model_node=options.model_node)
        self.config_topics = config_topics(options.model_node)
        self.read_topics = read_topics(options.model_node)
        # The arm's names in the bag -> the names the stages know (those of the root).
        self._bag_names = {topics.in_namespace(t, options.namespace): t
                           for t in self.read_topics}
        self.out.config = self.config
        self.states = StampWindow(_CS_COLUMNS, WINDOW)
        self.runs = RunTracker()
        self.coverage = CoverageTracker()
        self.segments = SegmentTracker(options.max_segment_s, self._on_segment, self._on_open)
        self._joint_ring = np.zeros(0, dtype=np.int64)
        self._gaps_classified = 0
        self._gap_kinds: List[Tuple[str, int]] = []
        self._applied: set = set()
        self._last_run = 0
        self.check = PoleCheck()
        self._held: Tuple[List[Tuple[str, int, bytes]], Optional[Dict[str, np.ndarray]]] = \
            ([], None)
        self._last_state_ns: Optional[int] = None
        self._last_poles_ns: Optional[int] = None
        self._last_poles_run = 0
        self._log_of_last_state = 0
        budget = options.trace_budget
        pole_budget = options.pole_trace_budget
        # 'run' in each: a figure draws one line per run; the extremes of y and the gains
        # survive the response's decimation, those of zeta and omega_n the dominant pair's,
        # and the pole map keeps each place a branch passes (PlaneTrace).
        self.response = DecimatedTrace(('t', 'y', 'r', 'e', 'k_p', 'k_v', 'x3', 'run'), budget,
                                       keys=('y', 'k_p', 'k_v'))
        self.pole_trace = PlaneTrace(('t', 'e', 'poles', 'run'), pole_budget, key='poles',
                                     widths={'poles': POLE_WIDTH}, complex_names=('poles',))
        self.dominant_trace = DecimatedTrace(
            ('t', 'e', 'k_p', 'k_v', 'run') + decode.DOMINANT_NAMES, pole_budget,
            keys=('zeta', 'wn_rad_s'))

    # -- the pass ----------------------------------------------------------------------------
    def run(self) -> BagAnalysis:
        started = time.monotonic()
        files = bag_files(self.path)
        self.out.size_bytes = sum(f.stat().st_size for f in files)
        integrity = self.out.integrity
        progress = _Progress(self.options.progress, self.out.label)
        done_bytes = 0
        for file in files:
            size = file.stat().st_size
            for batch in iter_batches(file, tuple(self._bag_names), integrity):
                if self.check.stride == 1 and integrity.expected_counts is not None:
                    self._set_stride(integrity.expected_counts)
                self._batch(self._in_root_names(batch.messages), batch.publish_ns)
                progress.update(done_bytes + batch.offset, self.out.size_bytes,
                                self.out.messages_read)
            done_bytes += size
        self._release(*self._held)
        self._held = ([], None)
        self.segments.finish()
        progress.update(self.out.size_bytes, self.out.size_bytes, self.out.messages_read,
                        final=True)
        self._finish()
        self.out.elapsed_s = time.monotonic() - started
        return self.out

    def _in_root_names(self, messages: List[Tuple[str, int, bytes]]
                       ) -> List[Tuple[str, int, bytes]]:
        """Return ``messages`` with the arm's topic names as the root's (no-op at the root)."""
        if not self.options.namespace.strip('/'):
            return messages
        names = self._bag_names
        return [(names[topic], *rest) for topic, *rest in messages]

    def _set_stride(self, expected: Dict[str, int]) -> None:
        limit = int(self.options.pole_check_max)
        total = expected.get(topics.in_namespace(TOPICS['poles'], self.options.namespace), 0)
        if limit > 0 and total > limit:
            self.check.stride = int(math.ceil(total / limit))

    def _batch(self, messages: List[Tuple[str, int, bytes]],
               publish_ns: Optional[List[int]] = None) -> None:
        """
        Take one chunk: its configurations first, then the data of the chunk before.

        A configuration is published before the first sample it applies to, but over another
        topic: holding the data back by one chunk lets a configuration that reached the
        recorder a little late still split the samples at its stamp.
        """
        self.out.messages_read += len(messages)
        data = []
        configs = []
        for index, message in enumerate(messages):
            topic = message[0]
            self.out.counts[topic] = self.out.counts.get(topic, 0) + 1
            if topic == topics.DIAGNOSTICS:
                self.coverage.diagnostic(message[2])
            elif topic in self.config_topics:
                configs.append(message)
                if self.config_topics[topic] == self.config.model_node:
                    self._reset_marker(message, publish_ns[index] if publish_ns else None)
            elif topic in LOSS_TOPICS:
                self._on_losses(topic, message[2])
            else:
                data.append(message)
        if self.segments.period_ns is None:
            self._period_from_records(configs)
        # the runs of this chunk first: a configuration belongs to the run it was recorded in
        states = self._decode_states([m for m in data if m[0] == TOPICS['state']])
        for _topic, log_ns, raw in configs:
            self.config.on_message(raw, self._last_state_ns, self.runs.run_at_log(log_ns),
                                   self._last_run)
        self._release(*self._held)
        self._held = (data, states)

    def _period_from_records(self, configs: List[Tuple[str, int, bytes]]) -> None:
        """
        Take the sample period from the model node's record, where one states it.

        The median step of the first states is the period only where few are missing: a
        recorder that lost every other state would make it two periods.
        """
        for topic, _log_ns, raw in configs:
            if self.config_topics[topic] != self.config.model_node:
                continue
            try:
                period_s = model_period_s(parse_config(raw).parameters)
            except (ValueError, TypeError):
                continue
            if period_s:
                self.segments.period_ns = int(round(period_s * 1e9))
                return

    def _reset_marker(self, message: Tuple[str, int, bytes],
                      publish_ns: Optional[int] = None) -> None:
        """Take joint_sim's config after a reset (a later sequence with stamp_ns 0)."""
        try:
            record = parse_config(message[2])
        except (ValueError, TypeError):
            return
        known = [c.sequence for c in self.config.configs.get(MODEL_NODE, [])]
        if record.stamp_ns == 0 and record.sequence > 0 and record.sequence not in known:
            if self.runs.runs:
                self.coverage.marker(message[1], publish_ns, record.reset_clock_ns)
            self.runs.marker(message[1], publish_ns, record.reset_clock_ns)

    def _decode_states(self, items: List[Tuple[str, int, bytes]]
                       ) -> Optional[Dict[str, np.ndarray]]:
        """Decode a chunk's controller states and assign their runs (stream order)."""
        if not items:
            return None
        stamp, values, ok = decode.named_columns([d for _, _, d in items],
                                                 decode.STATE_NAMES_WITH_STATS)
        self._undecodable(TOPICS['state'], int((~ok).sum()))
        log_ns = np.array([t for _, t, _ in items], dtype=np.int64)[ok]
        stamp, values = stamp[ok], values[ok]
        if self.segments.period_ns is None and len(stamp) > 1:
            diffs = np.diff(stamp)
            diffs = diffs[diffs > 0]
            if len(diffs):
                self.segments.period_ns = int(np.median(diffs[:1000]))
        runs, keep = self.runs.assign(stamp, log_ns, self.segments.period_ns or 0)
        return {'stamp': stamp[keep], 'values': values[keep], 'log': log_ns[keep],
                'runs': runs[keep]}

    def _release(self, messages: List[Tuple[str, int, bytes]],
                 states: Optional[Dict[str, np.ndarray]]) -> None:
        if not messages:
            return
        by_topic: Dict[str, List[Tuple[int, bytes]]] = {}
        for topic, log_ns, data in messages:
            by_topic.setdefault(topic, []).append((log_ns, data))
        if TOPICS['joint'] in by_topic:
            self._joint_states(by_topic[TOPICS['joint']])
        if states is not None:
            self._controller_states(states)
        if TOPICS['poles'] in by_topic:
            self._poles(by_topic[TOPICS['poles']])
        if TOPICS['dominant'] in by_topic:
            self._dominant(by_topic[TOPICS['dominant']])

    def _joint_states(self, items: List[Tuple[int, bytes]]) -> None:
        """Keep the stamps of /joint_states (header only) to classify the state gaps."""
        stamps = np.zeros(len(items), dtype=np.int64)
        for i, (_log, data) in enumerate(items):
            if len(data) >= 12:
                sec = int.from_bytes(data[4:8], 'little', signed=True)
                nsec = int.from_bytes(data[8:12], 'little')
                stamps[i] = sec * 1_000_000_000 + nsec
        self.coverage.joint_states(stamps, np.array([log for log, _ in items], dtype=np.int64),
                                   self.segments.period_ns or 0)
        self._joint_ring = np.concatenate([self._joint_ring, stamps])[-JOINT_RING:]

    def _classify_gaps(self) -> None:
        """Tell the new gaps of the controller states apart: skipped by the loop or lost."""
        gaps = self.segments.gaps
        ring = self._joint_ring
        period = self.segments.period_ns or 1
        for a, b in gaps[self._gaps_classified:]:
            missing = max(int(round((b - a) / period)) - 1, 1)
            present = 0
            if len(ring):
                at = np.nonzero(ring <= a)[0]
                tail = ring[int(at[-1]) + 1:] if len(at) else ring
                present = int(((tail > a) & (tail < b)).sum())
            self._gap_kinds.append(('recorder' if present else 'loop', missing))
        self._gaps_classified = len(gaps)

    def _on_losses(self, topic: str, raw: bytes) -> None:
        """Keep each reader's newest loss record (the counts are totals)."""
        try:
            record = parse_losses(cdr.unpack_string(raw))
        except (ValueError, EbacError):
            self._undecodable(topic, 1)
            return
        last = self.out.losses.get(record.node)
        if last is None or record.sequence >= last.sequence:
            self.out.losses[record.node] = record

    def _undecodable(self, topic: str, n: int) -> None:
        if n:
            self.out.undecodable[topic] = self.out.undecodable.get(topic, 0) + int(n)

    # -- controller states -------------------------------------------------------------------
    def _controller_states(self, states: Dict[str, np.ndarray]) -> None:
        stamp, values, log_ns, runs = (states['stamp'], states['values'], states['log'],
                                       states['runs'])
        if len(stamp) == 0:
            return
        has_x3 = bool(np.isfinite(values[:, 7]).any() or np.isfinite(values[:, 8]).any())
        if self.out.state_has_x3 is None or not has_x3:
            self.out.state_has_x3 = has_x3
        self._last_state_ns = int(stamp[-1])
        self._last_run = int(runs[-1])
        self._log_of_last_state = int(log_ns[-1])
        col = {name: values[:, j] for j, name in enumerate(decode.STATE_NAMES_WITH_STATS)}
        # seconds from the run's start, from integer ns (wall-clock stamps as float lose 0.2 us)
        t = (stamp - self._origins(runs)) * 1e-9
        if math.isnan(self.out.first_stamp_s):
            self.out.first_stamp_s = float(stamp[0] * 1e-9)
        self.out.last_stamp_s = float(stamp[-1] * 1e-9)
        self.out.samples += len(t)
        self.coverage.add(TOPICS['state'], runs, stamp)
        col['run'] = runs.astype(float)
        self.states.extend(stamp, np.column_stack([col[n] for n in _CS_COLUMNS]), log_ns)
        columns = {'t': t, 'y': col['y'], 'r': col['r'], 'e': col['e'], 'k_p': col['k_p'],
                   'k_v': col['k_v'], 'x3': col['x3'], 'x4': col['x4'],
                   'state_age_s': col['state_age_s'], 'periodicity_s': col['periodicity_s'],
                   'dropped_states': col['dropped_states']}
        self._seg_log = log_ns
        self.segments.add(stamp, columns, self._change_rows(stamp, runs), runs)
        self._classify_gaps()
        self.response.extend({'t': t, 'y': col['y'], 'r': col['r'],
                              'e': col['e'], 'k_p': col['k_p'], 'k_v': col['k_v'],
                              'x3': col['x3'], 'run': col['run']})

    def _origins(self, runs: np.ndarray) -> np.ndarray:
        """Return the stamp of time 0 of each row's run (ns)."""
        origins = np.array([r.origin_ns for r in self.runs.runs], dtype=np.int64)
        return origins[runs]

    def _change_rows(self, stamp: np.ndarray, runs: np.ndarray) -> List[int]:
        """
        Return the rows at which an accepted controller change starts, each once.

        A change applies from the first sample of its own run at or after its stamp (that
        sample can lie after a gap).
        """
        rows = []
        for c in self.config.changes:
            key = (c.run, c.sequence)
            if c.node != CONTROLLER_NODE or c.stamp_ns is None or key in self._applied:
                continue
            mine = np.nonzero((runs == c.run) & (stamp >= c.stamp_ns))[0]
            if len(mine):
                self._applied.add(key)
                rows.append(int(mine[0]))
        return rows

    # -- monitor ----------------------------------------------------------------------------
    def _poles(self, items: List[Tuple[int, bytes]]) -> None:
        stamp, poles, count, ok = decode.poles([d for _, d in items], POLE_WIDTH)
        self._undecodable(TOPICS['poles'], int((~ok).sum()))
        stamp, poles, count = stamp[ok], poles[ok], count[ok]
        log_ns = np.array([t for t, _ in items], dtype=np.int64)[ok]
        # the state of the message's own run: the last one of its stamp logged before it
        found, state = self.states.lookup(stamp, log_ns)
        model = self.config.model()
        pole_runs = self._runs_of(found, state)
        self.coverage.add(TOPICS['poles'], pole_runs, stamp)
        for i in range(len(stamp)):
            s = int(stamp[i])
            run = int(state[i, 6]) if found[i] else self._last_run
            pole_model = self.config.pole_model(s, run)
            again = (self._last_poles_ns is not None and run == self._last_poles_run
                     and s <= self._last_poles_ns)
            if not again:
                self._last_poles_ns, self._last_poles_run = s, run
            recorded = poles[i]
            if count[i] > POLE_WIDTH:
                recorded = np.full(POLE_WIDTH + 1, np.nan, dtype=complex)  # cannot match
            if model is None or pole_model is None:
                self.check.seen += 1
                self.check.unpaired += 1
                continue
            self.check.poles(s, recorded, state[i, :6] if found[i] else None, model, pole_model,
                             reevaluation=again,
                             controller=self.config.controller(s, run) if again else None,
                             run=run)
        self.pole_trace.extend({'t': self._relative_s(stamp, found, state), 'e': state[:, 0],
                                'poles': poles, 'run': pole_runs.astype(float)})

    def _runs_of(self, found: np.ndarray, state: np.ndarray) -> np.ndarray:
        """Return the run of each monitor message: its paired state's, else the last one."""
        return np.where(found, np.nan_to_num(state[:, 6]), self._last_run).astype(np.int64)

    def _relative_s(self, stamp: np.ndarray, found: np.ndarray, state: np.ndarray
                    ) -> np.ndarray:
        """Return seconds from the run's start of monitor stamps (their paired state's run)."""
        runs = np.where(found, np.nan_to_num(state[:, 6]), self._last_run).astype(np.int64)
        if not self.runs.runs:
            return stamp * 1e-9
        runs = np.clip(runs, 0, len(self.runs.runs) - 1)
        return (stamp - self._origins(runs)) * 1e-9

    def _dominant(self, items: List[Tuple[int, bytes]]) -> None:
        stamp, values, ok = decode.named_columns([d for _, d in items], decode.DOMINANT_NAMES)
        self._undecodable(TOPICS['dominant'], int((~ok).sum()))
        stamp, values = stamp[ok], values[ok]
        log_ns = np.array([t for t, _ in items], dtype=np.int64)[ok]
        found, state = self.states.lookup(stamp, log_ns)
        dominant_runs = self._runs_of(found, state)
        self.coverage.add(TOPICS['dominant'], dominant_runs, stamp)
        for i in range(len(stamp)):
            self.check.dominant(int(stamp[i]), values[i],
                                int(state[i, 6]) if found[i] else self._last_run)
        columns = {'t': self._relative_s(stamp, found, state), 'e': state[:, 0],
                   'k_p': state[:, 1], 'k_v': state[:, 2], 'run': dominant_runs.astype(float)}
        columns.update({n: values[:, j] for j, n in enumerate(decode.DOMINANT_NAMES)})
        self.dominant_trace.extend(columns)

    # -- segments ---------------------------------------------------------------------------
    def _on_open(self, start_ns: int, run: int) -> Dict[str, object]:
        return {'sequence': self.config.sequence(CONTROLLER_NODE, start_ns, run),
                'controller': self.config.controller_summary(start_ns, run)}

    def _on_segment(self, seg: SegmentData) -> None:
        c = seg.columns
        t, y = c['t'], c['y']
        t0 = float(t[0])
        missing: List[str] = []
        metrics = step_metrics(t, y, step_time_s=t0, initial_value=seg.initial_value,
                               reference=float(c['r'][0]), band=self.options.band)
        whole = seg.start_known
        if seg.end == 'end':
            # the end of the data is the end of the run only when nothing after it was lost
            whole = seg.start_known and self._tail_intact()
            if not whole and seg.start_known:
                missing.append('the data ends where the bag is damaged or cut off')
        if not seg.start_known:
            missing.append('its step lies in missing data')
        origin_ns = self._run_origin_ns(seg.run)
        gaps_s = [((a - origin_ns) * 1e-9, (b - origin_ns) * 1e-9) for a, b in seg.gaps]
        bounds = metric_bounds(t, y, c['x4'], gaps_s, metrics.initial_value,
                               metrics.final_value, self.options.band)
        wide = too_wide(bounds, metrics.rise_time_s) if seg.kind == 'step' else []
        for name in wide:
            missing.append(f'a gap at the {name} crossing is longer than '
                           f'{MAX_GAP_FRACTION:g} of the rise time')
        settled = (math.isfinite(metrics.settling_time_s)
                   and float(t[-1]) - t0 - metrics.settling_time_s >= self.options.min_hold_s
                   - 1e-12)
        if whole and not settled and seg.kind == 'step':
            missing.append(f'the output is not in the band for {self.options.min_hold_s:g} s '
                           'before the segment ends')
        nan = math.nan
        if seg.kind != 'step':
            metrics = StepMetrics(metrics.step_time_s, metrics.initial_value,
                                  metrics.final_value if whole else nan, metrics.reference,
                                  nan, nan, nan, nan, nan,
                                  metrics.steady_state_error if whole else nan,
                                  metrics.settling_band)
        elif not (whole and settled):
            metrics = StepMetrics(metrics.step_time_s, metrics.initial_value, nan,
                                  metrics.reference, nan, nan, nan, nan, nan, nan,
                                  metrics.settling_band)
        elif wide:
            metrics = replace(
                metrics,
                rise_time_s=nan if 'rise' in wide else metrics.rise_time_s,
                settling_time_s=nan if 'settling' in wide else metrics.settling_time_s,
                overshoot_pct=nan if 'peak' in wide else metrics.overshoot_pct,
                peak_value=nan if 'peak' in wide else metrics.peak_value,
                peak_time_s=nan if 'peak' in wide else metrics.peak_time_s)
        if not seg.start_known:
            metrics = StepMetrics(nan, nan, metrics.final_value, metrics.reference,
                                  *([nan] * 6), metrics.settling_band)
        model = self.config.model()
        reports: List[Optional[PoleReport]] = []
        times: List[Optional[float]] = []
        # The state nearest each pole time: within half a period, or (a real-time loop's
        # stamps are not on a grid, a lossy one has gaps) within POLE_TIME_FRACTION of the
        # rise time; pole_times_after_step_s says which state's time it was.
        tol_s = 0.5 * (self.segments.period_ns or 0) * 1e-9
        if math.isfinite(metrics.rise_time_s):
            tol_s = max(tol_s, POLE_TIME_FRACTION * metrics.rise_time_s)
        for offset_s in POLE_TIMES_S:
            i = int(np.argmin(np.abs(t - (t0 + offset_s))))
            if not seg.start_known or abs(float(t[i]) - (t0 + offset_s)) > tol_s + 1e-12:
                reports.append(None)
                times.append(None)
                if seg.start_known:
                    missing.append(f'no sample at t = {offset_s:g} s after the start')
                continue
            times.append(float(t[i] - t0))
            k_p, k_v, x3 = float(c['k_p'][i]), float(c['k_v'][i]), float(c['x3'][i])
            report = None
            if model is not None and all(math.isfinite(v) for v in (k_p, k_v, x3)):
                try:
                    report = analyze_poles(model, k_p, k_v, x3, 'realizable')
                except (EbacError, ArithmeticError, ValueError, RuntimeError):
                    report = None
            reports.append(report)
        result = build_result('sampled', '', [0.0, 1.0], [0.0, 1.0],
                              reports[0] or nan_report(), reports[1] or nan_report())
        result = ReproductionResult(
            mode='sampled', preset='', rise_time_s=metrics.rise_time_s,
            settling_time_s=metrics.settling_time_s, overshoot_pct=metrics.overshoot_pct,
            final_output=metrics.final_value, poles_t0=result.poles_t0,
            poles_t05=result.poles_t05, dominant_t0=result.dominant_t0,
            dominant_t05=result.dominant_t05, margin_t0_rad_s=result.margin_t0_rad_s,
            margin_t05_rad_s=result.margin_t05_rad_s)
        ctx = seg.context
        start_state: Dict[str, float] = {}
        if seg.start_known:
            start_state = {n: float(c[n][0]) for n in ('e', 'r', 'y', 'x3', 'x4', 'k_p', 'k_v')}
            start_state['stamp_ns'] = float(origin_ns + int(round(t0 * 1e9)))
        self.out.segments.append(SegmentResult(
            index=seg.index, kind=seg.kind, metrics=metrics, samples=seg.samples,
            duration_s=float(t[-1] - t0), end=seg.end, whole=whole,
            report_times_s=times, result=result,
            controller=ctx.get('controller'),  # type: ignore[arg-type]
            sequence=ctx.get('sequence'),  # type: ignore[arg-type]
            last_log_ns=self._log_of_last_state, missing=missing, run=seg.run,
            bounds=bounds, gaps=gaps_s, timing=loop_timing(c), start_state=start_state))

    def _run_origin_ns(self, run: int) -> int:
        runs = self.runs.runs
        return runs[run].origin_ns if 0 <= run < len(runs) else 0

    def _tail_intact(self) -> bool:
        integrity = self.out.integrity
        if not all(integrity.ended.get(f, False) for f in integrity.files):
            return False
        return all(d.log_end_ns is not None and d.log_end_ns < self._log_of_last_state
                   for d in integrity.damage)

    # -- end --------------------------------------------------------------------------------
    def _finish(self) -> None:
        out = self.out
        config = self.config
        add = self._problem
        integrity = out.integrity
        out.pole_check = self.check.summary()
        out.preset_label = config.preset_name()
        out.runs = list(self.runs.runs)
        out.out_of_order = self.runs.out_of_order
        self._classify_gaps()
        for (a, b), run, (kind, missing) in zip(self.segments.gaps, self.segments.gap_runs,
                                                self._gap_kinds):
            origin = self._run_origin_ns(run)
            out.gaps.append(Gap(run, (a - origin) * 1e-9, (b - origin) * 1e-9, missing, kind))
        for seg in out.segments:
            seg.result = _with_preset(seg.result, out.preset_label)
        model = config.model()
        if model is not None and model.drive is not None:
            out.model_zeros = [complex(z) for z in model.drive.zeros]
        out.references = run_references(out, self.options.band)
        out.traces = {'response': self.response.arrays(), 'poles': self.pole_trace.arrays(),
                      'dominant': self.dominant_trace.arrays()}
        for damage in integrity.damage:
            where = ''
            if damage.log_start_ns is not None:
                where = (f', log time {damage.log_start_ns * 1e-9:.3f} .. '
                         f'{damage.log_end_ns * 1e-9:.3f} s' if damage.log_end_ns is not None
                         else '')
            names = f', topics {", ".join(damage.topics)}' if damage.topics else ''
            add(f'damaged bag: {Path(damage.file).name} at byte {damage.offset}: '
                f'{damage.kind} ({damage.detail}){where}{names}', kind='damaged bag')
        for file in integrity.unfinished:
            if integrity.ended.get(file, False):
                add(f'{Path(file).name}: the summary or footer is cut off or '
                    'damaged (the data section was read whole); ros2 bag and the '
                    'mcap tools may refuse the file: ebac_recover_bag rewrites it')
        expected = integrity.expected_counts
        if expected is not None:
            for topic in self.read_topics:
                lost = expected.get(topic, 0) - out.counts.get(topic, 0)
                if lost > 0:
                    add(f'{topic}: {lost} of {expected[topic]} messages missing')
        for gap in out.gaps:
            why = (GAP_LOOP if gap.kind == 'loop' else GAP_RECORDER)
            add(f'{TOPICS["state"]}: {gap.missing} sample(s) missing in run {gap.run} between '
                f'{gap.start_s:.6f} s and {gap.end_s:.6f} s ({why})', kind=f'gap {gap.kind}',
                run=gap.run, start_s=gap.start_s, end_s=gap.end_s, count=gap.missing)
        if not all(integrity.ended.get(f, False) for f in integrity.files) and out.samples:
            last = out.runs[-1] if out.runs else None
            when = (f'{last.relative_s(last.last_stamp_ns):.6f} s of run {last.index}'
                    if last is not None else f'{out.last_stamp_s:.6f} s')
            add(f'{TOPICS["state"]}: the bag is cut off: nothing after sample time {when} '
                'is known')

        def named(node: str) -> str:
            return config.model_node if node == MODEL_NODE else node

        for node in NODES:
            source = config.source(node)
            if source == MISSING:
                need = {MODEL_NODE: 'the model (poles, pole check)',
                        CONTROLLER_NODE: 'the gains per segment',
                        MONITOR_NODE: 'the pole model of the monitor (pole check)'}[node]
                add(f'no /{named(node)}/config in the bag: {need} not known; no preset is '
                    'assumed (name one with --preset'
                    + (', or the node that describes the model with --model-node)'
                       if node == MODEL_NODE else ')'))
            elif source == FROM_PRESET:
                add(f'no /{named(node)}/config in the bag: its configuration is taken from '
                    f'preset {config.preset!r} (the --preset choice)')
        if config.source(MODEL_NODE) != MISSING and model is None:
            add(f'the {config.model_node} configuration does not give a valid model')
        for change in config.late:
            at = self._run_origin_ns(change.run)
            add(f'/{change.node}/config sequence {change.sequence} (from sample time '
                f'{(change.stamp_ns - at) * 1e-9:.6f} s of run {change.run}) came after later '
                'samples; the segments were not split there', kind='late config')
        if config.invalid:
            add(f'{config.invalid} config message(s) could not be parsed')
        if out.samples == 0:
            add(f'no controller states ({TOPICS["state"]}) in the bag')
        elif not out.segments:
            add('no step of the reference r found')
        if out.state_has_x3 is False:
            add(f'{TOPICS["state"]} has no x3/x4 (a bag recorded before the 9-field '
                'state): the poles and the pole check are not computed')
        if out.out_of_order:
            add(f'{out.out_of_order} controller state(s) out of stamp order '
                '(dropped)')
        for topic, n in out.undecodable.items():
            add(f'{n} message(s) on {topic} could not be decoded')
        for seg in out.segments:
            for reason in seg.missing:
                start = seg.metrics.step_time_s
                at = f'at {start:.6g} s' if math.isfinite(start) else 'start unknown'
                add(f'segment {seg.index} ({seg.kind} {at} in run {seg.run}): metrics absent: '
                    f'{reason}', kind='metrics absent', run=seg.run,
                    start_s=start if math.isfinite(start) else None)
        self._coverage()
        for node in sorted(out.losses):
            record = out.losses[node]
            # one problem per nonzero count; the summary adds up each node's per kind
            for line, (kind, count) in zip(loss_problems(record), loss_counts(record)):
                add(line, kind=f'{node} {kind}', count=count)
        pc = out.pole_check
        if pc['mismatches']:
            add(f'{pc["mismatches"]} monitor pole message(s) differ from the '
                f'recomputed poles by more than {pc["tolerance"]:g}')

    def _coverage(self) -> None:
        """Judge each topic's coverage of each run and the nodes' counters (coverage.py)."""
        out = self.out
        monitor = self.config.values(MONITOR_NODE)
        monitor_period_ns = None
        try:
            if monitor is not None:
                monitor_period_ns = int(round(float(monitor['period_s']) * 1e9))
        except (KeyError, TypeError, ValueError):
            monitor_period_ns = None
        has_monitor = bool(self.config.configs.get(MONITOR_NODE)) or any(
            out.counts.get(t, 0) for t in (TOPICS['poles'], TOPICS['dominant']))
        period_ns = self.segments.period_ns or self.config.period_ns()
        out.coverage = self.coverage.table(out.runs, period_ns, monitor_period_ns, has_monitor)
        for text, run in self.coverage.problems(out.coverage, out.runs, out.counts):
            self._problem(text, kind='coverage', run=run)

    def _problem(self, text: str, kind: Optional[str] = None, run: Optional[int] = None,
                 start_s: Optional[float] = None, end_s: Optional[float] = None,
                 count: int = 1) -> None:
        """List a problem (``kind`` groups the ones the summary counts together)."""
        self.out.problems.append(text)
        self.out.problem_records.append(Problem(kind or text, text, run, start_s, end_s,
                                                count))


def _with_preset(result: ReproductionResult, preset: str) -> ReproductionResult:
    from dataclasses import replace
    return replace(result, preset=preset)


def analyze_bag(path: Any, options: AnalysisOptions = AnalysisOptions()) -> BagAnalysis:
    """
    Analyze one bag (an ``.mcap`` file or a rosbag2 directory) in one streaming pass.

    Raises
    ------
    EbacValueError
        When the path is not an MCAP bag (missing, sqlite3, file-compressed, bad magic).

    """
    return BagAnalyzer(Path(path), options).run()
