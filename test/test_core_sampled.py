"""
The sampled loop with a command delay: poles, delay margin, the delayed simulation, the guard.

Oracles: LoopModel.discretize (the simulated joint's own ZOH), python-control's c2d/feedback,
the delay margin's definition (one eigenvalue problem per delay), and simulate_sampled itself
run with the delay: the smallest delay whose step does not settle.
"""

import math

import control
from ebac_ros.core import (analyze_poles, EbacParams, JointSimulator, simulate_sampled,
                           StepProfile)
from ebac_ros.core.errors import EbacValueError
from ebac_ros.core.guard import find_unstable_point
from ebac_ros.core.sampled import (_scan_margin, analyze_sampled, delay_margin,
                                   delayed_closed_loop, frozen_zoh, measured_delay_samples,
                                   sampled_spectral_radii)
from ebac_ros.core.step_margin import settles, step_delay_margin
from ebac_ros.preset import build_controller, build_model, build_profile, load_preset
import numpy as np
import pytest

pytestmark = pytest.mark.core

T_S = 1e-3


@pytest.fixture(scope='module')
def presets():
    out = {}
    for name in ('paper', 'physical'):
        values = load_preset(name)
        out[name] = (build_model(values['joint_sim']), build_controller(values['ebac_controller']),
                     build_profile(values['ebac_controller']), values['joint_sim'])
    return out


def _gain_row(n, k_p, k_v):
    row = np.zeros(n)
    row[2], row[3] = k_p, k_v
    return row


def _window_ptp(y, windows=5):
    size = len(y) // windows
    return [float(np.ptp(y[i * size:(i + 1) * size])) for i in range(windows)]


def _unstable(y, r, growth):
    """
    Return whether a run did not settle: not finite, beyond 10 |r|, or an envelope that grows.

    The peak-to-peak of the last fifth of the run against the fifth before it: ``growth`` 0.5
    for a step (a sustained or growing swing), 1.0 for a small-signal run (linear growth).
    """
    if not np.all(np.isfinite(y)) or np.max(np.abs(y)) > 10.0 * abs(r):
        return True
    ptp = _window_ptp(y)
    return ptp[-1] > 1e-9 * abs(r) and ptp[-1] >= growth * ptp[-2]


def _first_unstable(is_unstable, lo, hi):
    """Return the smallest d in (lo, hi] with is_unstable(d), given lo stable and hi not."""
    assert not is_unstable(lo) and is_unstable(hi)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (lo, mid) if is_unstable(mid) else (mid, hi)
    return hi


def _final_point(model, params, profile, substeps, t_end_s=5.0):
    return simulate_sampled(model, params, t_end_s, T_S, profile, substeps)


# -- the poles ---------------------------------------------------------------------------------

@pytest.mark.parametrize('name,k_p,k_v', [('paper', 70.0, 5.5), ('paper', 210.0, 2.02),
                                          ('physical', 0.5, 0.0083), ('physical', 1.4, 0.0)])
def test_lockstep_poles_are_the_eigenvalues_of_the_discretized_closed_loop(
        presets, name, k_p, k_v):
    model = presets[name][0]
    disc = model.discretize(T_S)
    closed = disc.phi - np.outer(disc.gamma_v, _gain_row(disc.phi.shape[0], k_p, k_v))
    expected = np.linalg.eigvals(closed)
    rep = analyze_sampled(model, k_p, k_v, 0.0, T_S)
    hidden = np.exp(model.hidden_modes(1.0) * T_S)
    np.testing.assert_allclose(rep.hidden_z, hidden)
    assert len(rep.poles_z) == len(expected) - len(hidden)
    for p in rep.poles_z:
        assert np.min(np.abs(expected - p)) <= 1e-7    # a close real pair: 1e-9 sensitive
    assert rep.spectral_radius == pytest.approx(np.max(np.abs(rep.poles_z)))
    assert rep.stable == (rep.spectral_radius < 1.0)
    np.testing.assert_allclose(np.exp(rep.poles_s * T_S), rep.poles_z, atol=1e-12)


@pytest.mark.parametrize('name,k_p,k_v,x3', [('paper', 70.0, 5.5, 0.3), ('paper', 150.0, 4.0, 0.0),
                                             ('physical', 0.5, 0.0083, 1.2)])
