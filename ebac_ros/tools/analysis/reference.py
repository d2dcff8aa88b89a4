"""
Each run against its own reference: the sampled simulation of the configuration it ran.

A run's first step (at t = 0 of the run, from the joint's initial state) is simulated with
:func:`ebac_ros.core.simulate_sampled` (the loop the nodes run: one controller call per
sample, ``docs/model.md``'s sampled column) from the recorded model, initial state and gains,
over the same duration and reference; its step metrics and frozen poles at t = 0 and 0.5 s
(:func:`~ebac_ros.core.analyze_poles`) are what the run's own numbers are compared with. The
paper's numbers are that reference only for the paper preset (``preset`` says which preset the
configuration is, ``recorded`` for none): a tuned or physical run is not judged by the paper.
"""

from dataclasses import dataclass, field
import math
from typing import Any, Dict, List, Optional

from ebac_ros.core import (analyze_poles, PoleReport, simulate_sampled, step_metrics,
                           StepProfile)
from ebac_ros.core.errors import EbacError
from ebac_ros.tools.analysis.config import MODEL_NODE
import numpy as np

#: The quantities compared: (key, label).
QUANTITIES = (
    ('rise_time_s', 'rise time 10-90 % (s)'),
    ('settling_time_s', 'settling time (s)'),
    ('overshoot_pct', 'overshoot (%)'),
    ('final_value', 'final y'),
    ('zeta_t0', 'zeta t = 0'),
    ('wn_t0_rad_s', 'omega_n t = 0 (rad/s)'),
    ('bandwidth_t0_rad_s', 'bandwidth eq. (5) t = 0 (rad/s)'),
    ('margin_t0_rad_s', 'stability margin t = 0 (rad/s)'),
    ('zeta_t05', 'zeta t = 0.5 s'),
    ('bandwidth_t05_rad_s', 'bandwidth eq. (5) t = 0.5 s (rad/s)'),
)
#: Runs given a reference (each costs a simulation of its first step).
MAX_RUNS = 20


@dataclass
class RunReference:
    """
    One run's first step against the sampled simulation of its configuration.

    Attributes
    ----------
    run, segment, preset
        The run, its first step segment, the preset its configuration equals ('recorded').
    simulated, recorded
        {quantity: value} of the simulation and of the bag (NaN: not given).
    relative
        (recorded - simulated) / |simulated| per quantity (NaN where either is NaN or 0).
    missing
        Why there is no simulation (empty when there is one).

    """

    run: int
    segment: int
    preset: str
    simulated: Dict[str, float] = field(default_factory=dict)
    recorded: Dict[str, float] = field(default_factory=dict)
    relative: Dict[str, float] = field(default_factory=dict)
    missing: str = ''


def _quantities(metrics: Any, reports: List[Any]) -> Dict[str, float]:
    nan = math.nan
    t0, t05 = (reports + [None, None])[:2]
    return {
        'rise_time_s': metrics.rise_time_s, 'settling_time_s': metrics.settling_time_s,
        'overshoot_pct': metrics.overshoot_pct, 'final_value': metrics.final_value,
        'zeta_t0': t0.dominant.zeta if t0 is not None else nan,
        'wn_t0_rad_s': t0.dominant.wn_rad_s if t0 is not None else nan,
        'bandwidth_t0_rad_s': t0.dominant.bandwidth_rad_s if t0 is not None else nan,
        'margin_t0_rad_s': t0.margin_rad_s if t0 is not None else nan,
        'zeta_t05': t05.dominant.zeta if t05 is not None else nan,
        'bandwidth_t05_rad_s': t05.dominant.bandwidth_rad_s if t05 is not None else nan,
    }


def _relative(recorded: float, simulated: float) -> float:
    if not (math.isfinite(recorded) and math.isfinite(simulated)) or simulated == 0.0:
        return math.nan
    return (recorded - simulated) / abs(simulated)


