"""
The sampled loop with a command delay: its frozen z-plane poles and its delay margin.

The loop the ROS nodes run is sampled: at sample k the controller computes v_k from x3_k, x4_k,
and the plant integrates exactly over one period T with its command held (zero-order hold).
Run in real time, each command reaches the plant d samples late:

    z[k+1] = Phi z[k] + Gamma v[k - d],    v[k] = r - K_p x3[k] - K_v x4[k],

with Phi = exp(A(psi) T) and Gamma = int_0^T exp(A(psi) s) ds B_v the exact ZOH of the
realizable loop's frozen matrix (:meth:`LoopModel.frozen_matrix`, the same model as the
continuous frozen poles of :mod:`ebac_ros.core.poles`); d = 0 is the lockstep loop of
:func:`ebac_ros.core.simulate_sampled`. The state is augmented with the d held commands.
"""

import cmath
from dataclasses import dataclass
import math
from typing import List, Optional, Sequence, Tuple

from ebac_ros.core.errors import EbacValueError, require_positive
from ebac_ros.core.loop import LoopModel
from ebac_ros.core.plant import psi as psi_of
from ebac_ros.core.poles import remove_nearest
import numpy as np
from numpy.typing import ArrayLike, NDArray
import scipy.linalg
import scipy.optimize

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]

#: Largest command delay (samples) the delay margin is searched up to; beyond it: inf.
DELAY_MARGIN_CAP = 1000

#: Frequencies (rad/sample) scanned for the loop's unit-gain crossings, which brentq refines.
_THETA_GRID = np.pi * np.logspace(-6.0, 0.0, 400)[:-1]


def require_delay(name: str, value: int) -> int:
    """Return ``value`` as int, or raise when it is not an integer >= 0."""
    try:
        number = int(value)
    except (TypeError, ValueError, OverflowError) as err:
        raise EbacValueError(name, f'must be an integer >= 0, got {value!r}') from err
    if number != value or number < 0:
        raise EbacValueError(name, f'must be an integer >= 0, got {value!r}')
    return number


def measured_delay_samples(ages_s: Sequence[float], period_s: float,
                           floor_s: float = 0.0) -> int:
    """
    Return the command delay d of a loop from its state ages: their p99, in whole periods.

    ``ages_s`` are the ages of the states the commands answered (the controller's
    ``state_age_s``; NaN ones are left out), ``floor_s`` a delay assumed at least (the guard's
    configured worst case). A state d periods and a fraction old is answered by the command
    of sample k + d (the fraction is within the hold): d = floor(p99 / T).
    """
    ages = np.fromiter(ages_s, dtype=float)
    ages = ages[~np.isnan(ages)]
    p99 = 0.0
    if ages.size:
        # the order statistic of the sorted ages, without sorting them all
        k = min(ages.size - 1, int(0.99 * ages.size))
        p99 = float(np.partition(ages, k)[k])
    delay_s = max(p99, float(floor_s))
    return max(0, int(math.floor(delay_s / require_positive('period_s', period_s) + 1e-9)))


def frozen_zoh(model: LoopModel, psi_value: float,
               period_s: float) -> Tuple[FloatArray, FloatArray]:
    """
    Return (Phi, Gamma) of the frozen realizable loop over one period (one matrix exponential).

    Notes
    -----
    exp([[A(psi), B_v], [0, 0]] T) = [[Phi, Gamma], [0, 1]], exact for the loop of eq. (14)
    with sin(x3) = psi x3 frozen (eq. (17)) and the drive; at psi = 1 it is the Phi, Gamma_v of
    :meth:`LoopModel.discretize` with one sub-step.

    """
    phi, gamma = frozen_zoh_batch(model, np.array([psi_value], dtype=float), period_s)
    return phi[0], gamma[0]


def frozen_zoh_batch(model: LoopModel, psi_values: ArrayLike,
                     period_s: float) -> Tuple[FloatArray, FloatArray]:
    """Return :func:`frozen_zoh` for an array of psi values, stacked ((N, n, n), (N, n))."""
    period = require_positive('period_s', period_s)
    psi_arr = np.ravel(np.asarray(psi_values, dtype=float))
    a0, b_v = model.augmented()[0], model.augmented()[1]
    n = a0.shape[0]
    block = np.zeros((psi_arr.size, n + 1, n + 1))
    block[:, :n, :n] = a0
    block[:, 3, 2] -= model.plant.a6 * (psi_arr - 1.0)    # as LoopModel.frozen_matrix
    block[:, :n, n] = b_v
    m = np.asarray(scipy.linalg.expm(block * period), dtype=float)
    return m[:, :n, :n], m[:, :n, n]


