"""The streaming stages of ebac_analyze, each against a whole-array oracle."""

import math
import os
import sys

os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)

from ebac_ros.bag import BagWriter, iter_batches, iter_raw, ParameterEventRecord  # noqa: E402
from ebac_ros.core import analyze_poles, evaluate, segment_metrics  # noqa: E402
from ebac_ros.preset import build_controller, build_model, load_preset  # noqa: E402
from ebac_ros.tools.analysis.checks import PoleCheck, relative_difference  # noqa: E402
from ebac_ros.tools.analysis.parameters import ParameterTracker  # noqa: E402
from ebac_ros.tools.analysis.segments import COLUMNS, SegmentTracker  # noqa: E402
from ebac_ros.tools.analysis.traces import DecimatedTrace  # noqa: E402
from ebac_ros.tools.analysis.windows import PendingRows, StampWindow  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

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
        tracker.add(cols)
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
        tracker.add(cols)
    tracker.finish()
    assert len(found) == 1 and found[0].samples == 251 and found[0].truncated
    assert found[0].columns['t'][0] == 1.0


def test_pending_rows_release_in_order_and_bounded():
    pending = PendingRows({'x': float}, limit=4)
    pending.add({'stamp_ns': np.array([1, 2, 5]), 'log_ns': np.zeros(3, np.int64),
                 'x': np.array([1.0, 2.0, 5.0])})
    assert pending.release(None) is None
    out = pending.release(3)
    assert out['stamp_ns'].tolist() == [1, 2] and len(pending) == 1
    pending.add({'stamp_ns': np.array([3, 6, 7, 8, 9]), 'log_ns': np.zeros(5, np.int64),
                 'x': np.arange(5.0)})
    out = pending.release(2)  # nothing is ready, but only 4 may wait: the 2 oldest go
    assert out['stamp_ns'].tolist() == [5, 3] and len(pending) == 4
    assert pending.release(0, everything=True)['stamp_ns'].tolist() == [6, 7, 8, 9]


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


def _event(node, new=(), changed=(), stamp_ns=0):
    return ParameterEventRecord(stamp_ns, f'/{node}', tuple(new), tuple(changed), ())


def test_parameter_tracker_declarations_changes_and_late_declarations():
    tracker = ParameterTracker('paper')
    assert tracker.missing().keys() == {'joint_sim', 'ebac_controller'}
    tracker.on_event(10, _event('ebac_controller', new=[('k_pf', 70.0), ('law', 'ebac')]))
    assert tracker.changes == []
    tracker.on_event(20, _event('ebac_controller', changed=[('k_pf', 80.0)], stamp_ns=5))
    tracker.on_event(30, _event('ebac_controller', changed=[('k_pf', 80.0)]))  # no change
    assert [(c.name, c.old, c.new, c.kind) for c in tracker.changes] == \
        [('k_pf', 70.0, 80.0, 'changed')]
    tracker.align(np.array([15, 25, 35]), np.array([1_000, 2_000, 3_000]))
    assert tracker.changes[0].sample_time_s == pytest.approx(2e-6)
    assert tracker.controller().k_pf == 80.0
    model = tracker.model()  # freezes the fallback: joint_sim from the preset
    assert tracker.frozen['joint_sim']
    # a late declaration equal to the preset changes nothing; another value is a change
    tracker.on_event(40, _event('joint_sim', new=[('drive.gain', 10.0)]))
    assert tracker.model() is model and len(tracker.changes) == 1
    tracker.on_event(50, _event('joint_sim', new=[('drive.filter_tau_s', 1e-4)]))
    assert tracker.changes[-1].kind == 'redeclared' and tracker.model() is not model
    assert tracker.source_summary()['joint_sim']['source'] == 'bag+preset'
    assert not tracker.matches_preset()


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
