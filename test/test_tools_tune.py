"""ebac_tune: the search returns admissible sets, reports both laws honestly, writes params."""

import json

from ebac_ros.core import analyze_poles, EbacParams, simulate_sampled, step_metrics
from ebac_ros.preset import build_controller, build_model, build_profile, load_preset
from ebac_ros.tools import tune
import numpy as np
import pytest
import yaml

pytestmark = pytest.mark.core


def test_tune_finds_admissible_gains_that_reproduce(capsys):
    assert tune.main(['--preset', 'paper', '--sets', '300', '--json']) == 0
    found = json.loads(capsys.readouterr().out)
    model = build_model(load_preset('paper')['joint_sim'])
    for law in ('ebac', 'fixed'):
        cand = found[law]
        assert cand is not None, law
        params = EbacParams(alpha=cand['alpha'], beta=cand['beta'], k_pf=cand['k_pf'],
                            k_vf=cand['k_vf'], law=law)
        run = simulate_sampled(model, params, 1.0, 1e-3)
        m = step_metrics(run.t, run.y)
        # the reported metrics are those of the sampled loop the nodes run
        assert m.settling_time_s == pytest.approx(cand['settling_time_s'], rel=1e-9)
        assert m.overshoot_pct <= 0.01
        assert analyze_poles(model, run.k_p[0], run.k_v[0], 0.0).margin_rad_s > 0


def _setup(preset='paper', **changes):
    values = load_preset(preset)
    base = build_controller(values['ebac_controller']).with_changes(**changes)
    return tune.SearchSetup(model=build_model(values['joint_sim']), base=base,
                            reference=build_profile(values['ebac_controller']).final,
                            t_end_s=0.5, dt_s=1e-3, substeps=int(values['joint_sim']['substeps']),
                            max_overshoot_pct=0.01)


BOX = {'alpha': (0.0, 4.0), 'beta': (0.0, 4.0), 'k_pf': (35.0, 140.0), 'k_vf': (2.75, 11.0)}


def test_two_workers_give_the_results_of_one():
    setup = _setup()
    draws = {law: tune.draw_sets(BOX, 120, law, seed=5) for law in tune.LAWS}
    seen = []
    one = tune.simulate_sets(setup, draws, workers=1)
    two = tune.simulate_sets(setup, draws, workers=2,
                             progress=lambda law, done, total: seen.append((law, done, total)))
    for law in tune.LAWS:
        for field in ('rise_time_s', 'settling_time_s', 'overshoot_pct', 'final_output'):
            np.testing.assert_allclose(getattr(two[law], field), getattr(one[law], field),
                                       rtol=1e-12, equal_nan=True)
        assert tune.select(setup, law, draws[law], one[law]) == \
            tune.select(setup, law, draws[law], two[law])
    # progress after every chunk, ending with every set of both laws
    assert {(law, 120, 120) for law in tune.LAWS} <= set(seen)


def test_the_search_runs_the_loop_with_the_presets_effort_limit():
    # v(0) = r = 1 for every set: a limit of 0.5 clips the start of every run
    limited = _setup(effort_limit=0.5)
    free = _setup()
    draws = {'ebac': tune.draw_sets(BOX, 60, 'ebac', seed=1)}
    a = tune.simulate_sets(limited, draws)['ebac']
    b = tune.simulate_sets(free, draws)['ebac']
    assert not np.allclose(a.rise_time_s, b.rise_time_s, equal_nan=True)
    cand = tune.select(limited, 'ebac', draws['ebac'], a)
    assert cand is not None and cand.peak_effort == pytest.approx(0.5)
    run = simulate_sampled(limited.model, cand.params(limited.base), limited.t_end_s, 1e-3)
    assert step_metrics(run.t, run.y).settling_time_s == \
        pytest.approx(cand.settling_time_s, rel=1e-9)


def test_physical_preset_searches_with_its_torque_limit():
    setup = _setup('physical')
    assert setup.base.effort_limit == 1.28
    assert setup.reference == 0.8


def test_out_writes_a_params_file_per_law(tmp_path, capsys):
    out = tmp_path / 'gains.yaml'
    assert tune.main(['--preset', 'paper', '--sets', '200', '--t-end', '0.5', '--workers', '1',
                      '--out', str(out), '--json']) == 0
    found = json.loads(capsys.readouterr().out)
    assert found['run']['files'] == {'ebac': str(out), 'fixed': str(tmp_path / 'gains_fixed.yaml')}
    for law, path in found['run']['files'].items():
        text = open(path).read()
        assert text.startswith('# ') and '--duration 0.5' in text
        block = yaml.safe_load(text)['/**/ebac_controller']['ros__parameters']
        assert block['law'] == law
        # full precision: the file holds exactly the gains whose metrics were predicted
        for key in ('k_pf', 'k_vf') + (('alpha', 'beta') if law == 'ebac' else ()):
            assert block[key] == found[law][key]
        # the preset loader (and so plan_session, the launch file) accepts it
        assert load_preset(path)['ebac_controller']['law'] == law


def test_out_needs_a_yaml_file(tmp_path):
    with pytest.raises(SystemExit):
        tune.main(['--sets', '10', '--out', str(tmp_path / 'gains.txt')])
