"""
ebac_analyze on bags written as the nodes publish: against ebac_reproduce and segment_metrics.

The bags come from the core's sampled loop (``simulate_sampled`` of the paper preset, which is
what a lockstep run computes) and are serialized with rclpy (see analyze_helpers.py), so the
bag's numbers must reproduce ``ebac_reproduce --mode sampled`` and the monitor's poles must be
recomputed exactly.
"""

import json
import math

from analyze_helpers import (analyze_cli, assert_close, NODES, reproduce_sampled_json,
                             RESULT_KEYS, run_tool, write_bag)
from ebac_ros.core import segment_metrics, simulate_sampled, step_metrics
from ebac_ros.preset import build_controller, build_model, load_preset
from ebac_ros.tools.analysis.analyzer import AnalysisOptions, analyze_bag
from ebac_ros.tools.analysis.output import bag_dict
from ebac_ros.tools.analysis.synthetic import sampled_run
import numpy as np
import pytest

pytestmark = pytest.mark.e2e

VALUES = load_preset('paper')
MODEL = build_model(VALUES['joint_sim'])
EBAC = build_controller(VALUES['ebac_controller'])
METRIC_FIELDS = ('step_time_s', 'initial_value', 'final_value', 'reference', 'rise_time_s',
                 'settling_time_s', 'overshoot_pct', 'peak_value', 'peak_time_s',
                 'steady_state_error')


@pytest.fixture(scope='module')
def paper_run():
    return simulate_sampled(MODEL, EBAC, 1.0, 1e-3)


@pytest.fixture(scope='module')
def reproduce_json(tmp_path_factory):
    return reproduce_sampled_json(tmp_path_factory.mktemp('reproduce'))


def assert_metrics_equal(segment, reference, rtol=1e-9):
    for name in METRIC_FIELDS:
        ours, ref = segment[name], getattr(reference, name)
        if math.isnan(ref):
            assert math.isnan(ours), name
        else:
            # times come from integer-ns stamps in the bag: equal to ~1e-15 s
            assert abs(ours - ref) <= rtol * max(abs(ref), 1.0), (name, ours, ref)


@pytest.mark.parametrize('trim', [True, False], ids=['recorded_length', 'rclpy_padded'])
def test_json_equals_reproduce_sampled(tmp_path, paper_run, reproduce_json, trim):
    bag = write_bag(tmp_path / 'paper.mcap', paper_run, MODEL, VALUES, trim=trim)
    doc, _err = analyze_cli(tmp_path, bag)
    for key in RESULT_KEYS:
        assert_close(doc[key], reproduce_json[key], 1e-6, key)
    assert doc['mode'] == 'sampled' and doc['preset'] == 'paper' and doc['source'] == 'bag'
    check = doc['pole_check']
    assert check['checked'] == check['monitor_messages'] == 101
    assert check['max_relative_difference'] < 1e-9
    assert check['dominant_checked'] == 101 and check['dominant_max_relative_difference'] < 1e-9
    assert check['unpaired'] == 0 and check['mismatches'] == 0
    assert {n: v['source'] for n, v in doc['config']['nodes'].items()} == \
        dict.fromkeys(NODES, 'config topic')
    assert doc['problems'] == [] and doc['complete'] is True
    assert doc['integrity']['damage'] == [] and doc['integrity']['missing_messages'] == {}
    assert len(doc['segments']) == 1 and doc['segments'][0]['samples'] == 1001
    report = tmp_path / 'report'
    assert (report / 'report.md').is_file() and (report / 'report.json').is_file()
    pngs = sorted(p.name for p in report.glob('*.png'))
    assert pngs == ['paper_fig10_response.png', 'paper_fig11a_poles.png',
                    'paper_fig12_bandwidth.png', 'paper_fig13_damping.png', 'paper_gains.png']
    full = json.loads((report / 'report.json').read_text())
    assert_close({k: full[k] for k in RESULT_KEYS}, {k: doc[k] for k in RESULT_KEYS}, 0.0)
    assert len(full['trajectories']['paper']['monitor']['zeta']) == 101


