"""
ebac_analyze on the runs users record: gaps, resets, real-time stamps, folders, long bags.

The bags are written with the synthetic writer (the codec) from the core's sampled loop
(``simulate_sampled`` through ``sampled_run``); every number the analysis gives is compared
with one computed here from the same samples with ``step_metrics`` (or from the intact bag),
within the bound the analysis states with it (bounds.py).
"""

import contextlib
import io
import re

from analyze_helpers import analyze_main, REPO_ROOT
from ebac_ros.core import step_metrics
from ebac_ros.preset import build_controller, build_model, load_preset
from ebac_ros.tools.analysis.analyzer import analyze_bag
from ebac_ros.tools.analysis.output import bag_dict
from ebac_ros.tools.analysis.runs import RunTracker
from ebac_ros.tools.analysis.synthetic import CONFIG_NODES, RunBagWriter, sampled_run
import numpy as np
import pytest

pytestmark = pytest.mark.e2e

VALUES = load_preset('paper')
MODEL = build_model(VALUES['joint_sim'])
EBAC = build_controller(VALUES['ebac_controller'])
NS = 1_000_000_000
STEP_KEYS = ('rise_time_s', 'settling_time_s', 'overshoot_pct', 'peak_value', 'peak_time_s',
             'final_value', 'steady_state_error')
BOUND_KEYS = {'rise_time_s': 'rise_time_bound_s', 'settling_time_s': 'settling_time_bound_s',
              'peak_time_s': 'peak_time_bound_s', 'peak_value': 'peak_value_bound',
              'overshoot_pct': 'overshoot_bound_pct'}
#: Slack for numbers from integer-ns stamps and a final value one sample apart.
EPS = 1e-6


@pytest.fixture(scope='module')
def step_run():
    return sampled_run(MODEL, EBAC, 2.0, 1e-3)


def _writer(path, **kwargs):
    writer = RunBagWriter(path, MODEL, 0.01, chunk_size_bytes=65536, **kwargs)
    writer.configure({n: VALUES[n] for n in CONFIG_NODES})
    return writer


def _drop_mask(n, fraction, rng, protect=1):
    """Return a keep mask with ``fraction`` of the samples removed: half single, half bursts."""
    keep = np.ones(n, dtype=bool)
    target = int(round(fraction * n))
    while (~keep).sum() < target:
        length = 1 if rng.random() < 0.5 else int(rng.integers(2, 8))
        start = int(rng.integers(protect, n - length - 1))
        keep[start:start + length] = False
    return keep


def _assert_within_bounds(seg, ref, what):
    for key in STEP_KEYS:
        assert seg[key] is not None, (what, key, seg['missing'])
        bound = seg.get(BOUND_KEYS.get(key, ''), 0.0) or 0.0
        assert abs(seg[key] - ref[key]) <= bound + EPS, (what, key, seg[key], ref[key], bound)


@pytest.mark.parametrize('fraction', [0.001, 0.01, 0.05])
@pytest.mark.parametrize('topic', ['state', 'both'])
def test_removed_states_keep_the_metrics_within_their_bounds(tmp_path, step_run, fraction,
                                                             topic):
    intact = _writer(tmp_path / 'intact.mcap')
    intact.write_run(step_run)
    intact.close()
    ref, = analyze_main(tmp_path / 'intact.mcap')[0]['segments']
    rng = np.random.default_rng(int(fraction * 1000) + (topic == 'both'))
    keep = _drop_mask(len(step_run.t), fraction, rng)
    writer = _writer(tmp_path / 'gaps.mcap')
    if topic == 'state':
        writer.write_run(step_run, keep_state=keep)
    else:
        writer.write_run(step_run, keep_joint=keep)
    writer.close()
    doc, _err = analyze_main(tmp_path / 'gaps.mcap', expect=1)
    seg, = doc['segments']
    assert seg['whole'] and seg['end'] == 'end' and seg['gaps'] > 0
    _assert_within_bounds(seg, ref, fraction)
    # and against step_metrics of the states the bag holds (the same rule, independently)
    t, y = step_run.t[keep], step_run.y[keep]
    own = step_metrics(t, y, 0.0, 0.0, reference=1.0)
    for key in ('rise_time_s', 'settling_time_s', 'overshoot_pct'):
        assert seg[key] == pytest.approx(getattr(own, key), abs=1e-9), key
    kinds = doc['integrity']['sample_gaps']
    expected = 'recorder' if topic == 'state' else 'loop'
    other = 'loop' if topic == 'state' else 'recorder'
    assert kinds[expected]['samples'] == int((~keep).sum()) and kinds[other]['gaps'] == 0
    print(f'{topic} {fraction:.1%}: rise {seg["rise_time_s"]:.6f} (intact '
          f'{ref["rise_time_s"]:.6f}, bound {seg["rise_time_bound_s"]:.4f}), settling '
          f'{seg["settling_time_s"]:.6f} (intact {ref["settling_time_s"]:.6f}, bound '
          f'{seg["settling_time_bound_s"]:.4f})')


