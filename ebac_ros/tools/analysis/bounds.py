"""
How much the gaps inside a step segment can change its metrics: the rule and its bounds.

A gap (samples missing: skipped by the loop or lost by the recorder) does not end a step. The
metrics are computed from the samples there are, with the crossings interpolated linearly
(:func:`ebac_ros.core.step_metrics`), and each comes with a bound on how far it can be from
the metric of the whole data (:func:`metric_bounds`, its Notes give the argument). A metric is
null when its data is really missing: a gap at its crossing (or hiding its peak) longer than
``MAX_GAP_FRACTION`` of the rise time.
"""

from dataclasses import dataclass
import math
from typing import List, Optional, Sequence, Tuple

import numpy as np

#: A gap at a crossing longer than this fraction of the rise time leaves the metric null.
MAX_GAP_FRACTION = 0.25


@dataclass(frozen=True)
class MetricBounds:
    """
    Bounds on the error of a segment's metrics from its gaps (0: no gap where it matters).

    Attributes
    ----------
    rise_time_s, settling_time_s, peak_time_s
        Most the time can differ from the whole data's (s).
    peak_value, overshoot_pct
        Most the peak can be above the sampled one (output units, % of the step).
    rise_gap_s, settling_gap_s, peak_gap_s
        Length of the gap at the 10/90 % crossings (the longer), at the band crossing, and of
        the gap that can hide the peak (0: none).

    """

    rise_time_s: float = 0.0
    settling_time_s: float = 0.0
    peak_time_s: float = 0.0
    peak_value: float = 0.0
    overshoot_pct: float = 0.0
    rise_gap_s: float = 0.0
    settling_gap_s: float = 0.0
    peak_gap_s: float = 0.0


def _interval_gap(t: np.ndarray, is_gap: np.ndarray, index: int) -> float:
    """Return the length of the interval before sample ``index`` when it is a gap, else 0."""
    if 0 < index < len(t) and is_gap[index - 1]:
        return float(t[index] - t[index - 1])
    return 0.0


def metric_bounds(t: np.ndarray, y: np.ndarray, v: Optional[np.ndarray],
                  gaps: Sequence[Tuple[float, float]], initial_value: float,
                  final_value: float, band: float,
                  rise_limits: Tuple[float, float] = (0.1, 0.9)) -> MetricBounds:
    """
    Return the bounds of the metrics of a step sampled at ``t`` with ``gaps`` inside.

    Parameters
    ----------
    t, y
        Sample times (s) and output of the segment.
    v
        Velocity of the output (x4), for the peak (None: the peak is not bounded).
    gaps
        (before, after) sample times of each gap (s).
    initial_value, final_value, band
        As :func:`ebac_ros.core.step_metrics` used them.
    rise_limits
        The rise time's levels.

    Returns
    -------
    MetricBounds
        The bounds (all 0 without gaps).

    Notes
    -----
    - Rise time: the first crossing of a level in the gapped data lies in the interval between
      the two samples that straddle it; the first crossing of the whole data lies in the same
      interval (every sample before it is below the level in both). So the difference is at
      most the interval's length when it is a gap, 0 when it is one period: ``g10 + g90``.
    - Settling time: the same holds for the last entry into the band: the gap at that
      crossing. Gaps after it are taken not to hide an exit from the band and a return (both
      neighbours are inside it; a gap shorter than ``MAX_GAP_FRACTION`` of the rise time is
      shorter than any excursion of the step's own dynamics).
    - Peak and overshoot: a gap across which the velocity x4 changes sign (in the step's
      direction) can hide the peak. With the response concave there, the output stays below
      the tangents at the gap's two samples; their intersection bounds the hidden peak, and
      the peak time moves by at most the gap's extent.

    """
    if not gaps or len(t) < 2:
        return MetricBounds()
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    after = np.array([b for _a, b in gaps])
    is_gap = np.zeros(len(t) - 1, dtype=bool)
    idx = np.searchsorted(t, after - 1e-12, side='left')
    idx = idx[(idx > 0) & (idx < len(t))]
    is_gap[idx - 1] = True
    delta = final_value - initial_value
    if not math.isfinite(delta) or delta == 0.0:
        return MetricBounds()
    sgn = math.copysign(1.0, delta)
    rel = sgn * (y - initial_value)
    levels = [f * abs(delta) for f in rise_limits]
    crossing_gaps = []
    for level in levels:
        above = np.nonzero(rel >= level)[0]
        crossing_gaps.append(_interval_gap(t, is_gap, int(above[0])) if len(above) else 0.0)
    outside = np.nonzero(np.abs((y - initial_value) / delta - 1.0) >= band)[0]
    settled = 0 if outside.size == 0 else int(outside[-1]) + 1
    settling_gap = _interval_gap(t, is_gap, settled)
    peak_gap = peak_bound = peak_time_bound = 0.0
    p = int(np.argmax(rel))
    if v is not None and len(v) == len(t):
        vel = sgn * np.asarray(v, dtype=float)
        for i in np.nonzero(is_gap)[0]:
            ta, tb = float(t[i]), float(t[i + 1])
            ya, yb, va, vb = float(rel[i]), float(rel[i + 1]), float(vel[i]), float(vel[i + 1])
            if not (va >= 0.0 >= vb) or va == vb or not all(
                    math.isfinite(x) for x in (ya, yb, va, vb)):
                continue
            tc = min(max((yb - ya + va * ta - vb * tb) / (va - vb), ta), tb)
            top = ya + va * (tc - ta)
            if top > rel[p]:
                peak_bound = max(peak_bound, top - float(rel[p]))
                peak_time_bound = max(peak_time_bound, abs(tb - t[p]), abs(t[p] - ta))
                peak_gap = max(peak_gap, tb - ta)
    return MetricBounds(rise_time_s=sum(crossing_gaps), settling_time_s=settling_gap,
                        peak_time_s=peak_time_bound, peak_value=peak_bound,
                        overshoot_pct=peak_bound / abs(delta) * 100.0,
                        rise_gap_s=max(crossing_gaps), settling_gap_s=settling_gap,
                        peak_gap_s=peak_gap)


def too_wide(bounds: MetricBounds, rise_time_s: float) -> List[str]:
    """Return the metric groups whose gap is wider than MAX_GAP_FRACTION of the rise time."""
    limit = MAX_GAP_FRACTION * rise_time_s if math.isfinite(rise_time_s) else 0.0
    out = []
    if bounds.rise_gap_s > limit:
        out.append('rise')
    if bounds.settling_gap_s > limit:
        out.append('settling')
    if bounds.peak_gap_s > limit:
        out.append('peak')
    return out
