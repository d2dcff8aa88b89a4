"""
What ``ebac_analyze`` writes: the JSON object, ``report.md``, ``report.json`` and the figures.

The JSON of a bag starts with the keys of ``ebac_reproduce --json`` (:class:`ReproductionResult`,
for the bag's first step segment) and adds its own: ``source`` ('bag'), ``integrity``,
``problems``, ``segments``, ``pole_check``, ``config``, ``config_changes``,
``change_comparisons`` and more. Several bags add ``bags`` (one such object each) and
``comparison`` (their segments side by side). A number the bag cannot give is ``null``: the
JSON never holds NaN or Infinity.
"""

from dataclasses import asdict
import json
import math
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple

from ebac_ros.core import analyze_poles
from ebac_ros.core.errors import EbacError
from ebac_ros.tools.analysis.analyzer import (BagAnalysis, nan_report, read_topics,
                                              SegmentResult)
from ebac_ros.tools.analysis.config import changes_table, ConfigChange, NODES
from ebac_ros.tools.analysis.reference import reference_table
from ebac_ros.tools.report import build_result, format_table, ReproductionResult
import numpy as np

#: Segment metrics compared between bags and around parameter changes.
COMPARED = (
    ('rise_time_s', 'rise time 10-90 % (s)'),
    ('settling_time_s', 'settling time (s)'),
    ('overshoot_pct', 'overshoot (%)'),
    ('final_value', 'final y'),
    ('steady_state_error', 'steady-state error'),
    ('peak_value', 'peak y'),
    ('zeta_t0', 'zeta at the step'),
    ('wn_t0_rad_s', 'omega_n at the step (rad/s)'),
    ('bandwidth_t0_rad_s', 'bandwidth eq. (5) at the step (rad/s)'),
    ('margin_t0_rad_s', 'stability margin at the step (rad/s)'),
)
RESULT_KEYS = tuple(ReproductionResult.__dataclass_fields__)
#: What the segments on both sides of a change are compared by: their step metrics. Their
#: poles at the start are not (before: at the step's error, after: at the error of the
#: change's sample); those are compared at one operating point instead (OPERATING_POINT).
SEGMENT_COMPARED = COMPARED[:6]
#: The frozen loop at an operating point, by the gains before and after a change.
OPERATING_POINT = (
    ('k_p', 'K_p(e)'), ('k_v', 'K_v(e)'), ('zeta', 'zeta'), ('wn_rad_s', 'omega_n (rad/s)'),
    ('bandwidth_rad_s', 'bandwidth eq. (5) (rad/s)'), ('margin_rad_s', 'stability margin (rad/s)'),
)