def test_a_recorder_that_kept_every_other_state_has_its_losses_counted(tmp_path, step_run):
    # The period is the model record's: the median step of the states the bag holds would be
    # two periods, and then no state would be missing.
    keep = np.ones(len(step_run.t), dtype=bool)
    keep[1:-1:2] = False
    writer = _writer(tmp_path / 'half.mcap')
    writer.write_run(step_run, keep_state=keep)
    writer.close()
    doc, _err = analyze_main(tmp_path / 'half.mcap', expect=1)
    kinds = doc['integrity']['sample_gaps']
    assert kinds['recorder']['samples'] == int((~keep).sum()) and kinds['loop']['gaps'] == 0
    seg, = doc['segments']
    own = step_metrics(step_run.t[keep], step_run.y[keep], 0.0, 0.0, reference=1.0)
    for key in ('rise_time_s', 'settling_time_s', 'overshoot_pct'):
        assert seg[key] == pytest.approx(getattr(own, key), abs=1e-9), key
    # the pole times are a period away at most (5 % of the rise time would allow more)
    assert seg['pole_times_after_step_s'][0] == 0.0
    assert abs(seg['pole_times_after_step_s'][1] - 0.5) <= 1e-3 + 1e-9


def test_a_14_minute_real_time_bag_prints_at_most_40_lines(tmp_path):
    # The default launch's real-time session for 14 minutes: one step, then the joint at rest;
    # wall-clock stamps up to 0.2 ms late, the loop's skipped ticks (1 %, single and bursts)
    # on neither topic, the recorder's losses (0.2 %) on the controller states only.
    from dataclasses import replace
    from ebac_ros.tools.analysis.synthetic import monitor_indices
    rng = np.random.default_rng(14)
    head = sampled_run(MODEL, EBAC, 4.0, 1e-3)
    n = 10_000                                   # the rest, written in 10 s tiles
    rest = replace(head, t=np.arange(n) * 1e-3, x=np.repeat(head.x[-1:], n, axis=0),
                   **{c: np.full(n, getattr(head, c)[-1])
                      for c in ('e', 'k_p', 'k_v', 'u', 'v', 'r', 'y')})
    # the recorder's chunk size (1 MiB), not the other tests' small one
    writer = RunBagWriter(tmp_path / 'long.mcap', MODEL, 0.01, commands=False,
                          chunk_size_bytes=1 << 20)
    writer.configure({n: VALUES[n] for n in CONFIG_NODES})
    writer.log_offset_ns = 2_000_000
    idx = monitor_indices(rest.t, 0.01)
    tile_monitor = (idx,) + writer.pole_messages(rest, idx)
    base = 1_800_000_000 * NS
    kept = []
    for i, (run, start_s) in enumerate([(head, 0.0)] + [(rest, 4.001 + 10.0 * j)
                                                        for j in range(84)]):
        stamps = base + np.round((run.t + start_s) * NS).astype(np.int64) + \
            rng.integers(0, 200_000, len(run.t))
        keep_joint = _drop_mask(len(run.t), 0.01, rng)
        keep_state = _drop_mask(len(run.t), 0.002, rng)
        if i == 0:
            keep_joint[:300] = keep_state[:300] = True     # the rise itself is whole
            kept = stamps[keep_joint & keep_state]
            kept_y = run.y[keep_joint & keep_state]
        writer.write_run(run, stamps_ns=stamps, keep_joint=keep_joint, keep_state=keep_state,
                         monitor=None if i == 0 else tile_monitor)
    writer.close()
    from ebac_ros.tools.analyze import main
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main([str(tmp_path / 'long.mcap'), '--out', str(tmp_path / 'report'),
                     '--no-figures', '--quiet'])
    lines = out.getvalue().splitlines()
    print(f'{len(lines)} stdout lines, {len(err.getvalue().splitlines())} stderr lines')
    assert code == 1                            # the gaps are listed
    assert len(lines) <= 40, out.getvalue()
    assert len(err.getvalue().splitlines()) <= 2, err.getvalue()
    import json
    full = json.loads((tmp_path / 'report' / 'report.json').read_text())
    assert full['samples'] > 800_000 and full['last_stamp_s'] > 14 * 60 - 1
    step = full['segments'][0]
    # the step's metrics from the states the bag holds (times from the run's start)
    t = (kept - kept[0]) * 1e-9
    ref = step_metrics(t, kept_y, 0.0, 0.0, reference=1.0)
    assert step['step_time_s'] == 0.0
    for key in ('rise_time_s', 'settling_time_s', 'overshoot_pct'):
        assert step[key] == pytest.approx(getattr(ref, key), abs=1e-9), key