def delayed_closed_loop(phi: FloatArray, gamma: FloatArray, k_p: float, k_v: float,
                        delay_samples: int) -> FloatArray:
    """
    Return the (n + d) x (n + d) matrix of the sampled closed loop with a command delay d.

    Notes
    -----
    State w = (z, v[k-d], ..., v[k-1]), oldest held command first, with the feedback
    v = -K_p x3 - K_v x4 of eq. (11) (r does not move a pole): z' = Phi z + Gamma v[k-d], each
    held command moves one place, the newest is -K z. For d = 0 it is Phi - Gamma K.

    """
    d = require_delay('delay_samples', delay_samples)
    n = phi.shape[0]
    gain_row = np.zeros(n)
    gain_row[2], gain_row[3] = k_p, k_v
    if d == 0:
        return np.asarray(phi - np.outer(gamma, gain_row), dtype=float)
    w = np.zeros((n + d, n + d))
    w[:n, :n] = phi
    w[:n, n] = gamma
    w[n:n + d - 1, n + 1:] = np.eye(d - 1)
    w[n + d - 1, :n] = -gain_row
    return w


def sampled_closed_loop_matrix(model: LoopModel, k_p: float, k_v: float, psi_value: float,
                               period_s: float, delay_samples: int = 0) -> FloatArray:
    """Return :func:`delayed_closed_loop` of the loop frozen at (k_p, k_v, psi)."""
    phi, gamma = frozen_zoh(model, psi_value, period_s)
    return delayed_closed_loop(phi, gamma, k_p, k_v, delay_samples)


@dataclass(frozen=True)
class SampledPoleReport:
    """
    Frozen-time poles of the sampled loop with a command delay, and its delay margin.

    Attributes
    ----------
    poles_z
        z-plane poles without the hidden modes, by decreasing modulus (dominant first; of a
        conjugate pair the one with positive imaginary part first).
    poles_s
        Their s-plane equivalents log(z) / T (principal branch; -inf for z = 0, the poles of a
        held command the plant has not used yet).
    hidden_z
        exp(h T) of each hidden continuous mode h (:meth:`LoopModel.hidden_modes`), removed.
    spectral_radius
        max |z| over ``poles_z``.
    stable
        spectral_radius < 1.
    delay_samples, period_s
        The command delay d the poles are of, and the sample period T.
    delay_margin_samples
        The smallest d >= 0 whose frozen sampled loop is unstable (spectral radius >= 1), or
        inf when there is none up to ``margin_cap_samples`` (nan when not computed).
    delay_margin_s
        delay_margin_samples * T.
    margin_cap_samples
        The largest delay the margin was searched up to.

    """

    poles_z: ComplexArray
    poles_s: ComplexArray
    hidden_z: ComplexArray
    spectral_radius: float
    stable: bool
    delay_samples: int
    period_s: float
    delay_margin_samples: float
    delay_margin_s: float
    margin_cap_samples: int


def _sorted_z(poles: ComplexArray) -> ComplexArray:
    return np.asarray(sorted(poles, key=lambda p: (-round(abs(p), 12), -p.imag)), dtype=complex)


def _radius(matrix: FloatArray, hidden_z: ComplexArray) -> Tuple[float, ComplexArray]:
    poles = remove_nearest(np.linalg.eigvals(matrix).astype(complex), hidden_z)
    return (float(np.max(np.abs(poles))) if len(poles) else 0.0), poles


def _scan_margin(phi: FloatArray, gamma: FloatArray, k_p: float, k_v: float,
                 hidden_z: ComplexArray, start: int, cap: int) -> float:
    # The definition itself, one eigenvalue problem per delay: the fallback for the loops
    # the crossing analysis does not cover (its cost grows as (n + d)^3 per delay).
    for d in range(start, cap + 1):
        if _radius(delayed_closed_loop(phi, gamma, k_p, k_v, d), hidden_z)[0] >= 1.0:
            return float(d)
    return math.inf


