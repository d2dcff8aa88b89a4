"""
Closed-loop simulation in three modes: reference, sampled, batch.

* reference: the continuous loop with the ideal drive, scipy Radau at tight tolerances;
* sampled: what the ROS system runs, the controller every dt with zero-order hold and the
  realizable loop integrated exactly in between (:class:`JointSimulator`, shared with the
  ``joint_sim`` node, so a lockstep run and this simulation are the same arithmetic);
* batch: the sampled loop for many gain sets at once, vectorised over the sets.
"""

from collections import deque
from dataclasses import dataclass
import math
from typing import Dict, Optional, Sequence, Tuple, Union

from ebac_ros.core.ebac import EbacParams, evaluate, evaluate_sample_or_fixed, solve_error
from ebac_ros.core.errors import EbacValueError, require_choice, require_finite, require_positive
from ebac_ros.core.loop import LoopModel
from ebac_ros.core.metrics import batch_step_metrics
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.integrate import solve_ivp

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class StepProfile:
    """
    A reference step: r = initial before step_time_s, final from it on.

    Parameters
    ----------
    step_time_s, initial, final
        Time of the step and the two levels (output units).

    """

    step_time_s: float = 0.0
    initial: float = 0.0
    final: float = 1.0

    def __post_init__(self) -> None:
        """Validate the profile."""
        require_positive('step_time_s', self.step_time_s, allow_zero=True)
        require_finite('step_initial', self.initial)
        require_finite('step_final', self.final)

    def value(self, t_s: float) -> float:
        """Return r(t)."""
        return self.final if t_s >= self.step_time_s - 1e-12 else self.initial


@dataclass(frozen=True)
class PiecewiseProfile:
    """
    A piecewise-constant reference: r = 0 before the first step, each step's r from its time on.

    Parameters
    ----------
    steps
        ``(time_s, r)`` pairs, in any order (kept sorted).

    """

    steps: Tuple[Tuple[float, float], ...] = ((0.0, 1.0),)

    def __post_init__(self) -> None:
        """Validate and sort the steps."""
        for time_s, r in self.steps:
            require_finite('step time_s', time_s)
            require_finite('step r', r)
        object.__setattr__(self, 'steps', tuple(sorted(self.steps)))

    def value(self, t_s: float) -> float:
        """Return r(t): the last step whose time has come (with StepProfile's tolerance)."""
        r = 0.0
        for time_s, value in self.steps:
            if t_s >= time_s - 1e-12:
                r = value
        return r


class JointSimulator:
    """
    The simulated joint: the realizable loop advanced exactly by one sample per command.

    Parameters
    ----------
    model
        Plant and drive.
    dt_s
        Sample period.
    substeps
        Sub-steps per sample at which the residual d = x3 - sin(x3) is re-sampled.
    x0
        Initial plant state (4,); the drive starts at rest.

    Notes
    -----
    With z = (x, x_d), each sub-step is z <- Phi z + Gamma_v v + Gamma_d d (exact for the
    linear part of eq. (14) and the drive; only d is held over the sub-step).

    """

    def __init__(self, model: LoopModel, dt_s: float, substeps: int = 1,
                 x0: Optional[ArrayLike] = None) -> None:
        self.model = model
        self.disc = model.discretize(dt_s, substeps)
        aug = model.augmented()
        self._c_tau = aug[3]
        self._d_tau = aug[4]
        n = self.disc.phi.shape[0]
        x_init = np.zeros(4) if x0 is None else np.asarray(x0, dtype=float)
        if x_init.shape != (4,) or not np.all(np.isfinite(x_init)):
            raise EbacValueError('initial_state', 'needs 4 finite values (x1, x2, x3, x4)')
        self._z0 = np.concatenate([x_init, np.zeros(n - 4)])
        self.z = self._z0.copy()
        self.step_index = 0

    @property
    def dt_s(self) -> float:
        """Sample period."""
        return self.disc.dt_s

    @property
    def x(self) -> FloatArray:
        """Plant state (x1, x2, x3, x4)."""
        return self.z[:4]

    @property
    def t_s(self) -> float:
        """Time of the current sample."""
        return self.step_index * self.disc.dt_s

    def drive_output(self, v: float) -> float:
        """Return the drive output tau at this sample for command v."""
        return float(self._c_tau @ self.z + self._d_tau * v)

    def reset(self) -> None:
        """Return to the initial state and time 0."""
        self.z = self._z0.copy()
        self.step_index = 0

    def step(self, v: float) -> None:
        """Advance one sample with command ``v`` held (zero-order hold)."""
        disc = self.disc
        z = self.z
        for _ in range(disc.substeps):
            d = z[2] - math.sin(z[2])
            z = disc.phi @ z + disc.gamma_v * v + disc.gamma_d * d
        self.z = z
        self.step_index += 1