def test_s_equivalents_approach_the_continuous_poles_as_the_period_shrinks(
        presets, name, k_p, k_v, x3):
    model = presets[name][0]
    continuous = analyze_poles(model, k_p, k_v, x3).poles
    slow = continuous[np.abs(continuous) < 1e3]      # the filter's poles are at -1e5
    errors = []
    # O(T) convergence; much below 1e-4 s the rounding of eig near z = 1, amplified by 1/T in
    # log(z)/T, takes over for the paper's slow near-cancelled pair
    for period in (1e-3, 3e-4, 1e-4):
        s_poles = analyze_sampled(model, k_p, k_v, x3, period, with_margin=False).poles_s
        errors.append(max(float(np.min(np.abs(s_poles - p))) / abs(p) for p in slow))
    assert errors[0] > errors[1] > errors[2]
    assert errors[2] < 5e-3


@pytest.mark.parametrize('delay', [0, 1, 2])
def test_poles_equal_python_control_c2d_with_a_delay(presets, delay):
    model = presets['paper'][0]
    k_p, k_v, x3 = 120.0, 3.0, 0.2
    psi_value = math.sin(x3) / x3
    a = model.frozen_matrix(psi_value)
    b = model.augmented()[1].reshape(-1, 1)
    feedback_gain = _gain_row(a.shape[0], k_p, k_v).reshape(1, -1)
    loop = control.c2d(control.ss(a, b, feedback_gain, [[0.0]]), T_S, 'zoh')
    if delay:
        loop = control.series(control.ss(control.tf([1.0], [1.0] + [0.0] * delay, T_S)), loop)
    expected = control.poles(control.feedback(loop, 1))
    rep = analyze_sampled(model, k_p, k_v, x3, T_S, delay)
    assert rep.delay_samples == delay
    assert len(rep.poles_z) == len(expected) - len(rep.hidden_z)   # hidden: only at psi = 1
    for p in rep.poles_z:
        assert np.min(np.abs(expected - p)) <= 1e-6
    if not delay:
        phi, gamma = frozen_zoh(model, psi_value, T_S)
        np.testing.assert_allclose(phi, loop.A, atol=1e-9)
        np.testing.assert_allclose(gamma, loop.B[:, 0], atol=1e-12)


def test_batched_radii_equal_the_single_analysis(presets):
    model = presets['paper'][0]
    k_p = np.array([70.0, 120.0, 210.0])
    k_v = np.array([5.5, 3.0, 2.02])
    x3 = np.array([0.0, 0.3, -1.0])
    for delay in (0, 3):
        radii = sampled_spectral_radii(model, k_p, k_v, np.sin(x3 + 1e-300) / (x3 + 1e-300),
                                       T_S, delay)
        for i in range(3):
            full = np.linalg.eigvals(delayed_closed_loop(
                *frozen_zoh(model, math.sin(x3[i] + 1e-300) / (x3[i] + 1e-300), T_S),
                k_p[i], k_v[i], delay))
            assert radii[i] == pytest.approx(np.max(np.abs(full)), rel=1e-12)


# -- the delay margin --------------------------------------------------------------------------

@pytest.mark.parametrize('name,k_p,k_v,x3', [
    ('paper', 70.0, 5.5, 0.0), ('paper', 210.0, 2.02, 0.004), ('paper', 120.0, 3.0, -1.0),
    ('paper', 70.0, 1.0, 0.5), ('physical', 1.0, 0.0005, 1.4), ('physical', 0.9, 0.001, 0.1)])
def test_delay_margin_is_the_first_unstable_delay_by_definition(presets, name, k_p, k_v, x3):
    model = presets[name][0]
    rep = analyze_sampled(model, k_p, k_v, x3, T_S)
    phi, gamma = frozen_zoh(model, math.sin(x3) / x3 if x3 else 1.0, T_S)
    assert rep.delay_margin_samples == _scan_margin(phi, gamma, k_p, k_v, rep.hidden_z, 0, 120)
    assert rep.delay_margin_s == pytest.approx(rep.delay_margin_samples * T_S)
    d = int(rep.delay_margin_samples)
    assert analyze_sampled(model, k_p, k_v, x3, T_S, d, with_margin=False).spectral_radius >= 1
    if d:
        assert analyze_sampled(model, k_p, k_v, x3, T_S, d - 1, with_margin=False).stable


def test_delay_margin_is_zero_for_an_unstable_lockstep_loop_and_inf_beyond_the_cap(presets):
    model = presets['paper'][0]
    assert analyze_sampled(model, 40.0, 0.0, 0.0, T_S).delay_margin_samples == 0.0
    capped = analyze_sampled(model, 70.0, 5.5, 0.0, T_S, margin_cap_samples=10)
    assert capped.delay_margin_samples == math.inf and capped.delay_margin_s == math.inf
    # |L| < 1 on the whole circle (a small loop gain): no delay destabilizes it
    phi, gamma = frozen_zoh(model, 1.0, T_S)
    assert delay_margin(phi, gamma, 0.01, 0.0, np.exp(model.hidden_modes() * T_S)) == math.inf