def test_two_steps_give_two_segments_with_segment_metrics(tmp_path):
    run = sampled_run(MODEL, EBAC, 3.0, 1e-3, steps=[(0.0, 1.0), (1.5, 2.0)])
    bag = write_bag(tmp_path / 'two.mcap', run, MODEL, VALUES)
    result = analyze_bag(bag)
    doc = bag_dict(result)
    reference = segment_metrics(run.t, run.y, run.r)
    assert len(reference) == 2 and len(doc['segments']) == 2
    for segment, ref in zip(doc['segments'], reference):
        assert_metrics_equal(segment, ref)
    assert doc['segments'][1]['step_time_s'] == pytest.approx(1.5, abs=1e-12)
    assert doc['segments'][1]['initial_value'] == pytest.approx(float(run.y[1499]), rel=1e-15)
    # the second segment's poles: recomputed 0 and 0.5 s after its step
    assert doc['segments'][1]['pole_times_after_step_s'] == pytest.approx([0.0, 0.5])
    assert doc['pole_check']['max_relative_difference'] < 1e-9


def test_max_segment_s_bounds_each_segment(tmp_path):
    run = sampled_run(MODEL, EBAC, 3.0, 1e-3, steps=[(0.0, 1.0), (1.5, 2.0)])
    bag = write_bag(tmp_path / 'two.mcap', run, MODEL, VALUES)
    result = analyze_bag(bag, AnalysisOptions(max_segment_s=0.4))
    assert [s.samples for s in result.segments] == [401, 401]
    assert all(s.truncated for s in result.segments)
    refs = []
    for seg, start in zip(result.segments, (0, 1500)):
        part = slice(start, start + 401)
        y0 = 0.0 if start == 0 else float(run.y[start - 1])
        refs.append(step_metrics(run.t[part], run.y[part], initial_value=y0,
                                 reference=float(run.r[start])))
    # the first step settles at 0.267 s, 0.133 s before the cut: given
    first, second = result.segments
    assert first.metrics.settling_time_s == pytest.approx(refs[0].settling_time_s, rel=1e-9)
    assert first.metrics.final_value == refs[0].final_value
    # the second settles at 0.337 s, less than min_hold_s (0.1 s) before the cut: absent
    assert 0.3 < refs[1].settling_time_s < 0.4 - 0.1 + 0.04
    assert math.isnan(second.metrics.settling_time_s)
    assert math.isnan(second.metrics.final_value)
    assert any('not in the band for 0.1 s' in m for m in second.missing)


def test_gain_change_ends_a_segment_at_its_sample_time(tmp_path):
    # k_vf 5.5 -> 3.0 accepted at t = 1 s, then a step at 2 s: three segments
    changed = EBAC.with_changes(k_vf=3.0)
    run = sampled_run(MODEL, EBAC, 3.0, 1e-3, steps=[(0.0, 1.0), (2.0, 2.0)],
                      params_changes=[(1.0, changed)])
    bag = write_bag(tmp_path / 'change.mcap', run, MODEL, VALUES,
                    events=[(1.0, 'ebac_controller', {'k_vf': 3.0})])
    doc, _err = analyze_cli(tmp_path, bag)
    change, = doc['config_changes']
    assert (change['node'], change['sequence']) == ('ebac_controller', 1)
    assert change['changed'] == {'k_vf': {'old': 5.5, 'new': 3.0}}
    assert change['sample_time_s'] == pytest.approx(1.0, abs=1e-12)
    segments = doc['segments']
    assert [(s['kind'], s['end']) for s in segments] == \
        [('step', 'change'), ('change', 'step'), ('step', 'end')]
    reference = segment_metrics(run.t, run.y, run.r, steps=[0, 1000, 2000])
    assert_metrics_equal(segments[0], reference[0])
    assert_metrics_equal(segments[2], reference[2])
    # a gain change is no step: no rise time, no overshoot
    assert segments[1]['rise_time_s'] is None and segments[1]['overshoot_pct'] is None
    assert segments[1]['final_value'] == pytest.approx(float(run.y[1999]), rel=1e-15)
    assert [s['controller']['k_vf'] for s in segments] == [5.5, 3.0, 3.0]
    assert [s['config_sequence'] for s in segments] == [0, 1, 1]
    comparison, = doc['change_comparisons']
    assert comparison['before_segment'] == 0 and comparison['after_segment'] == 1
    assert comparison['time_s'] == pytest.approx(1.0)
    # the monitor's poles (from the run's own gains) still match after the change
    assert doc['pole_check']['max_relative_difference'] < 1e-9
    md = (tmp_path / 'report' / 'report.md').read_text()
    assert 'k_vf' in md and 'At sample time 1 s' in md
    assert (tmp_path / 'report' / 'change_fig10_response.png').is_file()