@dataclass(frozen=True)
class Run:
    """
    A simulated run: time series sampled at ``t``.

    Attributes
    ----------
    t
        Times (s).
    x
        Plant states (N, 4); NaN for x1, x2 in the ideal reference (the ideal drive moves the
        motor impulsively).
    e, k_p, k_v, u, v, r, y
        The controller's signals at those times.

    """

    t: FloatArray
    x: FloatArray
    e: FloatArray
    k_p: FloatArray
    k_v: FloatArray
    u: FloatArray
    v: FloatArray
    r: FloatArray
    y: FloatArray


def simulate_sampled(model: LoopModel, params: EbacParams, t_end_s: float = 1.0,
                     dt_s: float = 1e-3,
                     profile: Union[StepProfile, PiecewiseProfile] = StepProfile(),
                     substeps: int = 1, x0: Optional[ArrayLike] = None,
                     changes: Sequence[Tuple[int, EbacParams]] = (),
                     command_delay_samples: int = 0, initial_command: float = 0.0) -> Run:
    """
    Simulate the sampled-data loop the ROS nodes run (one controller call per sample).

    Parameters
    ----------
    model, params
        Loop and controller.
    t_end_s, dt_s
        Duration and sample period; samples at k dt for k = 0 .. round(t_end/dt).
    profile
        The reference (a step, or several with :class:`PiecewiseProfile`).
    substeps, x0
        As for :class:`JointSimulator`.
    changes
        ``(k, params)``: the controller's parameters from sample k on (a ``ros2 param set``).
    command_delay_samples
        d >= 0: the plant applies each command d samples after the sample it answers,
        z[k+1] = Phi z[k] + Gamma v[k-d]; over the first d samples it gets
        ``initial_command`` (default 0: the drive at rest). 0 is the lockstep loop.
    initial_command
        The command held in flight before the first one arrives (e.g. the command that holds
        ``x0`` at rest); unused when d = 0.

    Returns
    -------
    Run
        The samples, exactly as the controller saw and computed them (``v`` is the command
        computed at that sample, applied d samples later); a sample whose error equation has
        no real root uses the fixed-gain law, as the controller does
        (:func:`ebac_ros.core.ebac.evaluate_sample_or_fixed`).

    """
    delay = int(command_delay_samples)
    if delay != command_delay_samples or delay < 0:
        raise EbacValueError('command_delay_samples',
                             f'must be an integer >= 0, got {command_delay_samples!r}')
    sim = JointSimulator(model, dt_s, substeps, x0)
    n = int(round(require_positive('t_end_s', t_end_s) / dt_s)) + 1
    held = require_finite('initial_command', initial_command)
    in_flight = deque([held] * delay)    # the commands computed, not applied yet (oldest first)
    names = ('e', 'k_p', 'k_v', 'u', 'v', 'r', 'y')
    cols: Dict[str, FloatArray] = {k: np.empty(n) for k in names}
    t = np.empty(n)
    x = np.empty((n, 4))
    schedule = sorted(changes, key=lambda change: change[0])
    fallback = params.with_changes(law='fixed')
    for k in range(n):
        while schedule and schedule[0][0] <= k:
            params = schedule.pop(0)[1]
            fallback = params.with_changes(law='fixed')
        t[k] = sim.t_s
        x[k] = sim.x
        out, _ = evaluate_sample_or_fixed(params, profile.value(t[k]), sim.x[2], sim.x[3],
                                          fallback)
        for name in cols:
            cols[name][k] = getattr(out, name)
        if delay:
            in_flight.append(float(out.v))
            sim.step(in_flight.popleft())
        else:
            sim.step(float(out.v))
    return Run(t=t, x=x, **cols)


