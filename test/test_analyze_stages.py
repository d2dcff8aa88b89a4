"""The streaming stages of ebac_analyze, each against a whole-array oracle."""

import math
import os
import sys

os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)

from ebac_ros.bag import BagWriter, iter_batches, iter_raw  # noqa: E402
from ebac_ros.core import analyze_poles, evaluate, segment_metrics  # noqa: E402
from ebac_ros.preset import build_controller, build_model, load_preset  # noqa: E402
from ebac_ros.tools.analysis.checks import PoleCheck, relative_difference  # noqa: E402
from ebac_ros.tools.analysis.config import ConfigTracker  # noqa: E402
from ebac_ros.tools.analysis.segments import COLUMNS, SegmentTracker  # noqa: E402
from ebac_ros.tools.analysis.synthetic import config_text  # noqa: E402
from ebac_ros.tools.analysis.traces import DecimatedTrace  # noqa: E402
from ebac_ros.tools.analysis.windows import StampWindow  # noqa: E402
from ebac_ros.wire.cdr import pack_string  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

pytestmark = pytest.mark.core

VALUES = load_preset('paper')
MODEL = build_model(VALUES['joint_sim'])
EBAC = build_controller(VALUES['ebac_controller'])


def _random_run(rng, n=3000):
    t = np.arange(n) * 1e-3
    levels = np.repeat(rng.choice([0.0, 0.5, 1.0, 2.0], size=n // 250 + 1), 250)[:n]
    levels[rng.integers(0, n, 3)] = 3.0  # one-sample blips: segments of one sample
    y = np.convolve(levels, np.ones(40) / 40.0)[:n] + 1e-3 * rng.standard_normal(n)
    return t, y, levels


@pytest.mark.parametrize('seed', range(5))
def test_segment_tracker_in_batches_equals_segment_metrics(seed):
    rng = np.random.default_rng(seed)
    t, y, r = _random_run(rng)
    found = []
    tracker = SegmentTracker(1e9, found.append)
    cuts = np.sort(rng.choice(np.arange(1, len(t)), size=12, replace=False))
    for part in np.split(np.arange(len(t)), cuts):
        cols = {name: np.zeros(len(part)) for name in COLUMNS}
        cols.update(t=t[part], y=y[part], r=r[part])
        tracker.add(_ns(t[part]), cols)
    tracker.finish()
    reference = segment_metrics(t, y, r)
    from ebac_ros.core import step_metrics
    assert len(found) == len(reference)
    for seg, ref in zip(found, reference):
        ours = step_metrics(seg.columns['t'], seg.columns['y'], initial_value=seg.initial_value,
                            reference=float(seg.columns['r'][0]))
        assert ours == ref


def test_segment_tracker_cuts_at_max_segment_s():
    t = np.arange(5000) * 1e-3
    r = np.where(t >= 1.0, 1.0, 0.0)
    found = []
    tracker = SegmentTracker(0.25, found.append)
    for part in np.array_split(np.arange(len(t)), 7):
        cols = {name: np.zeros(len(part)) for name in COLUMNS}
        cols.update(t=t[part], y=r[part], r=r[part])
        tracker.add(_ns(t[part]), cols)
    tracker.finish()
    assert len(found) == 1 and found[0].samples == 251 and found[0].truncated
    assert found[0].columns['t'][0] == 1.0


def _ns(t):
    return np.round(np.asarray(t) * 1e9).astype(np.int64)


def _feed(tracker, t, y, r, changes=()):
    cols = {name: np.zeros(len(t)) for name in COLUMNS}
    cols.update(t=t, y=y, r=r)
    tracker.add(_ns(t), cols, changes)


def test_segment_tracker_ends_segments_at_steps_resets_and_changes_not_gaps():
    found = []
    tracker = SegmentTracker(1e9, found.append)
    t = np.arange(1000) * 1e-3
    r = np.where(t >= 0.2, 1.0, 0.0)
    y = np.clip(t - 0.2, 0.0, None)
    keep = (t < 0.5) | (t >= 0.6)  # 0.5 .. 0.6 s lost, r changes inside the loss
    r[t >= 0.55] = 2.0
    _feed(tracker, t[keep][:450], y[keep][:450], r[keep][:450])
    # 0.45 .. 0.499 s, then 0.6 s on; a gain change from 0.8 s (row 50 + 200)
    _feed(tracker, t[keep][450:], y[keep][450:], r[keep][450:], changes=[250])
    _feed(tracker, t[:100], y[:100], np.ones(100))  # a reset: times start at 0 again
    tracker.finish()
    summary = [(s.kind, round(s.columns['t'][0], 3), s.end, s.start_known) for s in found]
    # the step at 0.2 s ends at the next step (inside the gap: its start is not known)
    assert summary == [('step', 0.2, 'step', True), ('step', 0.6, 'change', False),
                       ('change', 0.8, 'reset', True), ('step', 0.0, 'end', True)]
    assert tracker.gaps == [(_ns([0.499])[0], _ns([0.6])[0])] and tracker.resets == 1
    assert found[1].initial_value == pytest.approx(y[499])  # before the gap: unknown start
    assert [s.run for s in found] == [0, 0, 0, 1]


def test_a_gap_with_r_unchanged_stays_in_its_segment():
    found = []
    tracker = SegmentTracker(1e9, found.append)
    t = np.arange(1000) * 1e-3
    r = np.where(t >= 0.2, 1.0, 0.0)
    keep = (t < 0.5) | (t >= 0.53)
    _feed(tracker, t[keep], np.clip(t - 0.2, 0.0, 0.5)[keep], r[keep])
    tracker.finish()
    seg, = found
    assert seg.end == 'end' and seg.samples == 800 - 30
    assert seg.gaps == [(_ns([0.499])[0], _ns([0.53])[0])]


def test_stamp_window_looks_up_by_stamp_in_a_bounded_window():
    window = StampWindow(('a',), capacity=4)
    window.extend(np.array([10, 30, 20]), np.array([[1.0], [3.0], [2.0]]))
    window.extend(np.array([40, 50]), np.array([[4.0], [5.0]]))
    found, values = window.lookup(np.array([10, 20, 50, 35]))
    assert found.tolist() == [False, True, True, False]  # 10 fell out of the window
    assert values[1, 0] == 2.0 and values[2, 0] == 5.0 and math.isnan(values[3, 0])


@pytest.mark.parametrize('batch', [1, 7, 1000, 5000])
def test_decimated_trace_is_uniform_and_bounded(batch):
    trace = DecimatedTrace(('t',), budget=64)
    n = 10_000
    for start in range(0, n, batch):
        trace.extend({'t': np.arange(start, min(start + batch, n), dtype=float)})
    t = trace.arrays()['t']
    assert 32 <= len(t) <= 64
    assert t[0] == 0.0 and np.all(np.diff(t) == trace.stride)
    assert t[-1] > n - 2 * trace.stride


@pytest.mark.parametrize('batch', [1, 7, 1000, 5000])
def test_decimated_trace_with_keys_keeps_every_extreme_and_stays_bounded(batch):
    rng = np.random.default_rng(batch)
    n = 20_000
    y = np.cumsum(rng.normal(size=n))
    y[12_345] = 1e3                      # a spike and a dip of one sample each
    y[777] = -1e3
    k = np.sin(np.arange(n) * 1e-3) + (np.arange(n) == 19_998) * 50.0
    trace = DecimatedTrace(('t', 'y', 'k'), budget=200, keys=('y', 'k'))
    for start in range(0, n, batch):
        rows = slice(start, min(start + batch, n))
        trace.extend({'t': np.arange(n, dtype=float)[rows], 'y': y[rows], 'k': k[rows]})
    kept = trace.arrays()
    assert len(kept['t']) <= 200 and trace.stride > 1
    idx = kept['t'].astype(int)
    assert np.all(np.diff(idx) > 0) and idx[0] == 0 and idx[-1] == n - 1
    assert np.array_equal(kept['y'], y[idx]) and np.array_equal(kept['k'], k[idx])
    assert kept['y'].max() == 1e3 and kept['y'].min() == -1e3 and kept['k'].max() == k.max()
    # and the extremes of every bucket of the final stride: the envelope is kept
    for b in range(0, n, trace.stride):
        mine = (idx >= b) & (idx < b + trace.stride)
        assert kept['y'][mine].max() == y[b:b + trace.stride].max()
        assert kept['y'][mine].min() == y[b:b + trace.stride].min()


def test_iter_batches_yields_every_message_in_file_order(tmp_path):
    path = tmp_path / 'b.mcap'
    writer = BagWriter(path, chunk_size_bytes=500)
    writer.add_topic('/a', 'std_msgs/msg/Float64')
    writer.add_topic('/b', 'std_msgs/msg/Float64')
    for i in range(300):
        writer.write('/a' if i % 3 else '/b', b'\x00\x01\x00\x00' + np.float64(i).tobytes(), i)
    writer.close()
    batches = list(iter_batches(path))
    assert len(batches) > 5
    flat = [m for b in batches for m in b.messages]
    assert flat == list(iter_raw(path))
    assert batches[-1].offset <= batches[-1].size
    only_b = [m for b in iter_batches(path, ['/b']) for m in b.messages]
    assert [m[1] for m in only_b] == list(range(0, 300, 3))


def _config(node, sequence, stamp_ns, **changes):
    values = dict(VALUES[node], **changes)
    return pack_string(config_text(node, sequence, stamp_ns, values))


def test_config_tracker_follows_sequences_and_ignores_repeats():
    tracker = ConfigTracker()
    assert tracker.source('joint_sim') == 'missing' and tracker.model() is None
    assert tracker.on_message(_config('ebac_controller', 0, None), None) is not None
    assert tracker.on_message(_config('ebac_controller', 0, None), None) is None  # a repeat
    tracker.on_message(_config('ebac_controller', 1, 2_000, k_pf=80.0), 1_000)
    tracker.on_message(_config('joint_sim', 0, None), None)
    assert tracker.controller(1_999).k_pf == 70.0 and tracker.controller(2_000).k_pf == 80.0
    assert [(c.sequence, c.stamp_ns, dict(c.changed)) for c in tracker.changes] == \
        [(1, 2_000, {'k_pf': (70.0, 80.0)})]
    assert tracker.late == []
    tracker.on_message(_config('ebac_controller', 2, 500, k_pf=90.0), 1_000)
    assert [c.sequence for c in tracker.late] == [2]  # applies to samples already analysed
    assert tracker.model() is not None and tracker.preset_name() == 'paper'
    tracker.on_message(b'\x00\x01\x00\x00\x03\x00\x00\x00[]\x00', None)
    assert tracker.invalid == 1
    with_preset = ConfigTracker('physical')
    assert with_preset.source('joint_sim') == 'preset (user choice)'
    assert with_preset.preset_name() == 'physical'


def test_pole_check_checks_a_reevaluation_with_the_new_gains():
    r, x3, x4 = 1.0, 0.004, 0.3
    out = evaluate(EBAC, r, x3, x4)
    changed = EBAC.with_changes(k_vf=3.0)
    new = evaluate(changed, r, x3, x4)
    state = np.array([out.e, out.k_p, out.k_v, r, x3, x4], dtype=float)
    first = analyze_poles(MODEL, float(out.k_p), float(out.k_v), x3).poles
    again = analyze_poles(MODEL, float(new.k_p), float(new.k_v), x3).poles
    check = PoleCheck()
    check.poles(5, first, state, MODEL, 'realizable')
    check.poles(5, again, state, MODEL, 'realizable', reevaluation=True, controller=changed)
    assert check.checked == 2 and check.reevaluations == 1 and check.max_relative == 0.0
    check.poles(5, again, state, MODEL, 'realizable', reevaluation=True, controller=EBAC)
    assert check.mismatches == 1


def test_relative_difference_matches_nearest_and_flags_counts():
    p = np.array([-1 + 2j, -1 - 2j, -10.0])
    assert relative_difference(p[::-1], p) == 0.0
    assert relative_difference(p[:2], p) == math.inf
    assert relative_difference(p * (1 + 1e-7), p) == pytest.approx(1e-7)


def test_the_model_comes_from_the_named_model_node():
    physical = load_preset('physical')
    description = {k: v for k, v in physical['joint_sim'].items()
                   if k.startswith('plant.')}       # a description names only what it defines
    description['drive.enabled'] = False
    mujoco = pack_string(config_text('/mujoco_joint', 0, None, description))
    # By default only joint_sim describes the model: another node's record is not taken.
    default = ConfigTracker()
    assert default.on_message(mujoco, None) is None and default.model() is None
    tracker = ConfigTracker(model_node='mujoco_joint')
    assert tracker.on_message(mujoco, None) is not None
    assert tracker.source('joint_sim') == 'config topic'
    model = tracker.model()
    assert model is not None and model.drive is None
    assert model.plant == build_model(physical['joint_sim']).plant
    tracker.on_message(pack_string(config_text('/ebac_controller', 0, None,
                                               physical['ebac_controller'])), None)
    assert tracker.preset_name() == 'physical'    # the missing keys are the defaults
    # The monitor as the description: its record is its own slot and the model's.
    monitor = ConfigTracker(model_node='dpm_monitor')
    monitor.on_message(pack_string(config_text('/dpm_monitor', 0, None,
                                               physical['dpm_monitor'])), None)
    assert monitor.pole_model() == 'realizable'
    assert monitor.model().plant == model.plant
