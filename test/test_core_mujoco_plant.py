"""
The MuJoCo joint against the core plant, under the same held torques (docs/model.md).

MuJoCo integrates the shipped MJCF (config/mujoco/flexible_joint.xml) with RK4 at 0.25 ms and
knows nothing of ``ebac_ros.core``; the reference is eq. (14) of the model the MJCF describes
(:func:`describe_flexible_joint` -> ``model_from_record``), integrated tightly (DOP853, rtol
1e-12) sample by sample with the torque held. joint_sim's simulator (the physical preset's
4 sub-steps) integrates the linear part exactly and holds the residual x3 - sin(x3) over each
sub-step: its error is measured here and bounded from that measurement with margin.

Measured (this file's sequences, 3 s at 1 kHz): MuJoCo vs the tight solution 9.9e-12 rad (chirp),
1.4e-11 rad (steps over the top); joint_sim vs MuJoCo in x3: 1.54e-5 rad (chirp), 3.61e-3 rad
(steps; x4 1.38e-2 rad/s), 4x less at 16 sub-steps (first order in the sub-step).
"""

import subprocess
import sys

from ebac_ros.core import JointSimulator
from ebac_ros.mujoco_plant import (chirp_torque, default_mjcf_path, describe_flexible_joint,
                                   MujocoJoint, MujocoModelError, run_torques)
from ebac_ros.preset import load_preset, model_from_record
import numpy as np
import pytest
from scipy.integrate import solve_ivp

pytestmark = pytest.mark.core

PERIOD_S = 0.001
N = 3000
T_S = np.arange(N) * PERIOD_S
#: A chirp that stays near the bottom, and full-torque steps that swing the link over the top.
SEQUENCES = {
    'chirp': chirp_torque(T_S, 0.3, 0.1, 10.0, N * PERIOD_S),
    'steps': np.where(T_S < 1.0, 1.28, np.where(T_S < 2.0, -1.28, 0.0)),
}
#: Bounds of joint_sim's x3 error against MuJoCo at the preset's 4 sub-steps (measured 1.54e-5
#: and 3.61e-3 rad, docs/model.md), with margin for another platform's libm and MuJoCo build.
JOINT_SIM_X3_BOUND = {'chirp': 3e-5, 'steps': 6e-3}
#: MuJoCo against the tight solution of eq. (14) (measured 1e-11 to 3e-11 rad).
ORACLE_BOUND = 1e-9


def _tight(model, torques, x0=None):
    """Eq. (14) integrated sample by sample with the torque held (rtol 1e-12)."""
    plant = model.plant
    x = np.zeros(4) if x0 is None else np.asarray(x0, dtype=float)
    out = [x.copy()]
    for tau in torques:
        sol = solve_ivp(lambda _t, s, tau=tau: plant.derivative(s, tau), (0.0, PERIOD_S), x,
                        method='DOP853', rtol=1e-12, atol=1e-13)
        x = sol.y[:, -1]
        out.append(x.copy())
    return np.array(out)


def _joint_sim(model, torques, substeps):
    sim = JointSimulator(model, PERIOD_S, substeps)
    out = [sim.x.copy()]
    for tau in torques:
        sim.step(tau)
        out.append(sim.x.copy())
    return np.array(out)


@pytest.fixture(scope='module')
def mujoco_runs():
    """Return the MJCF's described model and, per sequence, MuJoCo's (x1, x3, x2, x4) rows."""
    joint = MujocoJoint(default_mjcf_path(), PERIOD_S, ['motor_joint'])
    model = model_from_record(describe_flexible_joint(joint, 'motor_joint', 'link_joint'))
    runs = {}
    for name, torques in SEQUENCES.items():
        joint.reset()
        runs[name] = run_torques(joint, torques, ['motor_joint', 'link_joint'])
    return model, runs


def test_the_shipped_mjcf_describes_the_physical_preset():
    joint = MujocoJoint(default_mjcf_path(), PERIOD_S, ['motor_joint'])
    record = describe_flexible_joint(joint, 'motor_joint', 'link_joint')
    preset = load_preset('physical')['joint_sim']
    assert record['plant.model'] == 'physical' and record['drive.enabled'] is False
    for key, value in record.items():
        assert value == preset[key], key


