"""
One pass over one bag: segments and their metrics, the pole check, parameters, figure traces.

:func:`analyze_bag` streams the bag chunk by chunk (:func:`ebac_ros.bag.iter_batches`) and keeps
only bounded state (see :mod:`ebac_ros.tools.analysis`), so a 10-minute bag needs the memory of
a 1-minute one. Every number comes from the core: :func:`~ebac_ros.core.step_metrics` per
segment, :func:`~ebac_ros.core.analyze_poles` for the poles, :func:`build_result` for the
reproduction keys, so a bag of a lockstep run of the paper preset gives the numbers of
``ebac_reproduce --mode sampled``.
"""

from dataclasses import dataclass, field, replace
import math
from pathlib import Path
import time
from typing import Any, Dict, List, Optional, TextIO

from ebac_ros.bag import decode_parameter_event, iter_batches, read_parameter_snapshots
from ebac_ros.bag.reader import summary as bag_summary
from ebac_ros.core import analyze_poles, DominantPair, PoleReport, step_metrics, StepMetrics
from ebac_ros.core.errors import EbacError, EbacValueError
from ebac_ros.tools.analysis import decode
from ebac_ros.tools.analysis.checks import PoleCheck
from ebac_ros.tools.analysis.parameters import ParameterChange, ParameterTracker
from ebac_ros.tools.analysis.segments import SegmentData, SegmentTracker
from ebac_ros.tools.analysis.traces import DecimatedTrace
from ebac_ros.tools.analysis.windows import PendingRows, StampWindow
from ebac_ros.tools.report import build_result, index_at, ReproductionResult
import numpy as np

TOPICS = {
    'joint': '/joint_states',
    'state': '/ebac_controller/state',
    'poles': '/dpm_monitor/poles',
    'dominant': '/dpm_monitor/dominant',
    'events': '/parameter_events',
}
#: Poles kept per monitor message (the paper's loop has 4 after the hidden pair is removed).
POLE_WIDTH = 12
#: Samples kept for pairing by stamp.
WINDOW = 16384
#: Minimum time between two progress lines (s), and the run time before the first.
PROGRESS_PERIOD_S = 0.5
#: Times after each step at which the poles are recomputed (the reproduction's t0, t05).
POLE_TIMES_S = (0.0, 0.5)
_CS_COLUMNS = ('e', 'k_p', 'k_v', 'r', 'x3', 'x4')
#: Default number of monitor messages recomputed per bag (a 100 Hz monitor: 10 s of them).
DEFAULT_POLE_CHECK_MAX = 1000


@dataclass(frozen=True)
class AnalysisOptions:
    """
    Settings of one analysis.

    Attributes
    ----------
    preset
        Preset for the parameters the bag does not hold.
    band
        Settling band (0.02: 2 %).
    max_segment_s
        Longest step segment kept (s).
    pole_check_max
        Most monitor messages to recompute, spread evenly over the bag (every k-th message,
        k from the bag's message count; re-evaluations always); 0 checks every one. Each
        check is one analyze_poles call (about 0.4 ms), the bulk of the time of a long bag.
    trace_budget, pole_trace_budget
        Points kept for the figures (response and gains; poles and dominant pair).
    progress
        Where to print progress (None: nowhere).
    label
        Name of the bag in tables (default: the file's stem).

    """

    preset: str = 'paper'
    band: float = 0.02
    max_segment_s: float = 10.0
    pole_check_max: int = DEFAULT_POLE_CHECK_MAX
    trace_budget: int = 4000
    pole_trace_budget: int = 2000
    progress: Optional[TextIO] = None
    label: Optional[str] = None


@dataclass
class SegmentResult:
    """
    One step segment: metrics, recomputed poles and the reproduction keys.

    Attributes
    ----------
    index, metrics, samples, duration_s, truncated
        Segment number, step metrics, samples kept, time from the step to the last sample,
        whether it was cut at max_segment_s.
    reports
        PoleReports at the POLE_TIMES_S after the step (None: state missing), with the sample
        times actually used.
    result
        The ReproductionResult of the segment (build_result).
    controller, version
        The controller's gain parameters and the parameter version when the step happened.
    changes_inside
        Parameter changes that fell inside the segment.

    """

    index: int
    metrics: StepMetrics
    samples: int
    duration_s: float
    truncated: bool
    reports: List[Optional[PoleReport]]
    report_times_s: List[float]
    result: ReproductionResult
    controller: Dict[str, Any]
    version: int
    changes_inside: List[ParameterChange] = field(default_factory=list)