def test_two_bags_side_by_side(tmp_path, paper_run):
    fixed = EBAC.with_changes(law='fixed')
    fixed_run = simulate_sampled(MODEL, fixed, 1.0, 1e-3)
    fixed_values = {node: dict(VALUES[node]) for node in NODES}
    fixed_values['ebac_controller']['law'] = 'fixed'
    a = write_bag(tmp_path / 'ebac.mcap', paper_run, MODEL, VALUES)
    b = write_bag(tmp_path / 'fixed.mcap', fixed_run, MODEL, fixed_values)
    doc, _err = analyze_cli(tmp_path, a, b)
    comp = doc['comparison']
    assert comp['bags'] == ['ebac', 'fixed']
    assert [c['law'] for c in comp['controllers']] == ['ebac', 'fixed']
    rows = {(r['segment'], r['metric']): r['values'] for r in comp['rows']}
    for key in ('rise_time_s', 'settling_time_s', 'overshoot_pct', 'final_value'):
        ours = rows[(0, key)]
        refs = [getattr(step_metrics(r.t, r.y), key) for r in (paper_run, fixed_run)]
        assert ours == pytest.approx(refs, rel=1e-9)
    # docs/model.md: the fixed final gains settle faster than the E-BAC on this loop
    assert rows[(0, 'settling_time_s')][1] < rows[(0, 'settling_time_s')][0]
    assert [bag['label'] for bag in doc['bags']] == ['ebac', 'fixed']
    assert doc['rise_time_s'] == doc['bags'][0]['rise_time_s']
    md = (tmp_path / 'report' / 'report.md').read_text()
    assert '## Comparison' in md and '`ebac`' in md and '`fixed`' in md
    assert (tmp_path / 'report' / 'comparison_fig10_response.png').is_file()


def test_without_config_topics_the_model_is_missing_not_assumed(tmp_path, paper_run,
                                                                reproduce_json):
    bag = write_bag(tmp_path / 'old.mcap', paper_run, MODEL, values=None)
    doc, err = analyze_cli(tmp_path, bag, expect=1)
    assert {n: v['source'] for n, v in doc['config']['nodes'].items()} == \
        dict.fromkeys(NODES, 'missing')
    assert any('no /joint_sim/config' in p for p in doc['problems'])
    # the problems are results: in the JSON on stdout, not printed again on stderr
    assert 'no /joint_sim/config' not in err and doc['preset'] == 'unknown'
    # the step metrics need only y and r: exact; the poles need the model: absent
    for key in ('rise_time_s', 'settling_time_s', 'overshoot_pct', 'final_output'):
        assert_close(doc[key], reproduce_json[key], 1e-9, key)
    assert doc['poles_t0'] == [] and doc['dominant_t0']['zeta'] is None
    assert doc['pole_check']['checked'] == 0
    # --preset is an explicit choice, and labelled as one
    doc, _err = analyze_cli(tmp_path, bag, extra=['--preset', 'paper'], expect=1,
                            name='with_preset')
    assert {n: v['source'] for n, v in doc['config']['nodes'].items()} == \
        dict.fromkeys(NODES, 'preset (user choice)')
    for key in RESULT_KEYS:
        assert_close(doc[key], reproduce_json[key], 1e-6, key)