def _reset_scenario(path):
    """k_pf 80 at 2 s, alpha 3 at 4 s, reset; step_final 0.5 at 2 s, k_pf 90 + alpha 2.5."""
    p80 = EBAC.with_changes(k_pf=80.0)
    p80a3 = p80.with_changes(alpha=3.0)
    p90 = p80a3.with_changes(k_pf=90.0, alpha=2.5)
    run1 = sampled_run(MODEL, EBAC, 6.0, 1e-3, params_changes=[(2.0, p80), (4.0, p80a3)])
    run2 = sampled_run(MODEL, p80a3, 6.0, 1e-3, steps=[(0.0, 1.0), (2.0, 0.5)],
                       params_changes=[(4.0, p90)])
    run3 = sampled_run(MODEL, p90, 2.0, 1e-3)
    writer = _writer(path)
    writer.write_run(run1, events=[(2.0, 'ebac_controller', {'k_pf': 80.0}),
                                   (4.0, 'ebac_controller', {'alpha': 3.0})])
    for i, (run, events) in enumerate(((run2, [(2.0, 'ebac_controller', {'step_final': 0.5}),
                                               (4.0, 'ebac_controller',
                                                {'k_pf': 90.0, 'alpha': 2.5})]),
                                       (run3, []))):
        # log time goes on; the sample stamps start at 0 again after joint_sim's reset record
        writer.log_offset_ns += 10 * NS
        writer.reconfigure('joint_sim', {}, 0, writer.log_offset_ns - 1000)
        writer.write_run(run, events=events)
    writer.close()
    return run1, run2, run3


def test_reset_scenario_gains_per_run_no_phantoms_pole_check_passes(tmp_path):
    runs = _reset_scenario(tmp_path / 'resets.mcap')
    doc, _err = analyze_main(tmp_path / 'resets.mcap', expect=0)
    assert [(r['index'], r['reason'], r['samples']) for r in doc['runs']] == \
        [(0, 'start', 6001), (1, 'reset', 6001), (2, 'reset', 2001)]
    summary = [(s['run'], s['kind'], round(s['step_time_s'], 6), s['controller']['k_pf'],
                s['controller']['alpha']) for s in doc['segments']]
    assert summary == [(0, 'step', 0.0, 70.0, 2.0), (0, 'change', 2.0, 80.0, 2.0),
                       (0, 'change', 4.0, 80.0, 3.0),
                       (1, 'step', 0.0, 80.0, 3.0), (1, 'step', 2.0, 80.0, 3.0),
                       (1, 'change', 4.0, 90.0, 2.5), (2, 'step', 0.0, 90.0, 2.5)]
    pc = doc['pole_check']
    assert pc['mismatches'] == 0 and pc['unpaired'] == 0 and pc['checked'] > 0
    assert pc['max_relative_difference'] < 1e-9 and pc['dominant_mismatches'] == 0
    # each step's metrics are those of its own run's samples
    for seg in doc['segments']:
        if seg['kind'] != 'step':
            continue
        run = runs[seg['run']]
        t0 = seg['step_time_s']
        end = t0 + seg['duration_s']
        pick = (run.t >= t0 - 1e-9) & (run.t <= end + 1e-9)
        k0 = int(np.argmax(pick))
        ref = step_metrics(run.t[pick], run.y[pick], t0,
                           float(run.y[k0 - 1]) if k0 > 0 else 0.0, reference=float(run.r[k0]))
        for key in ('rise_time_s', 'settling_time_s', 'overshoot_pct', 'final_value'):
            assert seg[key] == pytest.approx(getattr(ref, key), rel=1e-12, abs=1e-12), key
    comps = [(c['run'], c['time_s'], c['before_segment'], c['after_segment'])
             for c in doc['change_comparisons']]
    assert comps == [(0, 2.0, 0, 1), (0, 4.0, 1, 2), (1, 2.0, 3, 4), (1, 4.0, 4, 5)]
    assert [(c['run'], c['sample_time_s']) for c in doc['config_changes']
            if c['node'] == 'ebac_controller'] == [(0, 2.0), (0, 4.0), (1, 2.0), (1, 4.0)]


