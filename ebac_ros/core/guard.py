"""
Stability guard: a gain set must keep every frozen-time pole of the loop left of the axis.

Over a grid of errors e in [-E, E], the operating point of eqs. (6)-(8): K_p(e), K_v(e) and the
link angle x3 = (r - e) / K_p(e) (y = K_p x3, eq. 7, e = r - y), hence psi(x3) of eq. (17); the
frozen poles of the realizable loop there (dynamic pole motion, Section 4.2). Grid points that
look unstable are confirmed with :func:`ebac_ros.core.analyze_poles`, which excludes the hidden
modes as the monitor does, so the guard refuses exactly what the monitor would flag ERROR.

Given a sample period (and a command delay), the guard judges the frozen *sampled* loop instead,
the loop that really runs (:mod:`ebac_ros.core.sampled`): unstable is a z-plane pole on or
outside the unit circle once the hidden modes are removed.
"""

from dataclasses import dataclass
import math
from typing import Optional, Tuple

from ebac_ros.core.ebac import EbacParams
from ebac_ros.core.errors import EbacValueError, require_finite, require_positive
from ebac_ros.core.loop import LoopModel
from ebac_ros.core.plant import psi as psi_of
from ebac_ros.core.poles import analyze_poles
from ebac_ros.core.sampled import analyze_sampled, require_delay, sampled_spectral_radii
import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

#: Grid points over [-E, E] (odd: e = 0 is one of them).
GUARD_POINTS = 101


@dataclass(frozen=True)
class GuardFinding:
    """
    The operating point where a gain set puts a frozen-time pole on or right of the axis.

    For the sampled loop (``period_s`` set) ``pole`` is the s equivalent log(z) / T of the
    z-plane pole ``pole_z`` on or outside the unit circle, with the command delay it has.
    """

    error: float
    pole: complex
    k_p: float
    k_v: float
    x3: float
    pole_z: Optional[complex] = None
    delay_samples: int = 0
    period_s: Optional[float] = None

    def describe(self) -> str:
        """Return e.g. ``at e = 0.8 the pole -> +1.2+21.5j (loop unstable)``."""
        if self.period_s is not None and self.pole_z is not None:
            z = self.pole_z
            where = 'loop unstable' if abs(z) > 1.0 else 'on the unit circle'
            return (f'at e = {self.error:.4g} with a command delay of {self.delay_samples} '
                    f'samples ({self.delay_samples * self.period_s:.4g} s at T = '
                    f'{self.period_s:.4g} s) the sampled pole -> z = {z.real:+.4g}'
                    f'{z.imag:+.4g}j, |z| = {abs(z):.6g} (s = {self.pole.real:+.4g}'
                    f'{self.pole.imag:+.4g}j, {where})')
        where = 'loop unstable' if self.pole.real > 0.0 else 'on the imaginary axis'
        return (f'at e = {self.error:.4g} the pole -> {self.pole.real:+.4g}'
                f'{self.pole.imag:+.4g}j ({where})')


def find_unstable_point(model: LoopModel, params: EbacParams, reference: float,
                        error_range: float, points: int = GUARD_POINTS,
                        period_s: Optional[float] = None,
                        delay_samples: int = 0) -> Optional[GuardFinding]:
    """
    Return the operating point with the rightmost frozen pole at or right of the axis, or None.

    ``reference`` is the r the error is measured from, ``error_range`` the E of the grid; under
    the fixed law the gains are K_pf, K_vf at every e and only psi(x3) varies. With
    ``period_s`` the frozen sampled loop with a command delay of ``delay_samples`` is judged
    instead (:func:`_find_unstable_sampled`); ``delay_samples`` needs ``period_s``.
    """
    require_finite('reference', reference)
    require_positive('error_range', error_range, allow_zero=True)
    delay = require_delay('delay_samples', delay_samples)
    if period_s is not None:
        return _find_unstable_sampled(model, params, reference, error_range, points,
                                      require_positive('period_s', period_s), delay)
    if delay:
        raise EbacValueError('delay_samples', 'a command delay needs period_s')
    errors, k_p, k_v, x3 = _operating_points(params, reference, error_range, points)
    usable = np.isfinite(k_p) & np.isfinite(k_v) & np.isfinite(x3)
    worst = np.full(errors.size, math.inf)
    if usable.any():
        stack = model.closed_loop_matrices(k_p[usable], k_v[usable], psi_of(x3[usable]))
        worst[usable] = np.linalg.eigvals(stack).real.max(axis=1)
    # A pole the grid shows near the axis is confirmed by the monitor's own analysis.
    for i in np.argsort(-worst):
        if worst[i] < -1e-9 * max(1.0, abs(float(worst[i]))):
            break
        if not usable[i]:
            return GuardFinding(float(errors[i]), complex(math.nan, math.nan), float(k_p[i]),
                                float(k_v[i]), float(x3[i]))
        report = analyze_poles(model, float(k_p[i]), float(k_v[i]), float(x3[i]), 'realizable')
        if not report.margin_rad_s > 0.0:
            pole = complex(report.poles[0])
            return GuardFinding(float(errors[i]), pole, float(k_p[i]), float(k_v[i]),
                                float(x3[i]))
    return None


def _operating_points(params: EbacParams, reference: float, error_range: float,
                      points: int) -> Tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    errors = np.linspace(-error_range, error_range, points) if error_range > 0 else np.zeros(1)
    k_p = params.kp.value(errors, params.k_pf, params.alpha)
    k_v = params.kv.value(errors, params.k_vf, params.beta)
    with np.errstate(all='ignore'):
        x3 = (reference - errors) / k_p
    return errors, k_p, k_v, x3


def _find_unstable_sampled(model: LoopModel, params: EbacParams, reference: float,
                           error_range: float, points: int, period_s: float,
                           delay_samples: int) -> Optional[GuardFinding]:
    """
    Return the grid point with the largest sampled pole on or outside the unit circle, or None.

    The same grid as the continuous guard; the stacked spectral radii screen it and
    :func:`ebac_ros.core.sampled.analyze_sampled` (hidden modes removed) confirms.
    """
    errors, k_p, k_v, x3 = _operating_points(params, reference, error_range, points)
    usable = np.isfinite(k_p) & np.isfinite(k_v) & np.isfinite(x3)
    worst = np.full(errors.size, math.inf)
    if usable.any():
        worst[usable] = sampled_spectral_radii(model, k_p[usable], k_v[usable],
                                               psi_of(x3[usable]), period_s, delay_samples)
    for i in np.argsort(-worst):
        if worst[i] < 1.0 - 1e-9:
            break
        if not usable[i]:
            return GuardFinding(float(errors[i]), complex(math.nan, math.nan), float(k_p[i]),
                                float(k_v[i]), float(x3[i]), complex(math.nan, math.nan),
                                delay_samples, period_s)
        report = analyze_sampled(model, float(k_p[i]), float(k_v[i]), float(x3[i]), period_s,
                                 delay_samples, with_margin=False)
        if not report.stable:
            return GuardFinding(float(errors[i]), complex(report.poles_s[0]), float(k_p[i]),
                                float(k_v[i]), float(x3[i]), complex(report.poles_z[0]),
                                delay_samples, period_s)
    return None