@dataclass
class BagAnalysis:
    """Everything :func:`analyze_bag` found in one bag."""

    path: Path
    label: str
    options: AnalysisOptions
    size_bytes: int = 0
    complete: bool = True
    counts: Dict[str, int] = field(default_factory=dict)
    all_counts: Dict[str, int] = field(default_factory=dict)
    undecodable: Dict[str, int] = field(default_factory=dict)
    first_stamp_s: float = math.nan
    last_stamp_s: float = math.nan
    samples: int = 0
    out_of_order: int = 0
    unpaired_states: int = 0
    segments: List[SegmentResult] = field(default_factory=list)
    pole_check: Dict[str, Any] = field(default_factory=dict)
    parameters: Optional[ParameterTracker] = None
    preset_label: str = ''
    traces: Dict[str, Dict[str, np.ndarray]] = field(default_factory=dict)
    warnings: List[str] = field(default_factory=list)
    elapsed_s: float = 0.0
    messages_read: int = 0
    model_zeros: List[complex] = field(default_factory=list)

    @property
    def result(self) -> Optional[ReproductionResult]:
        """Return the first segment's ReproductionResult (None without a step)."""
        return self.segments[0].result if self.segments else None


def nan_report() -> PoleReport:
    """Return a PoleReport of NaNs (the state at that time was not recorded)."""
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
        self.params = ParameterTracker(options.preset)
        self.out.parameters = self.params
        self.joint = StampWindow(('x1', 'x2', 'x3', 'x4'), WINDOW)
        self.states = StampWindow(_CS_COLUMNS, WINDOW)
        self.pending_states = PendingRows({n: float for n in decode.STATE_NAMES}, WINDOW)
        self.pending_poles = PendingRows({'poles': complex, 'count': np.int64}, WINDOW)
        self.pending_dominant = PendingRows({n: float for n in decode.DOMINANT_NAMES}, WINDOW)
        self.segments = SegmentTracker(options.max_segment_s, self._on_segment, self._on_open)
        self.check = PoleCheck()
        self._last_state_ns: Optional[int] = None
        self._last_poles_ns: Optional[int] = None
        self._has_joint = True
        budget = options.trace_budget
        pole_budget = options.pole_trace_budget
        self.response = DecimatedTrace(('t', 'y', 'r', 'e', 'k_p', 'k_v', 'x3'), budget)
        self.pole_trace = DecimatedTrace(('t', 'e', 'poles'), pole_budget,
                                         widths={'poles': POLE_WIDTH}, complex_names=('poles',))
        self.dominant_trace = DecimatedTrace(
            ('t', 'e', 'k_p', 'k_v') + decode.DOMINANT_NAMES, pole_budget)

    # -- the pass ----------------------------------------------------------------------------
    def run(self) -> BagAnalysis:
        started = time.monotonic()
        files = _mcap_files(self.path)
        self.out.size_bytes = sum(f.stat().st_size for f in files)
        self._read_summaries(files)
        self._read_snapshots(files)
        progress = _Progress(self.options.progress, self.out.label)
        done_bytes = 0
        for file in files:
            size = file.stat().st_size
            for batch in iter_batches(file, TOPICS.values()):
                self._batch(batch.messages)
                progress.update(done_bytes + batch.offset, self.out.size_bytes,
                                self.out.messages_read)
            done_bytes += size
        self._flush()
        progress.update(self.out.size_bytes, self.out.size_bytes, self.out.messages_read,
                        final=True)
        self._finish()
        self.out.elapsed_s = time.monotonic() - started
        return self.out

    def _read_summaries(self, files: List[Path]) -> None:
        total_poles = 0
        known = True
        for file in files:
            info = bag_summary(file)
            if info is None or info.statistics is None:
                self.out.complete = False
                known = False
                continue
            counts = info.statistics.channel_message_counts
            for cid, channel in info.channels.items():
                n = int(counts.get(cid, 0))
                self.out.all_counts[channel.topic] = self.out.all_counts.get(channel.topic, 0) + n
            total_poles += sum(int(counts.get(cid, 0)) for cid, c in info.channels.items()
                               if c.topic == TOPICS['poles'])
        if not self.out.complete:
            self.out.warnings.append('the bag has no summary (recorder killed?): read its '
                                     'complete chunks')
        if known:
            self._has_joint = self.out.all_counts.get(TOPICS['joint'], 0) > 0
        limit = int(self.options.pole_check_max)
        if limit > 0 and known and total_poles > limit:
            self.check.stride = int(math.ceil(total_poles / limit))

    def _read_snapshots(self, files: List[Path]) -> None:
        """Take the recorder's parameter snapshots (metadata records) as the start values."""
        for file in files:
            try:
                snapshots = read_parameter_snapshots(file)
            except (OSError, EbacValueError) as err:
                self.out.warnings.append(f'cannot read the parameter snapshots of {file}: {err}')
                continue
            for node, (stamp_ns, values) in snapshots.items():
                self.params.add_snapshot(node, stamp_ns, values)

    def _batch(self, messages: List[Any]) -> None:
        """Process one chunk: the data between parameter events, then each event, in order."""
        self.out.messages_read += len(messages)
        start = 0
        for i, (topic, log_ns, data) in enumerate(messages):
            if topic == TOPICS['events']:
                self._data(messages[start:i])
                self.out.counts[topic] = self.out.counts.get(topic, 0) + 1
                try:
                    self.params.on_event(log_ns, decode_parameter_event(data))
                except Exception:  # rosbags raises its own errors on a malformed message
                    self._undecodable(topic, 1)
                start = i + 1
        self._data(messages[start:])

    def _data(self, messages: List[Any]) -> None:
        if not messages:
            return
        by_topic: Dict[str, List[Any]] = {}
        for topic, log_ns, data in messages:
            by_topic.setdefault(topic, []).append((log_ns, data))
        for topic, items in by_topic.items():
            self.out.counts[topic] = self.out.counts.get(topic, 0) + len(items)
        if TOPICS['joint'] in by_topic:
            self._joint_states(by_topic[TOPICS['joint']])
        if TOPICS['state'] in by_topic:
            self._controller_states(by_topic[TOPICS['state']])
        self._release_states(everything=False)
        if TOPICS['poles'] in by_topic:
            self._queue_poles(by_topic[TOPICS['poles']])
        if TOPICS['dominant'] in by_topic:
            self._queue_dominant(by_topic[TOPICS['dominant']])
        self._release_monitor(everything=False)

    def _undecodable(self, topic: str, n: int) -> None:
        if n:
            self.out.undecodable[topic] = self.out.undecodable.get(topic, 0) + int(n)

    # -- joint and controller states ---------------------------------------------------------
    def _joint_states(self, items: List[Any]) -> None:
        stamp, x, ok = decode.joint_states([d for _, d in items])
        self._undecodable(TOPICS['joint'], int((~ok).sum()))
        self.joint.extend(stamp[ok], x[ok])

    def _controller_states(self, items: List[Any]) -> None:
        stamp, values, ok = decode.named_columns([d for _, d in items], decode.STATE_NAMES)
        self._undecodable(TOPICS['state'], int((~ok).sum()))
        log_ns = np.array([t for t, _ in items], dtype=np.int64)
        rows: Dict[str, np.ndarray] = {'stamp_ns': stamp[ok], 'log_ns': log_ns[ok]}
        for j, name in enumerate(decode.STATE_NAMES):
            rows[name] = values[ok, j]
        self.pending_states.add(rows)

    def _release_states(self, everything: bool) -> None:
        upto = self.joint.max_stamp_ns if self._has_joint else None
        rows = self.pending_states.release(upto, everything or not self._has_joint)
        if rows is None:
            return
        stamp = rows['stamp_ns']
        found, x = self.joint.lookup(stamp)
        self.out.unpaired_states += int((~found).sum())
        if self._last_state_ns is not None:
            prev = np.concatenate([[self._last_state_ns], stamp[:-1]])
        else:
            prev = np.concatenate([[stamp[0] - 1], stamp[:-1]])
        self.out.out_of_order += int((stamp <= prev).sum())
        self._last_state_ns = int(stamp[-1])
        self.params.align(rows['log_ns'], stamp)
        t = stamp * 1e-9
        if math.isnan(self.out.first_stamp_s):
            self.out.first_stamp_s = float(t[0])
        self.out.last_stamp_s = float(t[-1])
        self.out.samples += len(t)
        x3, x4 = x[:, 2], x[:, 3]
        self.states.extend(stamp, np.column_stack(
            [rows['e'], rows['k_p'], rows['k_v'], rows['r'], x3, x4]))
        columns = {'t': t, 'y': rows['y'], 'r': rows['r'], 'e': rows['e'],
                   'k_p': rows['k_p'], 'k_v': rows['k_v'], 'x3': x3}
        self.segments.add(columns)
        self.response.extend(columns)

    # -- monitor ----------------------------------------------------------------------------
    def _queue_poles(self, items: List[Any]) -> None:
        stamp, poles, count, ok = decode.poles([d for _, d in items], POLE_WIDTH)
        self._undecodable(TOPICS['poles'], int((~ok).sum()))
        log_ns = np.array([t for t, _ in items], dtype=np.int64)
        self.pending_poles.add({'stamp_ns': stamp[ok], 'log_ns': log_ns[ok],
                                'poles': poles[ok], 'count': count[ok]})

    def _queue_dominant(self, items: List[Any]) -> None:
        stamp, values, ok = decode.named_columns([d for _, d in items], decode.DOMINANT_NAMES)
        self._undecodable(TOPICS['dominant'], int((~ok).sum()))
        log_ns = np.array([t for t, _ in items], dtype=np.int64)
        rows: Dict[str, np.ndarray] = {'stamp_ns': stamp[ok], 'log_ns': log_ns[ok]}
        for j, name in enumerate(decode.DOMINANT_NAMES):
            rows[name] = values[ok, j]
        self.pending_dominant.add(rows)

    def _release_monitor(self, everything: bool) -> None:
        upto = self.states.max_stamp_ns
        poles = self.pending_poles.release(upto, everything)
        if poles is not None:
            self._poles(poles)
        dominant = self.pending_dominant.release(upto, everything)
        if dominant is not None:
            self._dominant(dominant)

    def _poles(self, rows: Dict[str, np.ndarray]) -> None:
        stamp = rows['stamp_ns']
        found, state = self.states.lookup(stamp)
        model = self.params.model()
        pole_model = self.params.pole_model()
        for i in range(len(stamp)):
            s = int(stamp[i])
            again = self._last_poles_ns is not None and s <= self._last_poles_ns
            self._last_poles_ns = s if not again else self._last_poles_ns
            recorded = rows['poles'][i]
            if rows['count'][i] > POLE_WIDTH:
                recorded = np.full(POLE_WIDTH + 1, np.nan, dtype=complex)  # cannot match
            self.check.poles(s, recorded, state[i] if found[i] else None, model, pole_model,
                             reevaluation=again,
                             controller=self.params.controller() if again else None)
        self.pole_trace.extend({'t': stamp * 1e-9, 'e': state[:, 0], 'poles': rows['poles']})

    def _dominant(self, rows: Dict[str, np.ndarray]) -> None:
        stamp = rows['stamp_ns']
        _found, state = self.states.lookup(stamp)
        values = np.column_stack([rows[n] for n in decode.DOMINANT_NAMES])
        for i in range(len(stamp)):
            self.check.dominant(int(stamp[i]), values[i])
        columns = {'t': stamp * 1e-9, 'e': state[:, 0], 'k_p': state[:, 1], 'k_v': state[:, 2]}
        columns.update({n: rows[n] for n in decode.DOMINANT_NAMES})
        self.dominant_trace.extend(columns)

    # -- segments ---------------------------------------------------------------------------
    def _on_open(self, step_time_s: float) -> Dict[str, object]:
        return {'version': self.params.version, 'controller': self.params.controller_summary()}

    def _on_segment(self, seg: SegmentData) -> None:
        c = seg.columns
        t, y = c['t'], c['y']
        metrics = step_metrics(t, y, step_time_s=float(t[0]), initial_value=seg.initial_value,
                               reference=float(c['r'][0]), band=self.options.band)
        model = self.params.model()
        reports: List[Optional[PoleReport]] = []
        times = []
        for offset_s in POLE_TIMES_S:
            i = index_at(t, float(t[0]) + offset_s)
            times.append(float(t[i] - t[0]))
            k_p, k_v, x3 = float(c['k_p'][i]), float(c['k_v'][i]), float(c['x3'][i])
            report = None
            if all(math.isfinite(v) for v in (k_p, k_v, x3)):
                try:
                    report = analyze_poles(model, k_p, k_v, x3, 'realizable')
                except (EbacError, ArithmeticError, ValueError, RuntimeError):
                    report = None
            reports.append(report)
        result = build_result('sampled', self.options.preset, t, y,
                              reports[0] or nan_report(), reports[1] or nan_report())
        # The segment's own metrics: the same call when the step starts from 0 with the 2 %
        # band; they also honour --band and a step from a non-zero output.
        result = replace(result, rise_time_s=metrics.rise_time_s,
                         settling_time_s=metrics.settling_time_s,
                         overshoot_pct=metrics.overshoot_pct, final_output=metrics.final_value)
        self.out.segments.append(SegmentResult(
            index=seg.index, metrics=metrics, samples=seg.samples,
            duration_s=float(t[-1] - t[0]), truncated=seg.truncated, reports=reports,
            report_times_s=times, result=result,
            controller=dict(seg.context.get('controller', {})),  # type: ignore[call-overload]
            version=int(seg.context.get('version', 0))))  # type: ignore[call-overload]

    # -- end --------------------------------------------------------------------------------
    def _flush(self) -> None:
        self._release_states(everything=True)
        self._release_monitor(everything=True)
        self.segments.finish()
        self.params.finish()

    def _finish(self) -> None:
        out = self.out
        params = self.params
        params.freeze()
        out.pole_check = self.check.summary()
        out.preset_label = self.options.preset if params.matches_preset() else 'recorded'
        for seg in out.segments:
            seg.result = replace(seg.result, preset=out.preset_label)
            start = seg.metrics.step_time_s
            seg.changes_inside = [c for c in params.changes if c.sample_time_s is not None
                                  and start < c.sample_time_s <= start + seg.duration_s]
        model = params.model()
        if model.drive is not None:
            out.model_zeros = [complex(z) for z in model.drive.zeros]
        out.traces = {'response': self.response.arrays(), 'poles': self.pole_trace.arrays(),
                      'dominant': self.dominant_trace.arrays()}
        for node, info in params.source_summary().items():
            keys = info['from_preset']
            if info['declared_late']:
                out.warnings.append(f'{node} declared {len(info["declared_late"])} parameter(s) '
                                    'after the analysis had to use the preset for them')
            if not keys:
                continue
            out.warnings.append(
                f'neither a parameter snapshot nor /parameter_events holds {len(keys)} '
                f'parameter(s) of {node} (recorder started late?): taken from preset '
                f'{self.options.preset!r}: '
                + ', '.join(keys[:6]) + (' ...' if len(keys) > 6 else ''))
        if out.samples == 0:
            out.warnings.append(f'no controller states ({TOPICS["state"]}) in the bag')
        elif not out.segments:
            out.warnings.append('no step of the reference r found')
        if out.unpaired_states:
            out.warnings.append(f'{out.unpaired_states} controller state(s) without a joint '
                                'state of the same stamp')
        if out.out_of_order:
            out.warnings.append(f'{out.out_of_order} controller state(s) out of stamp order')
        for topic, n in out.undecodable.items():
            out.warnings.append(f'{n} message(s) on {topic} could not be decoded')
        pc = out.pole_check
        if pc['mismatches']:
            out.warnings.append(f'{pc["mismatches"]} monitor pole message(s) differ from the '
                                f'recomputed poles by more than {pc["tolerance"]:g}')


def _mcap_files(path: Path) -> List[Path]:
    """Return the MCAP files of a bag: the file, or the ``*.mcap`` of a rosbag2 directory."""
    if path.is_dir():
        files = sorted(path.glob('*.mcap'))
        if not files:
            raise EbacValueError('bag', f'{path} is a folder without .mcap files')
        return files
    if not path.is_file():
        raise EbacValueError('bag', f'{path} does not exist')
    return [path]


def analyze_bag(path: Any, options: AnalysisOptions = AnalysisOptions()) -> BagAnalysis:
    """
    Analyze one bag (an ``.mcap`` file or a rosbag2 directory of them) in one streaming pass.

    Raises
    ------
    EbacValueError
        When the path is not a bag.

    """
    return BagAnalyzer(Path(path), options).run()