def _crossing_delays(residues: ComplexArray, eigvals: ComplexArray) -> List[float]:
    """
    Return the delays (samples, real) at which a root of 1 + z^-d L(z) meets the unit circle.

    L(z) = sum r_i / (z - lambda_i) = K (zI - Phi)^-1 Gamma; a root e^{j theta} needs
    |L| = 1 there (a unit-gain crossing theta_c in (0, pi)) and theta_c d = arg L + pi mod 2 pi.
    """
    eigvals_above = eigvals[(eigvals.imag > 0.0) & (np.abs(eigvals) > 0.5)]
    grid = np.union1d(_THETA_GRID, np.abs(np.angle(eigvals_above)))
    grid = grid[(grid > 0.0) & (grid < np.pi)]
    ez = np.exp(1j * grid)
    gain = (residues[None, :] / (ez[:, None] - eigvals[None, :])).sum(axis=1)
    above = (gain.real ** 2 + gain.imag ** 2) > 1.0
    modes = list(zip(residues.tolist(), eigvals.tolist()))

    def loop_gain(theta: float) -> complex:
        z = cmath.exp(1j * theta)
        return complex(sum(r / (z - lam) for r, lam in modes))

    def log_gain(theta: float) -> float:
        return math.log(abs(loop_gain(theta)))

    delays = []
    for i in np.nonzero(above[:-1] != above[1:])[0]:
        theta = float(scipy.optimize.brentq(log_gain, float(grid[i]), float(grid[i + 1]),
                                            xtol=1e-14, rtol=1e-13))
        phase = (cmath.phase(loop_gain(theta)) + math.pi) % (2.0 * math.pi)
        delays.append(phase / theta)
    return delays


def delay_margin(phi: FloatArray, gamma: FloatArray, k_p: float, k_v: float,
                 hidden_z: ComplexArray, cap: int = DELAY_MARGIN_CAP) -> float:
    """
    Return the smallest command delay d >= 0 (samples) that makes the sampled loop unstable.

    Parameters
    ----------
    phi, gamma
        The frozen loop's ZOH (:func:`frozen_zoh`).
    k_p, k_v
        The frozen gains.
    hidden_z
        The hidden modes exp(h T), left out of the spectral radius.
    cap
        The largest delay searched.

    Returns
    -------
    float
        The margin as a whole number, 0 when the lockstep loop is already unstable, inf when
        no delay up to ``cap`` is.

    Notes
    -----
    The closed loop with delay d has the characteristic equation 1 + z^-d L(z) = 0, L(z) =
    K (zI - Phi)^-1 Gamma. Its number of roots outside the unit circle is the number of
    open-loop ones plus the encirclements of -1 by z^-d L(z) on |z| = 1 (Nyquist). Let d grow
    continuously: while |L(-1)| < 1 the count can change only where the curve passes through
    -1, at a unit-gain crossing theta_c with theta_c d = arg L(e^{j theta_c}) + pi (mod 2 pi).
    With the lockstep loop stable the first such delay can only push a pair out, so the
    margin is its ceiling (the crossing delay itself when it is a whole number). One
    eigendecomposition of Phi and a frequency scan, for any cap; the continuous-time delay
    margin (PM / omega_c) is the same formula. Loops outside these conditions (|L(-1)| >= 1,
    an open-loop pole on the unit circle, an unstable hidden mode) are scanned delay by delay.

    """
    cap = require_delay('margin_cap_samples', cap)
    all_closed = np.linalg.eigvals(delayed_closed_loop(phi, gamma, k_p, k_v, 0)).astype(complex)
    kept = remove_nearest(all_closed, hidden_z)
    if len(kept) and float(np.max(np.abs(kept))) >= 1.0:
        return 0.0
    n = phi.shape[0]
    gain_row = np.zeros(n)
    gain_row[2], gain_row[3] = k_p, k_v
    eigvals, eigvecs = np.linalg.eig(phi)
    eigvals = eigvals.astype(complex)
    residues = np.asarray((gain_row @ eigvecs) * np.linalg.solve(eigvecs, gamma), dtype=complex)
    at_nyquist = abs(complex(np.sum(residues / (-1.0 - eigvals))))
    if (np.any(np.abs(np.abs(eigvals) - 1.0) < 1e-9) or not at_nyquist < 1.0
            or np.any(np.abs(all_closed) >= 1.0)):
        return _scan_margin(phi, gamma, k_p, k_v, hidden_z, 1, cap)
    delays = _crossing_delays(residues, eigvals)
    if not delays:
        return math.inf        # |L| < 1 on the whole circle: stable for every delay
    first = min(delays)
    nearest = round(first)
    margin = float(nearest) if abs(first - nearest) <= 1e-9 * max(1.0, first) \
        else float(math.ceil(first))
    return margin if margin <= cap else math.inf