def run_references(analysis: Any, band: float) -> List[RunReference]:
    """Return the reference of each run whose first segment is a step at its t = 0."""
    config = analysis.config
    out: List[RunReference] = []
    model = config.model() if config is not None else None
    for info in analysis.runs[:MAX_RUNS]:
        segs = [s for s in analysis.segments if s.run == info.index]
        if not segs or segs[0].kind != 'step' or not segs[0].start_state or \
                abs(segs[0].metrics.step_time_s) > 1e-9:
            continue
        seg = segs[0]
        ref = RunReference(run=info.index, segment=seg.index, preset=analysis.preset_label)
        ref.recorded = {
            'rise_time_s': seg.metrics.rise_time_s,
            'settling_time_s': seg.metrics.settling_time_s,
            'overshoot_pct': seg.metrics.overshoot_pct, 'final_value': seg.metrics.final_value,
            'zeta_t0': seg.result.dominant_t0.zeta, 'wn_t0_rad_s': seg.result.dominant_t0.wn_rad_s,
            'bandwidth_t0_rad_s': seg.result.dominant_t0.bandwidth_rad_s,
            'margin_t0_rad_s': seg.result.margin_t0_rad_s,
            'zeta_t05': seg.result.dominant_t05.zeta,
            'bandwidth_t05_rad_s': seg.result.dominant_t05.bandwidth_rad_s}
        out.append(ref)
        stamp = int(seg.start_state['stamp_ns'])
        params = config.controller(stamp, info.index) if config is not None else None
        values = config.values(MODEL_NODE) if config is not None else None
        period_s = (config.period_ns() or 0) * 1e-9 if config is not None else 0.0
        if model is None or params is None or values is None or not period_s:
            ref.missing = 'no model, gains or period in the bag'
            continue
        try:
            x0 = np.asarray(values.get('initial_state', [0.0] * 4), dtype=float)
            sim = simulate_sampled(model, params, seg.duration_s, period_s,
                                   StepProfile(final=seg.metrics.reference),
                                   substeps=int(values.get('substeps', 1)), x0=x0)
            # the bag's step starts from 0 at a run's first sample: the same here
            metrics = step_metrics(sim.t, sim.y, step_time_s=0.0, initial_value=0.0,
                                   reference=seg.metrics.reference, band=band)
            reports: List[Optional[PoleReport]] = []
            for time_s in (0.0, 0.5):
                i = int(np.argmin(np.abs(sim.t - time_s)))
                if abs(sim.t[i] - time_s) > 0.5 * period_s:
                    reports.append(None)
                    continue
                reports.append(analyze_poles(model, float(sim.k_p[i]), float(sim.k_v[i]),
                                             float(sim.x[i, 2]),
                                             config.pole_model() or 'realizable'))
        except (EbacError, ArithmeticError, ValueError, RuntimeError) as err:
            ref.missing = f'the simulation failed: {err}'
            continue
        ref.simulated = _quantities(metrics, reports)
        ref.relative = {k: _relative(ref.recorded[k], ref.simulated[k]) for k, _ in QUANTITIES}
    return out


def reference_table(ref: RunReference, title: str) -> str:
    """Return a run's reference as aligned text: quantity, simulated, recorded, difference."""
    rows = [('quantity', f'sampled simulation ({ref.preset})', 'recorded', 'rel. difference')]
    for key, label in QUANTITIES:
        sim, rec, rel = (ref.simulated.get(key, math.nan), ref.recorded.get(key, math.nan),
                         ref.relative.get(key, math.nan))
        rows.append((label, _fmt(sim), _fmt(rec),
                     f'{100.0 * rel:+.3g} %' if math.isfinite(rel) else _abs(rec, sim)))
    widths = [max(len(r[i]) for r in rows) for i in range(4)]
    lines = [title]
    for n, row in enumerate(rows):
        lines.append('  '.join(cell.ljust(widths[i]) for i, cell in enumerate(row)).rstrip())
        if n == 0:
            lines.append('  '.join('-' * w for w in widths))
    if ref.missing:
        lines.append(f'(no simulation: {ref.missing})')
    return '\n'.join(lines)


def _fmt(value: Optional[float]) -> str:
    return '-' if value is None or not math.isfinite(value) else f'{value:.5g}'


def _abs(recorded: float, simulated: float) -> str:
    if math.isfinite(recorded) and math.isfinite(simulated):
        return f'{recorded - simulated:.2e} abs'
    return '-'