def test_real_time_bag_times_from_the_run_start(tmp_path):
    """Wall-clock stamps with jitter, skipped samples, a reset marked by the config record."""
    rng = np.random.default_rng(7)
    run1 = sampled_run(MODEL, EBAC, 3.0, 1e-3)
    run2 = sampled_run(MODEL, EBAC.with_changes(k_pf=90.0), 3.0, 1e-3)
    writer = _writer(tmp_path / 'realtime.mcap')
    writer.log_offset_ns = 2_000_000            # the recorder's clock: the stamps' wall clock
    base = 1_800_000_000 * NS
    truth = []
    for i, (run, start_ns) in enumerate(((run1, base), (run2, base + 5 * NS))):
        stamps = start_ns + np.round(run.t * NS).astype(np.int64) + \
            rng.integers(0, 200_000, len(run.t))        # up to 0.2 ms late
        skipped = _drop_mask(len(run.t), 0.01, rng)
        if i == 1:
            writer.reconfigure('joint_sim', {}, 0, int(stamps[0]) - 500_000)
            writer.reconfigure('ebac_controller', {'k_pf': 90.0}, int(stamps[0]),
                               int(stamps[0]) - 400_000)
        writer.write_run(run, stamps_ns=stamps, keep_joint=skipped)
        truth.append((run, stamps, skipped))
    writer.close()
    doc, _err = analyze_main(tmp_path / 'realtime.mcap', expect=1)
    assert [(r['reason'], r['first_sample_s']) for r in doc['runs']] == \
        [('start', 0.0), ('reset', 0.0)]
    steps = [s for s in doc['segments'] if s['kind'] == 'step']
    assert [(s['run'], s['step_time_s'], s['controller']['k_pf']) for s in steps] == \
        [(0, 0.0, 70.0), (1, 0.0, 90.0)]
    for seg, (run, stamps, keep) in zip(steps, truth):
        t = (stamps[keep] - stamps[keep][0]) * 1e-9
        ref = step_metrics(t, run.y[keep], 0.0, 0.0, reference=1.0)
        for key in ('rise_time_s', 'settling_time_s', 'overshoot_pct', 'peak_time_s'):
            assert seg[key] == pytest.approx(getattr(ref, key), abs=1e-9), key
        assert seg['gaps'] > 0 and 0.1 < seg['rise_time_s'] < 0.2
    assert doc['integrity']['sample_gaps']['loop']['gaps'] > 0
    assert doc['integrity']['sample_gaps']['recorder']['gaps'] == 0
    assert all(0.0 <= g[0] < 3.1 for g in doc['integrity']['sample_gaps_s'])
    assert doc['pole_check']['mismatches'] == 0


def test_a_folder_of_three_unrelated_bags_is_three_bags(tmp_path, step_run):
    folder = tmp_path / 'bags'
    folder.mkdir()
    for name in ('paper', 'tuned', 'physical'):
        writer = _writer(folder / f'{name}.mcap')
        writer.write_run(step_run)
        writer.close()
    doc, _err = analyze_main(folder, expect=0)
    assert [b['label'] for b in doc['bags']] == ['paper', 'physical', 'tuned']
    assert all(len(b['segments']) == 1 and b['pole_check']['mismatches'] == 0
               for b in doc['bags'])
    assert doc['comparison']['segments'] == [1, 1, 1]


def test_a_long_bag_with_many_gaps_prints_at_most_40_lines(tmp_path):
    period = sampled_run(MODEL, EBAC, 3.999, 1e-3, steps=[(0.0, 1.0), (2.0, 0.0)])
    rng = np.random.default_rng(3)
    writer = _writer(tmp_path / 'long.mcap')
    for i in range(30):                # 2 minutes, 5 runs, hundreds of gaps of both kinds
        if i and i % 6 == 0:
            writer.log_offset_ns += 24 * NS    # a new joint_sim: the stamps start at 0 again
        keep_state = _drop_mask(len(period.t), 0.005, rng)
        keep_joint = _drop_mask(len(period.t), 0.005, rng)
        writer.write_run(period, time_offset_s=4.0 * (i % 6), keep_state=keep_state,
                         keep_joint=keep_joint)
    writer.close()
    from ebac_ros.tools.analyze import main
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main([str(tmp_path / 'long.mcap'), '--out', str(tmp_path / 'report'),
                     '--no-figures', '--quiet'])
    assert code == 1
    lines = out.getvalue().splitlines()
    print(f'{len(lines)} stdout lines, {len(err.getvalue().splitlines())} stderr lines')
    assert len(lines) <= 40, out.getvalue()
    assert len(err.getvalue().splitlines()) <= 2
    assert any('gaps in the controller states' in line and 'times' in line for line in lines)
    assert lines[0].startswith('bag long: ') and '5 run(s)' in lines[0]
    import json
    full = json.loads((tmp_path / 'report' / 'report.json').read_text())
    assert len(full['problem_list']['long']) > 300
    md = (tmp_path / 'report' / 'report.md').read_text()
    assert md.count('samples missing in run') <= 6