def analyze_sampled(model: LoopModel, k_p: float, k_v: float, x3: float, period_s: float,
                    delay_samples: int = 0, margin_cap_samples: int = DELAY_MARGIN_CAP,
                    with_margin: bool = True,
                    zoh: Optional[Tuple[FloatArray, FloatArray]] = None) -> SampledPoleReport:
    """
    Return the frozen poles of the sampled loop with a command delay, and its delay margin.

    Parameters
    ----------
    model
        The loop (the realizable one: plant and drive with its filter).
    k_p, k_v
        The frozen E-BAC gains K_p(e), K_v(e) of eq. (8).
    x3
        Link angle, through psi = sin(x3)/x3 (eq. (17)).
    period_s
        The sample period T.
    delay_samples
        The command delay d the poles are computed for (0: lockstep).
    margin_cap_samples
        The largest delay the margin is searched up to.
    with_margin
        False leaves the margin out (nan), e.g. for a stability check at one delay.
    zoh
        (Phi, Gamma) of :func:`frozen_zoh` at this psi and period, when the caller has them
        (a monitor keeps them per psi: the matrix exponential of the paper's stiff drive is
        most of the cost).

    Returns
    -------
    SampledPoleReport
        z-plane poles without the hidden modes, their s equivalents, spectral radius,
        stability and the delay margin.

    Notes
    -----
    The sampled counterpart of :func:`ebac_ros.core.analyze_poles` (dynamic pole motion,
    Section 4.2): one matrix exponential per operating point, reused for every delay.

    """
    d = require_delay('delay_samples', delay_samples)
    cap = require_delay('margin_cap_samples', margin_cap_samples)
    period = require_positive('period_s', period_s)
    psi_value = float(psi_of(x3))
    phi, gamma = frozen_zoh(model, psi_value, period) if zoh is None else zoh
    hidden_z = np.exp(model.hidden_modes(psi_value) * period).astype(complex)
    radius, poles = _radius(delayed_closed_loop(phi, gamma, k_p, k_v, d), hidden_z)
    poles = _sorted_z(poles)
    with np.errstate(divide='ignore', invalid='ignore'):
        poles_s = np.asarray(np.log(poles) / period, dtype=complex)
    margin = delay_margin(phi, gamma, k_p, k_v, hidden_z, cap) if with_margin else math.nan
    return SampledPoleReport(poles_z=poles, poles_s=poles_s, hidden_z=hidden_z,
                             spectral_radius=radius, stable=bool(radius < 1.0), delay_samples=d,
                             period_s=period, delay_margin_samples=margin,
                             delay_margin_s=margin * period, margin_cap_samples=cap)


def sampled_spectral_radii(model: LoopModel, k_p: ArrayLike, k_v: ArrayLike,
                           psi_values: ArrayLike, period_s: float,
                           delay_samples: int = 0) -> FloatArray:
    """
    Return the spectral radius of the sampled loop with delay d at many operating points.

    Notes
    -----
    Batched: one stacked matrix exponential and one stacked eigenvalue call. The hidden modes
    are *not* removed (their exp(h T) lie inside the unit circle for a stable plant pair, so
    they cannot make a point look unstable); a screen, as the continuous guard's grid is, to
    be confirmed with :func:`analyze_sampled`.

    """
    d = require_delay('delay_samples', delay_samples)
    kp_arr, kv_arr, psi_arr = (np.ravel(v) for v in np.broadcast_arrays(
        np.asarray(k_p, dtype=float), np.asarray(k_v, dtype=float),
        np.asarray(psi_values, dtype=float)))
    phi, gamma = frozen_zoh_batch(model, psi_arr, period_s)
    count, n = phi.shape[0], phi.shape[1]
    stack = np.zeros((count, n + d, n + d))
    stack[:, :n, :n] = phi
    feedback = gamma if d == 0 else np.zeros((count, n))
    stack[:, :n, 2] -= feedback * kp_arr[:, None]
    stack[:, :n, 3] -= feedback * kv_arr[:, None]
    if d > 0:
        stack[:, :n, n] = gamma
        stack[:, n:n + d - 1, n + 1:] = np.eye(d - 1)
        stack[:, n + d - 1, 2] = -kp_arr
        stack[:, n + d - 1, 3] = -kv_arr
    return np.asarray(np.abs(np.linalg.eigvals(stack)).max(axis=1), dtype=float)