def test_partial_config_topics_name_what_is_missing(tmp_path, paper_run):
    bag = write_bag(tmp_path / 'partial.mcap', paper_run, MODEL, VALUES, nodes=('joint_sim',))
    doc = bag_dict(analyze_bag(bag))
    assert doc['config']['nodes']['joint_sim']['source'] == 'config topic'
    assert doc['config']['nodes']['ebac_controller']['source'] == 'missing'
    missing = [p for p in doc['problems'] if p.startswith('no /')]
    assert len(missing) == 2 and 'ebac_controller' in missing[0] and 'dpm_monitor' in missing[1]
    assert doc['segments'][0]['controller'] is None
    assert doc['poles_t0'] != []  # the model and the state's x3 and gains suffice


def test_a_seven_field_state_gives_no_poles(tmp_path, paper_run):
    bag = write_bag(tmp_path / 'seven.mcap', paper_run, MODEL, VALUES, state_fields=7)
    doc = bag_dict(analyze_bag(bag))
    assert any('no x3/x4' in p for p in doc['problems'])
    assert doc['poles_t0'] == [] and doc['pole_check']['checked'] == 0
    assert doc['rise_time_s'] is not None


def test_recorded_model_is_used_and_a_wrong_monitor_is_caught(tmp_path, paper_run):
    # The monitor computed its poles with a slower drive filter than the joint ran with:
    # the check must see it (it would pass trivially if it compared the monitor with itself).
    other = dict(VALUES['joint_sim'])
    other['drive.filter_tau_s'] = 1e-4
    bag = write_bag(tmp_path / 'wrong.mcap', paper_run, MODEL, VALUES,
                    monitor_model=build_model(other))
    check = bag_dict(analyze_bag(bag))['pole_check']
    assert check['checked'] == 101
    assert check['max_relative_difference'] > 1e-3
    assert check['mismatches'] > 0


def test_pole_check_budget_spreads_the_checks(tmp_path, paper_run):
    bag = write_bag(tmp_path / 'paper.mcap', paper_run, MODEL, VALUES)
    check = analyze_bag(bag, AnalysisOptions(pole_check_max=20)).pole_check
    assert check['stride'] == 6 and check['checked'] == 17
    assert check['checked'] + check['not_sampled'] == 101


def test_killed_recorder_bag_is_read_and_reported(tmp_path, paper_run):
    bag = write_bag(tmp_path / 'paper.mcap', paper_run, MODEL, VALUES, chunk_size_bytes=20000)
    data = bag.read_bytes()
    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(data[:len(data) * 2 // 3])  # no summary, the last chunk cut off
    result = analyze_bag(cut)
    assert not result.complete
    assert 0 < result.samples < 1001
    assert any('cut off' in p for p in result.problems)
    seg = result.segments[0]
    assert not seg.whole and seg.end == 'end'
    # the data ends where the bag was cut: no step metric is claimed
    assert all(math.isnan(getattr(seg.metrics, name)) for name in
               ('rise_time_s', 'settling_time_s', 'overshoot_pct', 'final_value'))


def test_cli_rejects_a_missing_bag(tmp_path):
    code, _out, err = run_tool(['ebac_ros.tools.analyze', tmp_path / 'nope.mcap', '--json'])
    assert code == 2 and 'does not exist' in err


def test_response_trace_is_decimated_to_its_budget(tmp_path):
    run = sampled_run(MODEL, EBAC, 4.0, 1e-3, steps=[(0.0, 1.0), (2.0, 2.0)])
    bag = write_bag(tmp_path / 'long.mcap', run, MODEL, VALUES)
    result = analyze_bag(bag, AnalysisOptions(trace_budget=500, pole_trace_budget=100))
    resp = result.traces['response']
    t = resp['t']
    assert 100 <= len(t) <= 500 and np.all(np.diff(t) > 0)
    assert t[0] == 0.0 and t[-1] == pytest.approx(run.t[-1], abs=1e-9)
    # min/max-preserving: the kept rows are samples, and the extremes of y and K_p among them
    for name, values in (('y', run.y), ('k_p', run.k_p)):
        assert resp[name].max() == pytest.approx(values.max(), rel=1e-12), name
        assert resp[name].min() == pytest.approx(values.min(), rel=1e-12), name
    assert len(result.traces['poles']['t']) <= 100