def _exit_code(args):
    from ebac_ros.tools.analyze import main
    err = io.StringIO()
    with contextlib.redirect_stderr(err), pytest.raises(SystemExit) as info:
        main([str(a) for a in args])
    return info.value.code, err.getvalue()


def test_cli_refuses_an_out_file_and_out_of_range_options(tmp_path, step_run):
    bag = tmp_path / 'bag.mcap'
    writer = _writer(bag)
    writer.write_run(step_run)
    writer.close()
    existing = tmp_path / 'existing.txt'
    existing.write_text('x')
    code, err = _exit_code([bag, '--out', existing])
    assert code == 2 and 'is a file, not a folder' in err
    for option, value in (('--band', '2'), ('--band', '0'), ('--max-segment-s', '0'),
                          ('--min-hold-s', '-1'), ('--pole-check-max', '-5')):
        code, err = _exit_code([bag, option, value])
        assert code == 2 and option in err, (option, value, err)


def test_help_and_docs_list_exactly_the_json_keys(tmp_path, step_run):
    from ebac_ros.tools.analyze import build_parser, JSON_KEYS, REPORT_KEYS, SEVERAL_KEYS
    bag = tmp_path / 'bag.mcap'
    writer = _writer(bag)
    writer.write_run(step_run)
    writer.close()
    keys = set(bag_dict(analyze_bag(bag)))
    assert keys == set(JSON_KEYS)
    text = ' '.join(build_parser().format_help().split())
    listed = text.split('has the keys ', 1)[1].split(' (the first 12', 1)[0]
    assert set(listed.split(', ')) == keys
    docs = (REPO_ROOT / 'docs' / 'analyze.md').read_text()
    section = docs.split('<!-- json keys -->', 2)[1]
    # the top-level keys: the names outside parentheses (inside: what a key holds)
    named = re.findall(r'`([a-z_0-9]+)`', re.sub(r'\([^()]*\)', '', section))
    assert set(named) == keys | set(SEVERAL_KEYS) | set(REPORT_KEYS), \
        set(named) ^ (keys | set(SEVERAL_KEYS) | set(REPORT_KEYS))


@pytest.mark.parametrize('publish_ms, clock_ms, runs_of_late', [
    (104, None, [0, 0, 1, 1]),    # the record's source timestamp: the late states stay
    (110, None, [1, 1, 1, 1]),    # publish = log time, no clock time: the first rule
    (110, 104, [0, 0, 1, 1]),     # a converted copy: the record's reset_clock_ns
    (102, 104, [0, 0, 1, 1]),     # the clock time rules over a publish time
])
def test_a_late_state_of_the_old_run_stays_in_it_after_a_wall_clock_reset(publish_ms, clock_ms,
                                                                          runs_of_late):
    # wall-clock stamps (ms): the old run's states 100 and 101 logged in time, the reset
    # record logged at 110; the old 102 and 103 are logged after it (a late controller), the
    # new run's first state is stamped 105
    ms = 1_000_000
    t0 = 1_800_000_000_000 * ms
    tracker = RunTracker()
    tracker.assign(np.array([t0 + 100 * ms, t0 + 101 * ms]),
                   np.array([t0 + 100 * ms, t0 + 101 * ms]), ms)
    tracker.marker(t0 + 110 * ms, t0 + publish_ms * ms,
                   None if clock_ms is None else t0 + clock_ms * ms)
    stamps = np.array([t0 + s * ms for s in (102, 103, 105, 106)])
    runs, keep = tracker.assign(stamps, np.array([t0 + s * ms for s in (111, 112, 113, 114)]),
                                ms)
    assert list(runs) == runs_of_late and keep.all()
    assert tracker.runs[1].first_stamp_ns == t0 + (105 if runs_of_late[0] == 0 else 102) * ms
