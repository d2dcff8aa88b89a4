"""
ebac_analyze's comparisons: a change at one operating point, a run against its own reference.

The bags are written with the synthetic writer from the core's sampled loop. A change's
frozen loop before and after is recomputed here from the gain laws of eq. (8) at the error and
link angle of the bag's own samples; a run's reference is the sampled simulation of its own
configuration, which for these lockstep bags is the very loop that wrote them (so equal to
1e-9), and is not the paper for a physical or tuned run.
"""

import contextlib
import io

from analyze_helpers import analyze_main
from ebac_ros.core import analyze_poles
from ebac_ros.preset import build_controller, build_model, load_preset
from ebac_ros.tools.analysis.analyzer import analyze_bag
from ebac_ros.tools.analysis.output import change_comparisons
from ebac_ros.tools.analysis.synthetic import CONFIG_NODES, RunBagWriter, sampled_run
import pytest

pytestmark = pytest.mark.e2e


def _bag(path, values, run, events=()):
    writer = RunBagWriter(path, build_model(values['joint_sim']), 0.01, chunk_size_bytes=65536)
    writer.configure({n: values[n] for n in CONFIG_NODES})
    writer.write_run(run, events=events)
    writer.close()
    return path


def _frozen(model, params, e, x3):
    k_p = params.kp.value_at(e, params.k_pf, params.alpha)
    k_v = params.kv.value_at(e, params.k_vf, params.beta)
    report = analyze_poles(model, k_p, k_v, x3, 'realizable')
    return {'k_p': k_p, 'k_v': k_v, 'zeta': report.dominant.zeta,
            'wn_rad_s': report.dominant.wn_rad_s,
            'bandwidth_rad_s': report.dominant.bandwidth_rad_s,
            'margin_rad_s': report.margin_rad_s}


def test_a_change_is_compared_at_one_operating_point(tmp_path):
    values = load_preset('paper')
    model, ebac = build_model(values['joint_sim']), build_controller(values['ebac_controller'])
    p80 = ebac.with_changes(k_pf=80.0)
    run = sampled_run(model, ebac, 4.0, 1e-3, params_changes=[(2.0, p80)])
    bag = _bag(tmp_path / 'change.mcap', values, run,
               events=[(2.0, 'ebac_controller', {'k_pf': 80.0})])
    comp, = change_comparisons(analyze_bag(bag))
    assert (comp['before_segment'], comp['after_segment']) == (0, 1)
    # the segments' poles at their own starts (e = 1 before, e ~ 0 after) are not compared
    assert 'zeta_t0' not in comp['metrics'] and 'rise_time_s' in comp['metrics']
    points = {p['at']: p for p in comp['operating_points']}
    assert set(points) == {'change', 'step'}
    k = 2000                                   # the change's sample, t = 2.0 s
    for where, e, x3 in (('change', run.e[k], run.x[k, 2]), ('step', run.e[0], run.x[0, 2])):
        point = points[where]
        assert point['e'] == pytest.approx(float(e), abs=1e-12)
        assert point['x3'] == pytest.approx(float(x3), abs=1e-15)
        for side, params in (('before', ebac), ('after', p80)):
            ref = _frozen(model, params, float(e), float(x3))
            for key, value in ref.items():
                assert point[side][key] == pytest.approx(value, rel=1e-12), (where, side, key)
        assert point['delta']['k_p'] == pytest.approx(
            point['after']['k_p'] - point['before']['k_p'], rel=1e-12)
    # at the step (e = 1) K_p = K_pf (1 + alpha): 210 before, 240 after
    assert points['step']['before']['k_p'] == pytest.approx(210.0)
    assert points['step']['after']['k_p'] == pytest.approx(240.0)


@pytest.mark.parametrize('preset, changes', [('physical', {}), ('paper', {'k_pf': 90.0})])
def test_a_run_is_judged_by_its_own_configurations_simulation(tmp_path, preset, changes):
    values = load_preset(preset)
    values['ebac_controller'].update(changes)
    model, params = build_model(values['joint_sim']), build_controller(values['ebac_controller'])
    # the loop joint_sim runs: its period and its sub-steps (4 in the physical preset)
    run = sampled_run(model, params, 3.0, float(values['joint_sim']['period_s']),
                      substeps=int(values['joint_sim']['substeps']))
    bag = _bag(tmp_path / f'{preset}.mcap', values, run)
    doc, _err = analyze_main(bag, expect=0)
    expected_label = preset if not changes else 'recorded'
    assert doc['preset'] == expected_label
    ref = doc['runs'][0]['reference']
    assert ref['preset'] == expected_label and ref['missing'] == ''
    for key in ('rise_time_s', 'settling_time_s', 'final_value', 'zeta_t0', 'wn_t0_rad_s',
                'bandwidth_t0_rad_s', 'margin_t0_rad_s', 'zeta_t05'):
        assert ref['simulated'][key] is not None, key
        assert ref['recorded'][key] == pytest.approx(ref['simulated'][key], rel=1e-9), key
        assert abs(ref['relative'][key]) < 1e-9, key
    assert ref['recorded']['rise_time_s'] == doc['segments'][0]['rise_time_s']
    # not the paper: its rise time differs from the paper's 0.14 s by more than 10 %
    assert abs(ref['simulated']['rise_time_s'] - 0.14) > 0.014
    from ebac_ros.tools.analyze import main
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(io.StringIO()):
        assert main([str(bag), '--no-report', '--quiet']) == 0
    text = out.getvalue()
    assert f'sampled simulation ({expected_label})' in text and 'case study' not in text


def test_the_paper_preset_keeps_the_paper_table(tmp_path):
    values = load_preset('paper')
    model, params = build_model(values['joint_sim']), build_controller(values['ebac_controller'])
    bag = _bag(tmp_path / 'paper.mcap', values, sampled_run(model, params, 1.0, 1e-3))
    from ebac_ros.tools.analyze import main
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(io.StringIO()):
        assert main([str(bag), '--no-report', '--quiet']) == 0
    assert 'case study' in out.getvalue()