def _plain(value: Any) -> Any:
    """Return JSON-ready values (numpy scalars and arrays, complex numbers as [re, im])."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, (complex, np.complexfloating)):
        return [_plain(float(value.real)), _plain(float(value.imag))]
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, (float, np.floating)):
        value = float(value)
        return value if math.isfinite(value) else None
    return value


# ---------------------------------------------------------------------------- JSON
def segment_dict(seg: SegmentResult) -> Dict[str, Any]:
    """Return one segment as a JSON-ready dict (null where the bag lacks the data)."""
    m = seg.metrics
    r = seg.result
    out: Dict[str, Any] = {
        'index': seg.index, 'kind': seg.kind, 'step_time_s': m.step_time_s,
        'reference': m.reference, 'initial_value': m.initial_value,
        'final_value': m.final_value, 'rise_time_s': m.rise_time_s,
        'settling_time_s': m.settling_time_s, 'overshoot_pct': m.overshoot_pct,
        'peak_value': m.peak_value, 'peak_time_s': m.peak_time_s,
        'steady_state_error': m.steady_state_error, 'settling_band': m.settling_band,
        'samples': seg.samples, 'duration_s': seg.duration_s, 'end': seg.end,
        'whole': seg.whole, 'truncated': seg.truncated, 'missing': list(seg.missing),
        'poles_t0': r.poles_t0, 'poles_t05': r.poles_t05,
        'dominant_t0': asdict(r.dominant_t0), 'dominant_t05': asdict(r.dominant_t05),
        'margin_t0_rad_s': r.margin_t0_rad_s, 'margin_t05_rad_s': r.margin_t05_rad_s,
        'pole_times_after_step_s': seg.report_times_s,
        'zeta_t0': r.dominant_t0.zeta, 'wn_t0_rad_s': r.dominant_t0.wn_rad_s,
        'bandwidth_t0_rad_s': r.dominant_t0.bandwidth_rad_s,
        'controller': seg.controller, 'config_sequence': seg.sequence,
        'run': seg.run, 'gaps': len(seg.gaps),
        'gap_max_s': max((b - a for a, b in seg.gaps), default=0.0),
        'rise_time_bound_s': seg.bounds.rise_time_s,
        'settling_time_bound_s': seg.bounds.settling_time_s,
        'peak_time_bound_s': seg.bounds.peak_time_s,
        'peak_value_bound': seg.bounds.peak_value,
        'overshoot_bound_pct': seg.bounds.overshoot_pct,
        'loop_timing': dict(seg.timing),
    }
    return _plain(out)


def _change_groups(analysis: BagAnalysis
                   ) -> List[Tuple[Tuple[int, float], List[ConfigChange]]]:
    """Return the changes grouped by (run, seconds from the run's start)."""
    config = analysis.config
    groups: Dict[Tuple[int, float], List[ConfigChange]] = {}
    for change in (config.changes if config is not None else []):
        if change.stamp_ns is None or not change.changed:
            continue  # a republished configuration (joint_sim after a reset) changes nothing
        groups.setdefault((change.run, round(_relative(analysis, change.run, change.stamp_ns)
                                             or 0.0, 9)), []).append(change)
    return sorted(groups.items())


def _relative(analysis: BagAnalysis, run: int, stamp_ns: Optional[int]) -> Optional[float]:
    """Return seconds from the start of ``run`` of a stamp."""
    if stamp_ns is None:
        return None
    if 0 <= run < len(analysis.runs):
        return analysis.runs[run].relative_s(stamp_ns)
    return stamp_ns * 1e-9


def _change_text(change: ConfigChange) -> str:
    return '; '.join(f'{change.node}.{k}: {old!r} -> {new!r}'
                     for k, (old, new) in change.changed.items()) or \
        f'{change.node}: configuration {change.sequence} (no value changed)'


def frozen_at(analysis: BagAnalysis, params: Any, e: float, x3: float
              ) -> Optional[Dict[str, float]]:
    """
    Return the frozen loop of the gain law ``params`` at error ``e`` and link angle ``x3``.

    K_p(e), K_v(e) of eq. (8) (the laws of Table 1) and :func:`~ebac_ros.core.analyze_poles`
    with the bag's model and the monitor's pole model; None without model or gains.
    """
    config = analysis.config
    model = config.model() if config is not None else None
    if model is None or params is None or not (math.isfinite(e) and math.isfinite(x3)):
        return None
    k_p = params.kp.value_at(e, params.k_pf, params.alpha)
    k_v = params.kv.value_at(e, params.k_vf, params.beta)
    try:
        report = analyze_poles(model, k_p, k_v, x3, config.pole_model() or 'realizable')
    except (EbacError, ArithmeticError, ValueError, RuntimeError):
        return None
    d = report.dominant
    return {'k_p': k_p, 'k_v': k_v, 'zeta': d.zeta, 'wn_rad_s': d.wn_rad_s,
            'bandwidth_rad_s': d.bandwidth_rad_s, 'margin_rad_s': report.margin_rad_s}


def operating_points(analysis: BagAnalysis, run: int, stamp_ns: int,
                     at_change: Optional[SegmentResult], step: Optional[SegmentResult]
                     ) -> List[Dict[str, Any]]:
    """
    Return the gains before and after a change compared at the same operating points.

    At the change's own sample (its error e and link angle x3) and at the start of the step
    it falls in (e and x3 there, e.g. e = 1 at a unit step): the same (e, x3) through both
    gain laws, so a difference is the change's, not the response's having moved on.
    """
    config = analysis.config
    if config is None:
        return []
    laws = (config.controller(stamp_ns - 1, run), config.controller(stamp_ns, run))
    out = []
    for where, seg in (('change', at_change), ('step', step)):
        if seg is None or not seg.start_state:
            continue
        e, x3 = seg.start_state['e'], seg.start_state['x3']
        before, after = (frozen_at(analysis, law, e, x3) for law in laws)
        delta = ({k: after[k] - before[k] for k, _ in OPERATING_POINT}
                 if before is not None and after is not None else None)
        out.append({'at': where, 'segment': seg.index, 'e': e, 'x3': x3,
                    'before': before, 'after': after, 'delta': delta})
    return out


def change_comparisons(analysis: BagAnalysis) -> List[Dict[str, Any]]:
    """
    Return, per configuration change, the segments on both sides of it and its operating points.

    ``metrics``: the step metrics of the segment just before and just after (same run);
    ``operating_points``: the frozen loop by the gains before and after at the same (e, x3).
    """
    segments = [segment_dict(s) for s in analysis.segments]
    out = []
    for (run, time_s), group in _change_groups(analysis):
        own = [s for s in segments if s['run'] == run and s['step_time_s'] is not None]
        before = [s for s in own if s['step_time_s'] < time_s - 1e-12]
        after = [s for s in own if s['step_time_s'] >= time_s - 1e-12]
        b = before[-1] if before else None
        a = after[0] if after else None
        results = {s.index: s for s in analysis.segments}
        at_change = results.get(a['index']) if a is not None and \
            abs(a['step_time_s'] - time_s) < 1e-9 else None
        steps = [results[s['index']] for s in before if s['kind'] == 'step']
        points = operating_points(analysis, run, int(group[0].stamp_ns or 0), at_change,
                                  steps[-1] if steps else None)
        metrics = {}
        for key, _label in SEGMENT_COMPARED:
            vb = b[key] if b is not None else None
            va = a[key] if a is not None else None
            delta = va - vb if isinstance(va, float) and isinstance(vb, float) else None
            metrics[key] = {'before': vb, 'after': va, 'delta': delta}
        out.append({'run': run, 'time_s': time_s, 'changes': [_change_text(c) for c in group],
                    'before_segment': b['index'] if b is not None else None,
                    'after_segment': a['index'] if a is not None else None,
                    'metrics': metrics, 'operating_points': _plain(points)})
    return out


def _empty_result(preset: str) -> ReproductionResult:
    nan = math.nan
    return build_result('sampled', preset, [0.0, 1.0], [nan, nan], nan_report(), nan_report())


def integrity_dict(analysis: BagAnalysis) -> Dict[str, Any]:
    """Return what reading the bag found: complete or not, the damage, what is missing."""
    integrity = analysis.integrity
    expected = integrity.expected_counts
    return _plain({
        'complete': integrity.complete,
        'files': [Path(f).name for f in integrity.files],
        'ended': {Path(f).name: v for f, v in integrity.ended.items()},
        'chunks_read': integrity.chunks_read,
        'unfinished': [Path(f).name for f in integrity.unfinished],
        'damage': [{'file': Path(d.file).name, 'offset': d.offset, 'kind': d.kind,
                    'detail': d.detail,
                    'log_start_s': None if d.log_start_ns is None else d.log_start_ns * 1e-9,
                    'log_end_s': None if d.log_end_ns is None else d.log_end_ns * 1e-9,
                    'topics': list(d.topics)} for d in integrity.damage],
        'missing_messages': None if expected is None else {
            t: expected[t] - analysis.counts.get(t, 0) for t in sorted(expected)
            if t in read_topics(analysis.options.model_node)
            and expected[t] > analysis.counts.get(t, 0)},
        'sample_gaps_s': [[g.start_s, g.end_s] for g in analysis.gaps],
        'sample_gaps': gaps_summary(analysis),
        'last_sample_s': (analysis.runs[-1].relative_s(analysis.runs[-1].last_stamp_ns)
                          if analysis.runs else None),
    })


def gaps_summary(analysis: BagAnalysis) -> Dict[str, Any]:
    """Return the gaps of the controller states counted by kind (loop, recorder)."""
    out: Dict[str, Any] = {}
    for kind in ('loop', 'recorder'):
        mine = [g for g in analysis.gaps if g.kind == kind]
        out[kind] = {'gaps': len(mine), 'samples': sum(g.missing for g in mine),
                     'longest_s': max((g.end_s - g.start_s for g in mine), default=0.0)}
    return out


def runs_table(analysis: BagAnalysis) -> List[Dict[str, Any]]:
    """Return the runs of the bag: why each starts, its samples, length and reference."""
    refs = {ref.run: ref for ref in analysis.references}
    return [{'index': r.index, 'reason': r.reason, 'samples': r.samples,
             'duration_s': (r.last_stamp_ns - r.first_stamp_ns) * 1e-9,
             'first_sample_s': r.relative_s(r.first_stamp_ns),
             'start_stamp_s': r.first_stamp_ns * 1e-9,
             'reference': _plain(asdict(refs[r.index])) if r.index in refs else None}
            for r in analysis.runs]


def coverage_table(analysis: BagAnalysis) -> List[Dict[str, Any]]:
    """Return each topic's coverage of each run: count, expected at its rate, first, last."""
    return [{'run': c.run, 'topic': c.topic, 'count': c.count, 'expected': c.expected,
             'period_s': c.period_s, 'first_s': c.first_s, 'last_s': c.last_s}
            for c in analysis.coverage]


def config_dict(analysis: BagAnalysis) -> Dict[str, Any]:
    """Return where the model, gains and pole model came from, per node."""
    config = analysis.config
    assert config is not None
    nodes = {}
    for node in NODES:
        history = config.configs.get(node, [])
        nodes[node] = {'source': config.source(node), 'messages': len(history),
                       'sequences': [c.sequence for c in history]}
    return _plain({'preset_option': config.preset, 'model_node': config.model_node,
                   'nodes': nodes,
                   'controller': config.controller_summary(0),
                   'pole_model_monitor': config.pole_model()})


def bag_dict(analysis: BagAnalysis) -> Dict[str, Any]:
    """Return the JSON object of one bag: ReproductionResult keys first, then the extras."""
    result = analysis.result or _empty_result(analysis.preset_label or 'unknown')
    out: Dict[str, Any] = dict(_plain(asdict(result)))
    config = analysis.config
    assert config is not None
    segments = [segment_dict(s) for s in analysis.segments]  # plain already: not copied again
    out.update(_plain({
        'source': 'bag',
        'bag': str(analysis.path),
        'label': analysis.label,
        'size_bytes': analysis.size_bytes,
        'complete': analysis.complete,
        'integrity': integrity_dict(analysis),
        'messages': dict(analysis.counts),
        'samples': analysis.samples,
        'first_stamp_s': analysis.first_stamp_s,
        'last_stamp_s': analysis.last_stamp_s,
        'pole_check': analysis.pole_check,
        'config': config_dict(analysis),
        'config_changes': changes_table(config.changes,
                                        lambda run, stamp: _relative(analysis, run, stamp)),
        'runs': runs_table(analysis),
        'coverage': coverage_table(analysis),
        'change_comparisons': change_comparisons(analysis),
        'monitor_summary': _monitor_summary(analysis),
        'options': {'band': analysis.options.band,
                    'max_segment_s': analysis.options.max_segment_s,
                    'min_hold_s': analysis.options.min_hold_s,
                    'pole_check_max': analysis.options.pole_check_max},
        'problems': analysis.problem_summary,
        'elapsed_s': analysis.elapsed_s,
        'messages_read': analysis.messages_read,
    }))
    out['segments'] = segments
    return out


def _monitor_summary(analysis: BagAnalysis) -> Dict[str, Any]:
    dom = analysis.traces.get('dominant', {})
    out: Dict[str, Any] = {'points_kept': int(len(dom.get('t', [])))}
    for name in ('zeta', 'wn_rad_s', 'bandwidth_rad_s', 'bandwidth_3db_rad_s', 'margin_rad_s'):
        values = np.asarray(dom.get(name, []), dtype=float)
        values = values[np.isfinite(values)]
        out[name] = ({'first': float(values[0]), 'last': float(values[-1]),
                      'min': float(values.min()), 'max': float(values.max())}
                     if len(values) else None)
    return out


def comparison(analyses: Sequence[BagAnalysis]) -> Dict[str, Any]:
    """Return the segments of several bags side by side: one row per (segment, metric)."""
    per_bag = [[segment_dict(s) for s in a.segments] for a in analyses]
    n = max((len(s) for s in per_bag), default=0)
    rows = []
    for i in range(n):
        for key, label in (('step_time_s', 'step time (s)'), ('reference', 'reference r'))\
                + COMPARED:
            rows.append({'segment': i, 'metric': key, 'label': label,
                         'values': [s[i][key] if i < len(s) else None for s in per_bag]})
    return {'bags': [a.label for a in analyses], 'paths': [str(a.path) for a in analyses],
            'controllers': [_plain(s[0]['controller']) if s else None for s in per_bag],
            'segments': [len(s) for s in per_bag], 'rows': rows}


def full_json(analyses: Sequence[BagAnalysis]) -> Dict[str, Any]:
    """Return the one JSON object of a run: the first bag's object, plus bags and comparison."""
    bags = [bag_dict(a) for a in analyses]
    top = dict(bags[0])
    if len(analyses) > 1:
        top['bags'] = bags
        top['comparison'] = comparison(analyses)
    return top


def dumps(obj: Any) -> str:
    """Return strict JSON text: NaN and infinities become null (jq, JSON.parse accept it)."""
    return json.dumps(_plain(obj), indent=2, sort_keys=True, allow_nan=False)


def dump(obj: Any, stream: Any) -> None:
    """
    Write strict JSON of a plain object (full_json's) to ``stream`` piece by piece.

    No copy and no whole text in memory: the JSON of a long bag's segments is written as it is
    encoded. A NaN left in the object raises ValueError (full_json's objects hold none).
    """
    json.dump(obj, stream, indent=2, sort_keys=True, allow_nan=False)
    stream.write('\n')


# ---------------------------------------------------------------------------- Markdown
def _fmt(value: Any) -> str:
    if value is None:
        return '-'
    if isinstance(value, bool):
        return 'yes' if value else 'no'
    if isinstance(value, float):
        if math.isnan(value):
            return 'n/a'
        return f'{value:.5g}'
    return str(value)


def md_table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """Return a Markdown table."""
    lines = ['| ' + ' | '.join(header) + ' |', '|' + '---|' * len(header)]
    lines += ['| ' + ' | '.join(_fmt(c) for c in row) + ' |' for row in rows]
    return '\n'.join(lines)


def _segments_table(segments: List[Dict[str, Any]]) -> str:
    header = ('#', 'run', 'kind', 'start (s)', 'r', 'y0', 'final y', 'rise (s)', '+-',
              'settling (s)', '+-', 'overshoot %', 'peak y', 'zeta(0)', 'samples', 'gaps',
              'end', 'whole', 'K_pf / K_vf / alpha / beta / law')
    rows = []
    for s in segments:
        c = s['controller'] or {}
        rows.append((s['index'], s['run'], s['kind'], s['step_time_s'], s['reference'],
                     s['initial_value'], s['final_value'], s['rise_time_s'],
                     s['rise_time_bound_s'], s['settling_time_s'], s['settling_time_bound_s'],
                     s['overshoot_pct'], s['peak_value'], s['zeta_t0'],
                     s['samples'], s['gaps'], s['end'], s['whole'],
                     f'{_fmt(c.get("k_pf"))} / {_fmt(c.get("k_vf"))} / {_fmt(c.get("alpha"))}'
                     f' / {_fmt(c.get("beta"))} / {c.get("law", "-")}'))
    return md_table(header, rows)


def bag_markdown(doc: Dict[str, Any], analysis: BagAnalysis, figures: Sequence[Path],
                 out_dir: Path) -> str:
    """Return the Markdown section of one bag."""
    integ = doc['integrity']
    lines = [f'## Bag `{doc["label"]}`', '',
             f'- file: `{doc["bag"]}` ({doc["size_bytes"] / 1e6:.2f} MB; '
             f'{"complete" if doc["complete"] else "**damaged or incomplete**"}, '
             f'{integ["chunks_read"]} chunks read)',
             f'- samples (controller states): {doc["samples"]} in {len(doc["runs"])} run(s) '
             + ', '.join(f'{r["index"]} ({r["reason"]}, {_fmt(r["duration_s"])} s)'
                         for r in doc['runs'][:10])
             + (' ...' if len(doc['runs']) > 10 else '')
             + f'; read in {doc["elapsed_s"]:.2f} s ({doc["messages_read"]} messages)',
             '- messages: ' + ', '.join(f'`{t}` {n}' for t, n in sorted(doc['messages'].items())),
             '']
    if doc['problems']:
        lines += ['### Problems (one line per kind; each one in report.json '
                  '`problem_list`)', ''] + [f'- {w}' for w in doc['problems']] + ['']
    cfg = doc['config']
    lines += ['### Configuration (from the config topics)', '']
    for node, info in cfg['nodes'].items():
        lines.append(f'- {node}: {info["source"]}'
                     + (f' (sequences {info["sequences"]})' if info['messages'] else ''))
    if cfg['controller']:
        lines.append('- controller at the start: ' + ', '.join(
            f'{k} = {_fmt(v)}' for k, v in cfg['controller'].items()))
    lines.append(f'- preset of the recorded configuration: `{doc["preset"]}`; monitor pole '
                 f'model: {_fmt(cfg["pole_model_monitor"])}')
    lines.append('')
    if analysis.result is not None and doc['preset'] == 'paper':
        lines += ['### First step against the paper (`ebac_reproduce --mode sampled` keys)', '',
                  '```', format_table(analysis.result, f'bag {doc["label"]}, first step'),
                  '```', '']
    if analysis.references:
        lines += ['### Each run against the sampled simulation of its own configuration', '',
                  '```']
        for ref in analysis.references:
            lines += [reference_table(ref, f'run {ref.run}, segment {ref.segment}'), '']
        lines += ['```', '']
    lines += ['### Segments', '',
              f'Band {doc["options"]["band"]:g}; a segment runs from a step of r or an accepted '
              f'gain change to the next one (or {doc["options"]["max_segment_s"]:g} s); '
              'times are sample times. Empty cells: the bag does not hold the data.', '']
    lines += [_segments_table(doc['segments']) if doc['segments'] else 'No step found.', '']
    lines += ['### Configuration changes', '']
    if doc['change_comparisons']:
        for comp in doc['change_comparisons']:
            lines += [f'At sample time {_fmt(comp["time_s"])} s of run {comp["run"]} ('
                      + '; '.join(comp['changes']) + f'): segment {_fmt(comp["before_segment"])}'
                      f' before, {_fmt(comp["after_segment"])} after', '']
            lines.append(md_table(('metric', 'before', 'after', 'change'),
                                  [(label, comp['metrics'][key]['before'],
                                    comp['metrics'][key]['after'], comp['metrics'][key]['delta'])
                                   for key, label in SEGMENT_COMPARED]))
            lines.append('')
            for point in comp['operating_points']:
                b, a = point['before'] or {}, point['after'] or {}
                lines += [f'The frozen loop at the operating point of the {point["at"]} '
                          f'(segment {point["segment"]}: e = {_fmt(point["e"])}, x3 = '
                          f'{_fmt(point["x3"])} rad), gains before and after:', '',
                          md_table(('quantity', 'before', 'after', 'change'),
                                   [(label, b.get(key), a.get(key),
                                     (point['delta'] or {}).get(key))
                                    for key, label in OPERATING_POINT]), '']
    else:
        lines.append('None recorded.')
    lines.append('')
    pc = doc['pole_check']
    lines += ['### Pole check (monitor against analyze_poles on the recorded states)', '',
              f'- checked {pc["checked"]} of {pc["monitor_messages"]} `/dpm_monitor/poles` '
              f'messages (every {pc["stride"]}.), {pc["reevaluations"]} re-evaluations, '
              f'{pc["unpaired"]} without a paired state, {pc["failed"]} failed',
              f'- max relative difference of the poles: {_fmt(pc["max_relative_difference"])}'
              f' (at t = {_fmt(pc["max_at_s"])} s); above {pc["tolerance"]:g}: '
              f'{pc["mismatches"]}',
              f'- dominant pair (zeta, omega_n, bandwidths, margin): '
              f'{pc["dominant_checked"]} checked, max relative difference '
              f'{_fmt(pc["dominant_max_relative_difference"])}', '']
    ms = doc['monitor_summary']
    rows = [(name, v['first'], v['last'], v['min'], v['max'])
            for name, v in ms.items() if isinstance(v, dict)]
    if rows:
        lines += ['### Monitor trajectories', '',
                  md_table(('quantity', 'first', 'last', 'min', 'max'), rows), '']
    if figures:
        lines += ['### Figures', '']
        lines += [f'![{f.stem}]({f.relative_to(out_dir)})' for f in figures]
        lines.append('')
    return '\n'.join(lines)


def comparison_markdown(comp: Dict[str, Any]) -> str:
    """Return the side-by-side table of several bags."""
    header = ['segment', 'metric'] + [f'`{b}`' for b in comp['bags']]
    rows: List[List[Any]] = [['-', 'controller'] + [
        ('-' if c is None else f'{c.get("law")} K_pf {_fmt(c.get("k_pf"))} K_vf '
         f'{_fmt(c.get("k_vf"))} alpha {_fmt(c.get("alpha"))} beta {_fmt(c.get("beta"))}')
        for c in comp['controllers']]]
    rows += [[r['segment'], r['label']] + list(r['values']) for r in comp['rows']]
    return '\n'.join(['## Comparison', '', md_table(header, rows), ''])


def write_report(out_dir: Path, analyses: Sequence[BagAnalysis],
                 figures: Dict[str, List[Path]], extra_figures: Sequence[Path] = ()
                 ) -> Tuple[Path, Path, Dict[str, Any]]:
    """Write report.md and report.json; return their paths and the JSON object."""
    out_dir.mkdir(parents=True, exist_ok=True)
    doc = full_json(analyses)
    docs = doc.get('bags', [doc])
    lines = ['# ebac_analyze report', '']
    if len(analyses) > 1:
        lines += [comparison_markdown(doc['comparison'])]
        if extra_figures:
            lines += [f'![{f.stem}]({f.relative_to(out_dir)})' for f in extra_figures] + ['']
    for bag_doc, analysis in zip(docs, analyses):
        lines.append(bag_markdown(bag_doc, analysis, figures.get(analysis.label, []), out_dir))
    md_path = out_dir / 'report.md'
    md_path.write_text('\n'.join(lines))
    full = dict(doc)
    full['figures'] = {label: [str(p.relative_to(out_dir)) for p in paths]
                       for label, paths in figures.items()}
    full['trajectories'] = {a.label: _plain(_trajectories(a)) for a in analyses}
    full['problem_list'] = {a.label: list(a.problems) for a in analyses}
    json_path = out_dir / 'report.json'
    json_path.write_text(dumps(full))
    return md_path, json_path, doc


def _trajectories(analysis: BagAnalysis) -> Dict[str, Any]:
    """Return the decimated monitor and gain trajectories (for plotting elsewhere)."""
    dom = analysis.traces.get('dominant', {})
    resp = analysis.traces.get('response', {})
    return {'monitor': {k: np.asarray(v).tolist() for k, v in dom.items()},
            'response': {k: np.asarray(v).tolist() for k, v in resp.items()}}


def figure_markers(analysis: BagAnalysis) -> List[Tuple[float, str]]:
    """Return (sample time, label) of the configuration changes, for the figures."""
    return [(time_s, f'run {run}: ' + ', '.join(f'{k} {old} -> {new}' for c in group
                                                for k, (old, new) in c.changed.items())[:60])
            for (run, time_s), group in _change_groups(analysis)]


def bag_figures(out_dir: Path, analysis: BagAnalysis) -> List[Path]:
    """Write Figs. 10-13 of one bag (response, pole map, bandwidth, damping) and the gains."""
    from ebac_ros.tools import figures as fig

    out_dir.mkdir(parents=True, exist_ok=True)
    prefix = _safe(analysis.label)
    resp = analysis.traces.get('response', {})
    poles = analysis.traces.get('poles', {})
    dom = analysis.traces.get('dominant', {})
    markers = figure_markers(analysis)
    paths = []
    if len(resp.get('t', [])) >= 2:
        runs: Dict[str, Dict[str, Any]] = {analysis.label: dict(resp)}
        paths.append(fig.marked_response_figure(
            out_dir / f'{prefix}_fig10_response.png', runs,
            f'Step response from the bag (Fig. 10): {analysis.label}', markers))
        paths.append(fig.gains_figure(out_dir / f'{prefix}_gains.png', resp['t'], resp['e'],
                                      resp['k_p'], resp['k_v'],
                                      f'E-BAC gains K_p(e), K_v(e): {analysis.label}',
                                      resp.get('run')))
    if len(poles.get('t', [])) >= 1:
        rows = [row[np.isfinite(row)] for row in poles['poles']]
        paths.append(fig.pole_map_figure(out_dir / f'{prefix}_fig11a_poles.png', poles['t'],
                                         rows, 'Dynamic pole motion from the monitor (Fig. 11a)',
                                         analysis.model_zeros))
    if len(dom.get('t', [])) >= 1:
        paths.append(fig.bandwidth_figure(
            out_dir / f'{prefix}_fig12_bandwidth.png', dom['t'], dom['bandwidth_rad_s'],
            dom['bandwidth_3db_rad_s'], dom['wn_rad_s'],
            'Bandwidth of the frozen loop (Fig. 12)', markers, dom.get('run')))
        paths.append(fig.damping_figure(out_dir / f'{prefix}_fig13_damping.png', dom['t'],
                                        dom['e'], dom['zeta'], dom['wn_rad_s'],
                                        dom['bandwidth_rad_s'],
                                        'Damping ratio vs error (Fig. 13)', dom.get('run')))
    return paths


def comparison_figure(out_dir: Path, analyses: Sequence[BagAnalysis]) -> Optional[Path]:
    """
    Write the first step of every bag in one Fig. 10 (time from each bag's first step).

    Only that segment's samples (its own run, its own r): one colour per bag.
    """
    from ebac_ros.tools import figures as fig

    runs: Dict[str, Dict[str, Any]] = {}
    for a in analyses:
        resp = a.traces.get('response', {})
        steps = [s for s in a.segments if s.kind == 'step'
                 and math.isfinite(s.metrics.step_time_s)]
        if not steps or len(resp.get('t', [])) < 2:
            continue
        seg = steps[0]
        t0 = seg.metrics.step_time_s
        keep = ((resp['t'] >= t0) & (resp['t'] <= t0 + seg.duration_s)
                & (resp['run'] == seg.run))
        runs[a.label] = {k: np.asarray(v)[keep] for k, v in resp.items()}
        runs[a.label]['t'] = runs[a.label]['t'] - t0
    if len(runs) < 1:
        return None
    return fig.response_figure(out_dir / 'comparison_fig10_response.png', runs,
                               'First step of each bag (Fig. 10)',
                               't from the first step of each bag (s)')


def _safe(label: str) -> str:
    return ''.join(ch if ch.isalnum() or ch in '-_.' else '_' for ch in label)
