"""
Dynamic pole motion (DPM): frozen-time poles of the loop, the dominant pair, bandwidth.

At each instant psi = sin(x3)/x3, K_p(e) and K_v(e) are frozen and the loop's poles computed
(Section 4.2, "dynamic poles"). Cancelled (hidden) plant modes are excluded.
"""

from dataclasses import dataclass
import math
from typing import Callable, Optional, Tuple

from ebac_ros.core.errors import require_choice
from ebac_ros.core.loop import LoopModel
from ebac_ros.core.plant import psi as psi_of
import numpy as np
from numpy.typing import NDArray
import scipy.optimize

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]

MODELS = ('realizable', 'ideal')


@dataclass(frozen=True)
class DominantPair:
    """
    The dominant pole pair and what it implies.

    Attributes
    ----------
    poles
        The two poles nearest the imaginary axis.
    zeta, wn_rad_s
        zeta = -(p1 + p2) / (2 wn), wn = sqrt(p1 p2) (zeta > 1 for two real poles).
    bandwidth_rad_s
        Eq. (5) from zeta and wn.
    bandwidth_3db_rad_s
        The exact -3 dB frequency of the frozen loop's y/r.

    """

    poles: ComplexArray
    zeta: float
    wn_rad_s: float
    bandwidth_rad_s: float
    bandwidth_3db_rad_s: float


@dataclass(frozen=True)
class PoleReport:
    """
    Frozen-time pole analysis of one instant.

    Attributes
    ----------
    poles
        Loop poles without hidden modes, sorted by decreasing real part (dominant first).
    hidden
        The cancelled plant modes that were excluded.
    dominant
        The dominant pair.
    margin_rad_s
        Stability margin, -max Re(p): positive when every pole is in the left half plane.

    """

    poles: ComplexArray
    hidden: ComplexArray
    dominant: DominantPair
    margin_rad_s: float


def is_reported(stamp_ns: int, last_ns: Optional[int], period_ns: int) -> bool:
    """
    Return whether the monitor reports the sample at ``stamp_ns`` (its decimation rule).

    The first sample, then each at or after the last reported + ``period_ns``; a stamp before
    the last (the joint was reset) starts again.
    """
    return last_ns is None or stamp_ns < last_ns or stamp_ns >= last_ns + period_ns


def bandwidth_eq5(zeta: float, wn_rad_s: float) -> float:
    """
    Return the second-order bandwidth of eq. (5).

    Notes
    -----
    Eq. (5): omega_BW = omega_n sqrt((1 - 2 zeta^2) + sqrt(4 zeta^4 - 4 zeta^2 + 2)). The
    radicand stays positive for every zeta >= 0, so it is used unchanged above zeta = 1 too.

    """
    z2 = zeta * zeta
    inner = math.sqrt(4.0 * z2 * z2 - 4.0 * z2 + 2.0)
    return float(wn_rad_s * math.sqrt((1.0 - 2.0 * z2) + inner))


def dominant_pair_of(poles: ComplexArray) -> Tuple[ComplexArray, float, float]:
    """
    Return the dominant pair of sorted ``poles`` with its zeta and wn.

    Notes
    -----
    The two poles nearest the imaginary axis; a complex pole brings its conjugate. Should the
    nearest pole be real and the next complex, the complex pair is used, since a second-order
    description of a real pole with one half of a complex pair has no meaning.

    """
    if len(poles) < 2:
        p = poles[0] if len(poles) else complex('nan')
        return np.array([p, p]), math.nan, abs(p)
    first = poles[0]
    if abs(first.imag) > 1e-9:
        pair = np.array([first, np.conj(first)])
    elif abs(poles[1].imag) <= 1e-9:
        pair = np.array([first, poles[1]])
    else:
        pair = np.array([poles[1], np.conj(poles[1])])
    product = float(np.real(pair[0] * pair[1]))
    wn = math.sqrt(product) if product > 0 else math.nan
    zeta = float(-np.real(pair[0] + pair[1]) / (2.0 * wn)) if wn == wn and wn > 0 else math.nan
    return pair, zeta, wn


def _sorted(poles: ComplexArray) -> ComplexArray:
    # Dominant first; for a conjugate pair, positive imaginary part first.
    return np.asarray(sorted(poles, key=lambda p: (-round(p.real, 9), -p.imag)), dtype=complex)


def remove_nearest(poles: ComplexArray, hidden: ComplexArray) -> ComplexArray:
    """Drop, for each hidden mode in turn, the nearest pole not dropped yet (first of equals)."""
    keep = np.ones(len(poles), dtype=bool)
    for h in hidden:
        distance = np.abs(poles - h)
        distance[~keep] = np.inf
        keep[int(np.argmin(distance))] = False
    return np.asarray(poles[keep], dtype=complex)


