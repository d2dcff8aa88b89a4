"""
``ebac_tune --out`` gains, proven: on the live nodes and in the reference mode.

The tuner predicts the metrics of the sampled 1 kHz loop the nodes run, so a lockstep run of
``ebac_demo --params-file`` with the same run length must give them (within 2 %; in fact the
lockstep run equals the sampled simulation to 1e-9). The reference mode (continuous loop,
ideal drive, scipy Radau) is a different loop: it must still meet the constraints, with the
tolerance below.
"""

import json
from pathlib import Path
import subprocess
import sys

from ebac_ros.core import analyze_poles, simulate_reference, simulate_sampled, step_metrics
from ebac_ros.preset import build_controller, build_model, build_profile, load_preset
from ebac_ros.session import plan_session
import numpy as np
import procutil
import pytest
import yaml

pytestmark = pytest.mark.e2e

#: Small budget, fixed seed: the test proves the path, not the optimum.
SETS = 300
SEED = 3
#: The physical joint has a slow mode: 1 s is not enough for its final value (docs/performance).
T_END_S = {'paper': 1.0, 'physical': 3.0}
MAX_OVERSHOOT_PCT = 0.01
#: The reference mode runs the loop continuously, without the 1 kHz zero-order hold and the
#: drive's tau_c filter: a near-critically damped step overshoots a little more there (the
#: paper preset's tuned fixed pair of 300 sets: 0.0062 % sampled, 0.0119 % at 10 kHz, 0.0130 %
#: continuous). Its bound is the constraint plus 0.01 % of the final value, the case study's
#: "no overshoot".
REFERENCE_OVERSHOOT_SLACK_PCT = 0.01
#: Radau tolerances for the re-simulation: the metrics agree with rtol 1e-11 to 1e-5 s and the
#: runs take seconds, not tens of seconds.
REFERENCE_RTOL, REFERENCE_ATOL = 1e-8, 1e-11


def _run(cmd, env, cwd, timeout_s):
    proc = procutil.start_process(cmd, env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                  text=True, cwd=cwd)
    try:
        out, err = proc.communicate(timeout=timeout_s)
    finally:
        procutil.stop_process(proc)
    assert proc.returncode == 0, err
    return out, err


@pytest.fixture(scope='module', params=['paper', 'physical'])
def tuned(request, tmp_path_factory):
    """Run ``ebac_tune --out`` once per preset; return (preset, its JSON, the two files)."""
    preset = request.param
    work = tmp_path_factory.mktemp(f'tune_{preset}')
    env = procutil.with_repo_path(procutil.make_ros_env(work / 'ros_log'))
    out_file = work / f'tuned_{preset}.yaml'
    out, err = _run([sys.executable, '-m', 'ebac_ros.tools.tune', '--preset', preset,
                     '--sets', SETS, '--seed', SEED, '--t-end', T_END_S[preset],
                     '--workers', 2, '--out', out_file, '--json'], env, work, 120)
    assert '/' in err and 'sets' in err       # progress on stderr
    found = json.loads(out)
    assert found['run']['files'] == {'ebac': str(out_file),
                                     'fixed': str(work / f'tuned_{preset}_fixed.yaml')}
    return preset, found, {law: Path(p) for law, p in found['run']['files'].items()}


def test_live_lockstep_run_gives_the_predicted_metrics(tuned, tmp_path):
    preset, found, files = tuned
    env = procutil.with_repo_path(procutil.make_ros_env(tmp_path / 'ros_log'))
    out, err = _run([sys.executable, '-m', 'ebac_ros.tools.demo', '--preset', preset,
                     '--params-file', files['ebac'], '--duration', T_END_S[preset], '--json',
                     '--no-record', '--domain-id', env['ROS_DOMAIN_ID'], '--out',
                     tmp_path / 'out'], env, tmp_path, 240)
    samples = int(round(T_END_S[preset] / 1e-3))
    assert f'running {samples} samples' in err
    live = json.loads(out)
    predicted = found['ebac']
    for key in ('rise_time_s', 'settling_time_s'):
        assert live[key] == pytest.approx(predicted[key], rel=0.02), key
    assert live['overshoot_pct'] <= MAX_OVERSHOOT_PCT
    assert live['margin_t0_rad_s'] > 0


@pytest.mark.parametrize('law', ['ebac', 'fixed'])
def test_params_files_load_in_a_session_and_hold_the_predicted_gains(tuned, law):
    preset, found, files = tuned
    plan = plan_session(preset=preset, mode='lockstep', duration_s=T_END_S[preset],
                        record='false', params_file=str(files[law]))
    assert plan.params_files[-1] == files[law]
    # What the controller loads: the preset, then the file (its values win, as in rcl).
    block = yaml.safe_load(files[law].read_text())['/**/ebac_controller']['ros__parameters']
    assert set(block) <= {'law', 'alpha', 'beta', 'k_pf', 'k_vf'}
    assert all(isinstance(v, float) for k, v in block.items() if k != 'law')
    values = load_preset(preset)
    values['ebac_controller'].update(block)
    params = build_controller(values['ebac_controller'])
    cand = found[law]
    assert params.law == law and params.k_pf == cand['k_pf'] and params.k_vf == cand['k_vf']
    assert params.effort_limit == build_controller(load_preset(preset)['ebac_controller']
                                                   ).effort_limit
    run = simulate_sampled(build_model(values['joint_sim']), params, T_END_S[preset], 1e-3,
                           build_profile(values['ebac_controller']),
                           substeps=int(values['joint_sim']['substeps']))
    m = step_metrics(run.t, run.y)
    assert m.settling_time_s == pytest.approx(cand['settling_time_s'], rel=1e-9)
    assert np.max(np.abs(run.v)) == pytest.approx(cand['peak_effort'], rel=1e-12)


@pytest.mark.parametrize('law', ['ebac', 'fixed'])
def test_reference_mode_meets_the_constraints(tuned, law):
    preset, found, _ = tuned
    values = load_preset(preset)
    model = build_model(values['joint_sim'])
    cand = found[law]
    params = build_controller(values['ebac_controller']).with_changes(
        law=law, alpha=cand['alpha'], beta=cand['beta'], k_pf=cand['k_pf'], k_vf=cand['k_vf'])
    t_end_s = T_END_S[preset]
    run = simulate_reference(model, params, t_end_s, build_profile(values['ebac_controller']),
                             t_eval=np.linspace(0.0, t_end_s, int(round(t_end_s / 1e-3)) + 1),
                             rtol=REFERENCE_RTOL, atol=REFERENCE_ATOL)
    m = step_metrics(run.t, run.y)
    assert m.overshoot_pct <= MAX_OVERSHOOT_PCT + REFERENCE_OVERSHOOT_SLACK_PCT
    # Frozen-time poles of the ideal loop stable at the start, every 50 ms, and at the end.
    for i in list(range(0, len(run.t), 50)) + [len(run.t) - 1]:
        report = analyze_poles(model, run.k_p[i], run.k_v[i], run.x[i, 2], 'ideal')
        assert report.margin_rad_s > 0, (run.t[i], report.poles)
    # The same loop up to sampling: the 10-90 % rise time agrees within 5 %.
    assert m.rise_time_s == pytest.approx(cand['rise_time_s'], rel=0.05)