def simulate_reference(model: LoopModel, params: EbacParams, t_end_s: float = 1.0,
                       profile: StepProfile = StepProfile(), t_eval: Optional[ArrayLike] = None,
                       rtol: float = 1e-11, atol: float = 1e-14) -> Run:
    """
    Simulate the continuous loop with the ideal drive (reference mode, scipy Radau).

    Notes
    -----
    The ideal loop of :meth:`LoopModel.ideal_realization`: exact for the nonlinear plant (14)
    with the ideal compensator; the E-BAC law is evaluated continuously, its implicit error
    solved exactly at every evaluation. The reference step is integrated across as two pieces.

    """
    a, b_v, b_d, c3, c4, _ = model.ideal_realization()
    t_end = require_positive('t_end_s', t_end_s)
    grid = np.linspace(0.0, t_end, int(round(t_end / 1e-4)) + 1) if t_eval is None \
        else np.asarray(t_eval, dtype=float)

    def rhs(t_s: float, w: FloatArray, r: float) -> FloatArray:
        x3 = float(c3 @ w)
        out = evaluate(params, r, x3, float(c4 @ w))
        return np.asarray(a @ w + b_v * float(out.v) + b_d * (x3 - math.sin(x3)), dtype=float)

    bounds = sorted({0.0, min(max(profile.step_time_s, 0.0), t_end), t_end})
    w0 = np.zeros(a.shape[0])
    t_parts, w_parts = [], []
    for lo, hi in zip(bounds[:-1], bounds[1:]):
        if hi <= lo:
            continue
        r_piece = profile.value(lo)
        mask = (grid >= lo) & ((grid < hi) | (hi == bounds[-1]))
        # hi is always evaluated: it is where the next piece starts
        t_eval = np.union1d(grid[mask], [hi])
        sol = solve_ivp(rhs, (lo, hi), w0, method='Radau', t_eval=t_eval, rtol=rtol,
                        atol=atol, args=(r_piece,))
        if not sol.success:
            raise EbacValueError('simulate_reference', sol.message)
        keep = np.isin(sol.t, grid[mask])
        t_parts.append(sol.t[keep])
        w_parts.append(sol.y.T[keep])
        w0 = sol.y[:, -1]
    t = np.concatenate(t_parts)
    w = np.concatenate(w_parts)
    x3 = w @ c3
    x4 = w @ c4
    r = np.array([profile.value(tt) for tt in t])
    out = evaluate(params, r, x3, x4)
    x = np.column_stack([np.full_like(x3, np.nan), np.full_like(x3, np.nan), x3, x4])
    return Run(t=t, x=x, e=np.asarray(out.e), k_p=np.asarray(out.k_p),
               k_v=np.asarray(out.k_v), u=np.asarray(out.u), v=np.asarray(out.v),
               r=np.asarray(r, dtype=float), y=np.asarray(out.y))


@dataclass(frozen=True)
class BatchResult:
    """
    Metrics of many gain sets simulated at once.

    Attributes
    ----------
    rise_time_s, settling_time_s, overshoot_pct, final_output
        One entry per gain set; NaN where the implicit error had no real root (``failed``).
    failed
        True where the run left the physical branch of the implicit error equation.

    """

    rise_time_s: FloatArray
    settling_time_s: FloatArray
    overshoot_pct: FloatArray
    final_output: FloatArray
    failed: NDArray[np.bool_]


