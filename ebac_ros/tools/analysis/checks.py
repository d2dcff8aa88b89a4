"""
The monitor's published poles against the same analysis redone from the recorded states.

For a ``/dpm_monitor/poles`` message at stamp s, the recorded link angle x3(s) (joint state) and
gains k_p(s), k_v(s) (controller state) go through :func:`ebac_ros.core.analyze_poles` with the
recorded model; the poles must match what the monitor published. A re-evaluation (a second
message for a stamp, which the monitor sends right after a change of the controller's gain
parameters) is checked with the gains the new parameters give at that sample.
"""

from collections import OrderedDict
from dataclasses import dataclass
import math
from typing import Any, Dict, Optional, Tuple

from ebac_ros.core import analyze_poles, EbacParams, evaluate, LoopModel, PoleReport
from ebac_ros.core.errors import EbacError
import numpy as np

#: Relative difference above which a check counts as a mismatch.
TOLERANCE = 1e-6
#: Dominant-pair names of ``/dpm_monitor/dominant`` and the PoleReport fields they carry.
DOMINANT_FIELDS = ('zeta', 'wn_rad_s', 'bandwidth_rad_s', 'bandwidth_3db_rad_s', 'margin_rad_s')


def relative_difference(recorded: np.ndarray, computed: np.ndarray) -> float:
    """
    Return max |recorded - computed| / |computed| over matched poles (nearest first).

    Each recomputed pole is matched with the nearest recorded one not matched yet; a different
    number of poles gives inf.
    """
    rec = [complex(p) for p in np.asarray(recorded, dtype=complex) if np.isfinite(p)]
    comp = [complex(p) for p in np.asarray(computed, dtype=complex)]
    if len(rec) != len(comp):
        return math.inf
    worst = 0.0
    for p in comp:
        j = min(range(len(rec)), key=lambda i: abs(rec[i] - p))
        q = rec.pop(j)
        worst = max(worst, abs(q - p) / max(abs(p), 1e-12))
    return worst


def _value_difference(recorded: float, computed: float) -> float:
    if math.isnan(recorded) and math.isnan(computed):
        return 0.0
    if math.isnan(recorded) or math.isnan(computed):
        return math.inf
    if recorded == computed:
        return 0.0
    return abs(recorded - computed) / max(abs(computed), 1e-12)


def _dominant_values(report: PoleReport) -> np.ndarray:
    d = report.dominant
    return np.array([d.zeta, d.wn_rad_s, d.bandwidth_rad_s, d.bandwidth_3db_rad_s,
                     report.margin_rad_s])


@dataclass
class PoleCheck:
    """
    Running statistics of the pole check.

    Parameters
    ----------
    stride
        Check every ``stride``-th monitor message (1: all); re-evaluations are always checked.

    """

    stride: int = 1
    checked: int = 0
    reevaluations: int = 0
    unpaired: int = 0
    not_sampled: int = 0
    failed: int = 0
    mismatches: int = 0
    count_mismatches: int = 0
    max_relative: float = 0.0
    max_at_s: Optional[float] = None
    dominant_checked: int = 0
    dominant_max_relative: float = 0.0
    dominant_mismatches: int = 0
    seen: int = 0

    def __post_init__(self) -> None:
        """Prepare the cache of recent reports for the dominant check."""
        self._reports: 'OrderedDict[Tuple[int, int], PoleReport]' = OrderedDict()

    def poles(self, stamp_ns: int, recorded: np.ndarray, state: Optional[np.ndarray],
              model: LoopModel, pole_model: str, reevaluation: bool = False,
              controller: Optional[EbacParams] = None, run: int = 0) -> None:
        """
        Check one poles message.

        ``state`` is (e, k_p, k_v, r, x3, x4) of the sample (None or NaN when unpaired);
        ``run`` the run of that sample (stamps repeat after a reset).
        """
        self.seen += 1
        if not reevaluation and (self.seen - 1) % self.stride:
            self.not_sampled += 1
            return
        if state is None or not np.all(np.isfinite(state[1:5])):
            self.unpaired += 1
            return
        _e, k_p, k_v, r, x3, x4 = (float(v) for v in state)
        if reevaluation:
            self.reevaluations += 1
            if controller is None:
                self.unpaired += 1
                return
            try:
                out = evaluate(controller, r, x3, x4)
            except ArithmeticError:
                out = evaluate(controller.with_changes(law='fixed'), r, x3, x4)
            k_p, k_v = float(out.k_p), float(out.k_v)
        try:
            report = analyze_poles(model, k_p, k_v, x3, pole_model)
        except (EbacError, ArithmeticError, ValueError, RuntimeError):
            self.failed += 1
            return
        self.checked += 1
        diff = relative_difference(recorded, report.poles)
        if not math.isfinite(diff):
            self.count_mismatches += 1
        if diff > TOLERANCE:
            self.mismatches += 1
        if self.max_at_s is None or diff > self.max_relative:
            self.max_relative = diff
            self.max_at_s = stamp_ns * 1e-9
        self._reports[(run, stamp_ns)] = report
        while len(self._reports) > 256:
            self._reports.popitem(last=False)

    def dominant(self, stamp_ns: int, recorded: np.ndarray, run: int = 0) -> None:
        """Compare a dominant message with the report checked at its stamp (if any)."""
        report = self._reports.get((run, stamp_ns))
        if report is None:
            return
        self.dominant_checked += 1
        computed = _dominant_values(report)
        diff = max(_value_difference(float(a), float(b)) for a, b in zip(recorded, computed))
        if diff > TOLERANCE:
            self.dominant_mismatches += 1
        self.dominant_max_relative = max(self.dominant_max_relative, diff)

    def summary(self) -> Dict[str, Any]:
        """Return the statistics as a JSON-ready dict."""
        return {
            'checked': self.checked, 'monitor_messages': self.seen, 'stride': self.stride,
            'not_sampled': self.not_sampled, 'unpaired': self.unpaired, 'failed': self.failed,
            'reevaluations': self.reevaluations,
            'max_relative_difference': self.max_relative if self.checked else math.nan,
            'max_at_s': self.max_at_s, 'tolerance': TOLERANCE, 'mismatches': self.mismatches,
            'count_mismatches': self.count_mismatches,
            'dominant_checked': self.dominant_checked,
            'dominant_max_relative_difference':
                self.dominant_max_relative if self.dominant_checked else math.nan,
            'dominant_mismatches': self.dominant_mismatches,
        }