def test_invalid_delays_raise(presets):
    model, params = presets['paper'][0], presets['paper'][1]
    for bad in (-1, 1.5):
        with pytest.raises(EbacValueError):
            analyze_sampled(model, 70.0, 5.5, 0.0, T_S, bad)
        with pytest.raises(EbacValueError):
            simulate_sampled(model, params, 0.01, T_S, command_delay_samples=bad)
    with pytest.raises(EbacValueError):
        analyze_sampled(model, 70.0, 5.5, 0.0, 0.0)
    with pytest.raises(EbacValueError):
        find_unstable_point(model, params, 1.0, 1.0, delay_samples=2)


# -- the delayed simulation --------------------------------------------------------------------

def test_delay_zero_is_the_lockstep_run_and_a_delay_shifts_the_commands(presets):
    model, params = presets['paper'][0], presets['paper'][1]
    lockstep = simulate_sampled(model, params, 0.2, T_S)
    zero = simulate_sampled(model, params, 0.2, T_S, command_delay_samples=0)
    for field in ('x', 'e', 'v', 'y'):
        assert np.array_equal(getattr(lockstep, field), getattr(zero, field))
    delayed = simulate_sampled(model, params, 0.05, T_S, command_delay_samples=3,
                               initial_command=0.25)
    # replay: the plant's input at sample k is the command of sample k - 3 (0.25 before)
    sim = JointSimulator(model, T_S)
    applied = [0.25] * 3 + list(delayed.v)
    for k in range(len(delayed.t)):
        np.testing.assert_array_equal(sim.x, delayed.x[k])
        sim.step(applied[k])


# -- the delay sweep: prediction against simulation ----------------------------------------------

@pytest.mark.slow
def test_paper_step_goes_unstable_at_the_predicted_delay_margin(presets):
    model, params, profile, values = presets['paper']
    final = _final_point(model, params, profile, values['substeps'])
    predicted = analyze_sampled(model, final.k_p[-1], final.k_v[-1], final.x[-1, 2],
                                T_S).delay_margin_samples
    assert predicted == 23.0

    def unstable(d):
        run = simulate_sampled(model, params, 10.0, T_S, profile, values['substeps'],
                               command_delay_samples=d)
        return _unstable(run.y, profile.final, 0.5)

    onset = next(d for d in range(15, 40) if unstable(d))
    assert onset == 23
    assert abs(onset - predicted) <= 1
    # The step margin (the monitor's search) finds the onset of this linear scan.
    assert step_delay_margin(model, params, profile, T_S, values['substeps'], 10.0,
                             1000) == onset


def _linearized_margin(model, params, run):
    """
    Return the delay margin of the loop linearized at the run's final rest point.

    The frozen point uses psi = sin(x3)/x3 and K_p(e); the tangent uses cos(x3) and the
    controller's true slope dv/dx3 = -K_p / (1 + K_p'(e) x3) (the implicit error moves with
    x3; quadratic law K_p' = 2 K_pf alpha e). The two agree as e, x3 -> 0.
    """
    e, x3, k_p, k_v = run.e[-1], run.x[-1, 2], run.k_p[-1], run.k_v[-1]
    slope = 2.0 * params.k_pf * params.alpha * e
    phi, gamma = frozen_zoh(model, math.cos(x3), T_S)
    hidden = np.exp(model.hidden_modes(math.cos(x3)) * T_S)
    return delay_margin(phi, gamma, k_p / (1.0 + slope * x3), k_v, hidden)


@pytest.mark.slow
def test_physical_delay_margins_frozen_linearized_and_simulated(presets):
    model, params, profile, values = presets['physical']
    sub = values['substeps']
    final = _final_point(model, params, profile, sub)
    frozen = analyze_sampled(model, final.k_p[-1], final.k_v[-1], final.x[-1, 2],
                             T_S).delay_margin_samples
    tangent = _linearized_margin(model, params, final)
    assert (frozen, tangent) == (244.0, 342.0)
    # small signal: from rest at the final point, the command that holds it in flight
    x0 = final.x[-1].copy()
    x0[2] += 1e-3
    hold = StepProfile(0.0, profile.final, profile.final)

    def small_unstable(d):
        run = simulate_sampled(model, params, 10.0, T_S, hold, sub, x0=x0,
                               command_delay_samples=d, initial_command=float(final.v[-1]))
        return _unstable(run.y - final.y[-1], 1e-3, 1.0)

    assert abs(_first_unstable(small_unstable, 300, 380) - tangent) <= 1

    # the preset's step: its swing leaves the rest point's basin well before either margin
    def step_unstable(d):
        run = simulate_sampled(model, params, 20.0, T_S, profile, sub, command_delay_samples=d)
        return _unstable(run.y, profile.final, 0.5)

    onset = _first_unstable(step_unstable, 200, 244)
    assert onset == 222
    assert onset < frozen < tangent
    # Where the frozen margins miss, the step margin (the monitor's search) is the onset.
    assert step_delay_margin(model, params, profile, T_S, sub, 20.0, 1000) == onset