def _gain_arrays(alpha: ArrayLike, beta: ArrayLike, k_pf: ArrayLike,
                 k_vf: ArrayLike) -> Tuple[FloatArray, ...]:
    arrays = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (alpha, beta, k_pf, k_vf)))
    for name, arr in zip(('alpha', 'beta', 'k_pf', 'k_vf'), arrays):
        if not np.all(np.isfinite(arr)) or np.any(arr < 0) or (name == 'k_pf' and
                                                               np.any(arr <= 0)):
            raise EbacValueError(name, 'every entry must be finite and >= 0 (k_pf > 0)')
    return tuple(np.ravel(arr) for arr in arrays)


def _errors_or_nan(reference: float, x3: FloatArray, k_pf: FloatArray, alpha: FloatArray,
                   base: EbacParams) -> FloatArray:
    """Solve the implicit error for every set; NaN where a set has no real root."""
    if base.kp.name == 'quadratic':
        # the closed form of solve_error, with NaN instead of an exception per failed set
        a = k_pf * alpha * x3
        c = k_pf * x3 - reference
        disc = 1.0 - 4.0 * a * c
        with np.errstate(invalid='ignore'):
            return np.where(disc >= 0.0, -2.0 * c / (1.0 + np.sqrt(np.maximum(disc, 0.0))),
                            np.nan)
    try:
        return solve_error(reference, x3, k_pf, alpha, base.kp)
    except ArithmeticError:
        e = np.empty(x3.shape)
        for i in range(x3.size):
            try:
                e[i] = float(solve_error(reference, x3[i], k_pf[i], alpha[i], base.kp))
            except ArithmeticError:
                e[i] = np.nan
        return e


def simulate_batch(model: LoopModel, base: EbacParams, alpha: ArrayLike, beta: ArrayLike,
                   k_pf: ArrayLike, k_vf: ArrayLike, t_end_s: float = 1.0, dt_s: float = 1e-3,
                   reference: float = 1.0, substeps: int = 1, band: float = 0.02,
                   block_size: int = 2000, mode: str = 'sampled') -> BatchResult:
    """
    Simulate the sampled loop for N gain sets at once (vectorised), unit step at t = 0.

    Parameters
    ----------
    model
        The loop.
    base
        Laws, law kind and effort limit shared by every set.
    alpha, beta, k_pf, k_vf
        Arrays of length N (broadcast).
    t_end_s, dt_s, reference, substeps, band
        Run length, controller period (or RK4 step), step size, sub-steps, settling band.
    block_size
        Sets per block (bounds the memory of the stored outputs).
    mode
        ``'sampled'``: the sampled loop the ROS system runs (ZOH at dt_s, exact in between);
        ``'continuous'``: the continuous ideal loop of the reference mode, classical RK4 with
        step dt_s, the controller evaluated at every stage.

    Returns
    -------
    BatchResult
        Metrics of each set, computed by :func:`batch_step_metrics` on its output.

    Notes
    -----
    Each sample is the same arithmetic as :func:`simulate_sampled` on a matrix of states:
    Z <- Z Phi^T + v Gamma_v^T + d Gamma_d^T. Sets whose error equation loses its real root
    are marked failed and frozen.

    """
    require_choice('mode', mode, ('sampled', 'continuous'))
    flat = list(_gain_arrays(alpha, beta, k_pf, k_vf))
    if mode == 'continuous':
        return _batch_continuous(model, base, flat, t_end_s, dt_s, reference, band, block_size)
    disc = model.discretize(dt_s, substeps)
    phi_t = disc.phi.T.copy()
    n_steps = int(round(require_positive('t_end_s', t_end_s) / dt_s)) + 1
    t = np.arange(n_steps) * dt_s
    kp_law_, kv_law_ = base.kp, base.kv
    results = []
    total = flat[0].size
    for start in range(0, total, block_size):
        sl = slice(start, min(start + block_size, total))
        al, be, kpf, kvf = (arr[sl] for arr in flat)
        m = al.size
        z = np.zeros((m, disc.phi.shape[0]))
        y = np.empty((m, n_steps))
        failed = np.zeros(m, dtype=bool)
        for k in range(n_steps):
            x3 = z[:, 2]
            x4 = z[:, 3]
            e = _errors_or_nan(reference, x3, kpf, al, base)
            failed |= np.isnan(e)
            k_p = kp_law_.value(e, kpf, al)
            k_v = kv_law_.value(e, kvf, be)
            v = np.clip(reference - k_p * x3 - k_v * x4, -base.effort_limit, base.effort_limit)
            v = np.where(failed, 0.0, v)
            y[:, k] = reference - e
            if k + 1 < n_steps:
                for _ in range(disc.substeps):
                    d = z[:, 2] - np.sin(z[:, 2])
                    z = z @ phi_t + np.outer(v, disc.gamma_v) + np.outer(d, disc.gamma_d)
        rise, settle, over = batch_step_metrics(t, np.where(failed[:, None], np.nan, y),
                                                band=band)
        results.append((rise, settle, over, y[:, -1], failed))
    cat = [np.concatenate([r[i] for r in results]) for i in range(5)]
    return BatchResult(rise_time_s=cat[0], settling_time_s=cat[1], overshoot_pct=cat[2],
                       final_output=cat[3], failed=cat[4].astype(bool))