@pytest.mark.slow
@pytest.mark.parametrize('name', sorted(SEQUENCES))
def test_mujoco_is_eq_14_of_its_description(mujoco_runs, name):
    model, runs = mujoco_runs
    mj = runs[name]
    ref = _tight(model, SEQUENCES[name])
    # MuJoCo's columns: motor, link angles, then rates; the core state is (x1, x2, x3, x4).
    diff = np.abs(mj - ref[:, [0, 2, 1, 3]]).max(axis=0)
    print(f'\n{name}: MuJoCo vs tight eq. (14): x1 {diff[0]:.2e}, x3 {diff[1]:.2e}, '
          f'x2 {diff[2]:.2e}, x4 {diff[3]:.2e}')
    assert diff[:2].max() < ORACLE_BOUND
    assert diff[2:].max() < 100 * ORACLE_BOUND
    if name == 'steps':
        assert np.abs(ref[:, 2]).max() > np.pi       # the link went over the top


@pytest.mark.parametrize('name', sorted(SEQUENCES))
def test_joint_sim_error_against_mujoco_is_the_held_residual(mujoco_runs, name):
    model, runs = mujoco_runs
    x3_mj = runs[name][:, 1]
    preset_substeps = int(load_preset('physical')['joint_sim']['substeps'])
    err = {n: float(np.abs(_joint_sim(model, SEQUENCES[name], n)[:, 2] - x3_mj).max())
           for n in (preset_substeps, 4 * preset_substeps)}
    print(f'\n{name}: joint_sim vs MuJoCo, max |x3| difference: '
          + ', '.join(f'{n} sub-steps {e:.3g} rad' for n, e in err.items()))
    assert err[preset_substeps] < JOINT_SIM_X3_BOUND[name]
    # Not round-off: the error is the residual held over a sub-step, first order in it.
    assert err[preset_substeps] > 1e3 * ORACLE_BOUND
    assert 3.0 < err[preset_substeps] / err[4 * preset_substeps] < 5.0


def test_a_link_that_is_not_a_rod_is_described_by_coefficients(tmp_path):
    text = default_mjcf_path().read_text().replace(
        'diaginertia="0.000825 0.000825 1e-9"', 'diaginertia="0.002 0.002 1e-9"')
    path = tmp_path / 'heavy.xml'
    path.write_text(text)
    joint = MujocoJoint(path, PERIOD_S, ['motor_joint'])
    record = describe_flexible_joint(joint, 'motor_joint', 'link_joint')
    assert record['plant.model'] == 'coefficients'
    j_l = 0.002 + 0.11 * 0.15 ** 2
    assert record['plant.a5'] == pytest.approx(1.3 / j_l, rel=1e-11)
    assert record['plant.a6'] == pytest.approx(0.11 * 9.81 * 0.15 / j_l, rel=1e-11)
    model = model_from_record(record)
    torques = SEQUENCES['chirp'][:300]
    mj = run_torques(joint, torques, ['motor_joint', 'link_joint'])
    assert np.abs(mj[:, 1] - _tight(model, torques)[:, 2]).max() < ORACLE_BOUND


def test_what_eq_12_cannot_hold_is_refused(tmp_path):
    text = default_mjcf_path().read_text().replace(
        'stiffness="1.3" springref="0"', 'stiffness="1.3" springref="0" damping="0.01"')
    path = tmp_path / 'damped.xml'
    path.write_text(text)
    joint = MujocoJoint(path, PERIOD_S, ['motor_joint'])
    with pytest.raises(MujocoModelError, match='damping'):
        describe_flexible_joint(joint, 'motor_joint', 'link_joint')
    with pytest.raises(MujocoModelError, match='whole number'):
        MujocoJoint(default_mjcf_path(), 0.0011, ['motor_joint'])
    with pytest.raises(MujocoModelError, match='no hinge joint'):
        MujocoJoint(default_mjcf_path(), PERIOD_S, ['arm_motor_joint'])


def test_the_mujoco_plant_imports_nothing_of_the_core():
    code = ('import sys, ebac_ros.mujoco_plant; '
            'print(sorted(m for m in sys.modules if m.startswith("ebac_ros.core")))')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == '[]'