def test_settles_tells_a_decaying_swing_from_a_sustained_or_growing_one():
    t = np.arange(5000) * 1e-3
    decaying = 1.0 - np.exp(-3.0 * t) * np.cos(20.0 * t)
    sustained = 1.0 + 0.2 * np.sin(20.0 * t)
    growing = 1.0 + 1e-3 * np.exp(0.5 * t) * np.sin(20.0 * t)
    assert settles(decaying, 1.0) and settles(np.ones(5000), 1.0)
    assert not settles(sustained, 1.0) and not settles(growing, 1.0)
    assert _unstable(decaying, 1.0, 0.5) != settles(decaying, 1.0)
    assert not settles(np.r_[decaying[:-1], np.nan], 1.0)
    assert not settles(decaying * 11.0, 1.0)


# -- the guard on the sampled loop ---------------------------------------------------------------

@pytest.mark.slow
def test_sampled_guard_refuses_exactly_the_delays_whose_simulation_does_not_settle(presets):
    model = presets['paper'][0]
    fixed = EbacParams(k_pf=70.0, k_vf=5.5, law='fixed')
    assert analyze_sampled(model, 70.0, 5.5, 0.0, T_S).delay_margin_samples == 23.0
    for d in (21, 22, 23, 24):
        finding = find_unstable_point(model, fixed, 1.0, 1.0, period_s=T_S, delay_samples=d)
        run = simulate_sampled(model, fixed, 10.0, T_S, StepProfile(), command_delay_samples=d)
        assert (finding is not None) == _unstable(run.y, 1.0, 1.0) == (d >= 23), d
    assert find_unstable_point(model, fixed, 1.0, 1.0) is None      # continuous: stable


@pytest.mark.slow
def test_kpf_40_without_velocity_gain_is_unstable_only_in_the_sampled_loop(presets):
    model = presets['paper'][0]
    params = EbacParams(alpha=3.0, beta=2.0, k_pf=40.0, k_vf=0.0)
    step = StepProfile(0.0, 0.0, 0.5)
    # continuous: every frozen pole is left of the axis (-0.085 +/- j20.25 at e = 0) ...
    assert find_unstable_point(model, params, 0.5, 0.5) is None
    margin = analyze_poles(model, 40.0, 0.0, 0.5 / 40.0).margin_rad_s
    assert margin == pytest.approx(0.0848, abs=1e-3)
    # ... but the hold's half-sample lag alone puts the pair outside the unit circle
    for d in (0, 1, 2):
        finding = find_unstable_point(model, params, 0.5, 0.5, period_s=T_S, delay_samples=d)
        assert finding is not None and abs(finding.pole_z) > 1.0 and finding.pole.real > 0.0
        run = simulate_sampled(model, params, 10.0, T_S, step, command_delay_samples=d)
        assert _unstable(run.y, 0.5, 1.0)
    text = find_unstable_point(model, params, 0.5, 0.5, period_s=T_S,
                               delay_samples=2).describe()
    assert 'command delay of 2 samples (0.002 s' in text and 'z = ' in text and 's = ' in text
    # the lockstep loop at the run's end is unstable: no delay is safe
    rep = analyze_sampled(model, 40.0, 0.0, 0.0, T_S)
    assert not rep.stable and rep.delay_margin_samples == 0.0


def test_continuous_guard_finding_text_is_unchanged(presets):
    model = presets['paper'][0]
    unsafe = EbacParams(k_pf=70.0, k_vf=0.0, alpha=2.0, beta=1.0)
    finding = find_unstable_point(model, unsafe, 1.0, 1.0)
    if finding is not None:
        assert finding.period_s is None and finding.pole_z is None
        assert finding.describe().startswith('at e = ') and 'z = ' not in finding.describe()


def test_the_measured_delay_is_the_p99_state_age_in_whole_periods():
    ages = [0.0004] * 990 + [0.0031] * 10          # p99 is the first of the ten late ones
    assert measured_delay_samples(ages, 1e-3) == 3
    assert measured_delay_samples(ages[:991], 1e-3) == 0
    assert measured_delay_samples([0.002, math.nan], 1e-3) == 2   # NaN ages are left out
    assert measured_delay_samples([], 1e-3) == 0
    assert measured_delay_samples([], 1e-3, floor_s=0.0105) == 10
    assert measured_delay_samples([0.003], 1e-3) == 3               # exactly 3 periods