def _batch_continuous(model: LoopModel, base: EbacParams, flat: Sequence[FloatArray],
                      t_end_s: float, h_s: float, reference: float, band: float,
                      block_size: int) -> BatchResult:
    """Classical RK4 of the ideal loop of :func:`simulate_reference` for many sets at once."""
    a, b_v, b_d, c3, c4, _ = model.ideal_realization()
    a_t = a.T.copy()
    c_out = np.column_stack([c3, c4])      # state -> (x3, x4) in one product
    b_in = np.vstack([b_v, b_d])           # (v, d) -> state derivative in one product
    h = require_positive('dt_s', h_s)
    n_steps = int(round(require_positive('t_end_s', t_end_s) / h)) + 1
    t = np.arange(n_steps) * h
    kp_law_, kv_law_ = base.kp, base.kv
    limit = base.effort_limit
    results = []
    total = flat[0].size
    for start in range(0, total, block_size):
        al, be, kpf, kvf = (arr[start:start + block_size] for arr in flat)
        m = al.size
        n = a.shape[0]
        w = np.zeros((m, n))
        y = np.empty((m, n_steps))
        failed = np.zeros(m, dtype=bool)
        inputs = np.empty((m, 2))
        stage = np.empty((m, n))
        acc = np.empty((m, n))
        ks = [np.empty((m, n)) for _ in range(4)]

        def rhs(state: FloatArray, out: FloatArray) -> FloatArray:
            x = state @ c_out
            x3, x4 = x[:, 0], x[:, 1]
            e = _errors_or_nan(reference, x3, kpf, al, base)
            v = reference - kp_law_.value(e, kpf, al) * x3 - kv_law_.value(e, kvf, be) * x4
            if math.isfinite(limit):
                np.clip(v, -limit, limit, out=v)
            inputs[:, 0] = v
            inputs[:, 1] = x3 - np.sin(x3)
            np.matmul(state, a_t, out=out)
            out += inputs @ b_in
            return e

        for k in range(n_steps):
            e = rhs(w, ks[0])
            bad = np.isnan(e)
            if bad.any():
                failed |= bad
                w[bad] = 0.0  # frozen; its metrics are NaN
            y[:, k] = reference - e
            if k + 1 == n_steps:
                break
            for i, frac in ((1, 0.5), (2, 0.5), (3, 1.0)):
                np.multiply(ks[i - 1], frac * h, out=stage)
                stage += w
                rhs(stage, ks[i])
            np.add(ks[1], ks[2], out=acc)
            acc *= 2.0
            acc += ks[0]
            acc += ks[3]
            acc *= h / 6.0
            w += acc
        y[failed] = np.nan
        rise, settle, over = batch_step_metrics(t, y, band=band)
        results.append((rise, settle, over, y[:, -1], failed))
    cat = [np.concatenate([r[i] for r in results]) for i in range(5)]
    return BatchResult(rise_time_s=cat[0], settling_time_s=cat[1], overshoot_pct=cat[2],
                       final_output=cat[3], failed=cat[4].astype(bool))