#: Frequencies (rad/s) scanned for the first -3 dB crossing, which brentq then refines.
_BANDWIDTH_GRID = np.logspace(-3, 7, 400)


def _bandwidth_3db(gain_at: Callable[[FloatArray], ComplexArray], dc: float,
                   magnitude_at: Optional[Callable[[float], float]] = None) -> float:
    """
    Return the first frequency where |gain_at| falls to |dc| / sqrt(2) (nan if none).

    ``magnitude_at(w)``, if given, is |gain_at(w)| for one frequency, for the refinement.
    """
    target = abs(dc) / math.sqrt(2.0)
    grid = _BANDWIDTH_GRID
    mags = np.abs(gain_at(grid))
    below = np.nonzero(mags <= target)[0]
    if abs(dc) == 0.0 or len(below) == 0:
        return math.nan
    i = int(below[0])
    if i == 0:
        return float(grid[0])
    lo, hi = float(grid[i - 1]), float(grid[i])
    if magnitude_at is None:
        def magnitude_at(w: float) -> float:
            return float(np.abs(gain_at(np.array([w]))[0]))
    return float(scipy.optimize.brentq(
        lambda w: magnitude_at(w) - target, lo, hi, xtol=1e-10, rtol=1e-12))


def analyze_poles(model: LoopModel, k_p: float, k_v: float, x3: float,
                  pole_model: str = 'realizable') -> PoleReport:
    """
    Return the frozen-time poles of the loop at gains (k_p, k_v) and link angle x3.

    Parameters
    ----------
    model
        The loop.
    k_p, k_v
        The frozen E-BAC gains K_p(e), K_v(e).
    x3
        Link angle, through psi = sin(x3)/x3.
    pole_model
        ``'realizable'``: the loop the simulated joint runs (drive with its filter);
        ``'ideal'``: the ideal compensator, poles = roots of D + N (K_v s + K_p).

    Returns
    -------
    PoleReport
        Poles (hidden modes excluded), dominant pair, bandwidths and stability margin.

    Notes
    -----
    The closed loop is v = r - K_p x3 - K_v x4 with y = K_p x3, so y/r = K_p G / (1 + G (K_p +
    K_v s)) with G = x3/v; its -3 dB frequency is the exact bandwidth, eq. (5) the
    second-order estimate from the dominant pair.

    """
    require_choice('pole_model', pole_model, MODELS)
    psi_value = float(psi_of(x3))
    hidden = model.hidden_modes(psi_value)
    if pole_model == 'ideal':
        num, den = model.ideal_polynomials(psi_value)
        char = np.polyadd(den, np.polymul(num, [k_v, k_p]))
        poles = _sorted(np.roots(char).astype(complex))

        def y_over_r(w: FloatArray) -> ComplexArray:
            s = 1j * w
            g = np.polyval(num, s) / np.polyval(den, s)
            return np.asarray(k_p * g / (1.0 + g * (k_p + k_v * s)), dtype=complex)
    else:
        a_cl = model.closed_loop_matrix(k_p, k_v, psi_value)
        eigvals, eigvecs = np.linalg.eig(a_cl)
        poles = _sorted(remove_nearest(eigvals.astype(complex), hidden))
        b_v = model.augmented()[1]
        # Modal form: y/r(jw) = sum_i (c v_i)(w_i b) / (jw - lambda_i), one solve for all w.
        residues = (k_p * eigvecs[2, :]) * np.linalg.solve(eigvecs, b_v)

        def y_over_r(w: FloatArray) -> ComplexArray:
            s = 1j * np.asarray(w, dtype=float)
            return np.asarray((residues[None, :] / (s[:, None] - eigvals[None, :])).sum(axis=1),
                              dtype=complex)

        # The same sum for one frequency in Python complex arithmetic: brentq calls it some
        # ten times, where a numpy call per frequency costs more than the sum.
        modes = list(zip(residues.tolist(), eigvals.astype(complex).tolist()))

        def magnitude_at(w: float) -> float:
            s = 1j * w
            return abs(sum(r / (s - lam) for r, lam in modes))
    pair, zeta, wn = dominant_pair_of(poles)
    bw5 = bandwidth_eq5(zeta, wn) if zeta == zeta else math.nan
    bw3 = _bandwidth_3db(y_over_r, float(y_over_r(np.zeros(1))[0].real),
                         None if pole_model == 'ideal' else magnitude_at)
    margin = float(-np.max(poles.real)) if len(poles) else math.nan
    return PoleReport(poles=poles, hidden=hidden,
                      dominant=DominantPair(poles=pair, zeta=zeta, wn_rad_s=wn,
                                            bandwidth_rad_s=bw5, bandwidth_3db_rad_s=bw3),
                      margin_rad_s=margin)
