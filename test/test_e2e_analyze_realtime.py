"""
ebac_analyze on a real-time launch bag: 20 s, a gain change and a reset, two CPU hogs beside it.

The launch's real-time session (composed and separate, as ``plan_session`` gives it) runs the
paper preset with the stability guard off (a params file's documented override: the guard
judges a set at the delay it measured, which two hogs raise until it refuses any change, 60.0
at 13 samples; its judgement is tested elsewhere); a client sets ``k_pf`` 60.0 after about 5 s
(as ``ros2 param set``) and calls ``/joint_sim/reset`` after about 10 s. The bag is analysed as
a user would (``ebac_analyze --json``) and checked against what is computed here from the bag's
own states (read with rosbags): two runs (the start and the reset), the gains of each step as
the config records say, times from each run's start, and every step metric present equal to
``step_metrics`` of the run's recorded samples within the bound the analysis states with it.
A ``rosbags-convert`` copy (sqlite3 and back to MCAP: no publish times) gives the same runs
and metrics: the reset record states its time on the samples' clock.
"""

import contextlib
import io
from pathlib import Path
import signal
import subprocess
import sys
import time

from analyze_helpers import strict_json
from ebac_ros.core import step_metrics
from ebac_ros.session import plan_session
from ebac_ros.tools.analysis.analyzer import AnalysisOptions
from ebac_ros.tools.analysis.bounds import MAX_GAP_FRACTION
import numpy as np
import procutil
import pytest
from test_e2e_realtime_truth import _records, start_hogs
from test_e2e_session import _bag_of, _read_bag, Session

pytestmark = pytest.mark.e2e

RUN_S = 20.0
CHANGE_AFTER_S = 5.0
RESET_AFTER_S = 10.0
NEW_K_PF = 60.0
CONVERT = Path(sys.executable).with_name('rosbags-convert')


def _analyze(bag):
    """Run ``ebac_analyze --json --no-report`` on ``bag``; return (exit code, the JSON)."""
    from ebac_ros.tools.analyze import main
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main([str(bag), '--json', '--no-report', '--quiet'])
    assert code in (0, 1), f'exit {code}:\n{err.getvalue()[-3000:]}'
    return code, strict_json(out.getvalue())


def _run_session(env, tmp_path, loop):
    """Run the session with its client; return the wall times (ns) of the change and reset."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient
    from std_srvs.srv import Trigger
    unguarded = tmp_path / 'unguarded.yaml'
    unguarded.write_text('/**/ebac_controller:\n  ros__parameters:\n    stability_guard: false\n')
    plan = plan_session(preset='paper', mode='realtime', duration_s=str(RUN_S), record='true',
                        output_dir=str(tmp_path / 'bags'), loop=loop, params_file=str(unguarded))
    hogs = start_hogs(env)
    session = Session(plan, env, tmp_path)
    context, node = procutil.driver_node(env, 'analysis_client')
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        assert session.wait_for(session.loop, 'first sample', 120.0), session.text(session.loop)
        started = time.monotonic()
        params = AsyncParameterClient(node, '/ebac_controller')
        reset = node.create_client(Trigger, '/joint_sim/reset')
        assert params.wait_for_services(timeout_sec=30.0)
        assert reset.wait_for_service(timeout_sec=30.0)
        time.sleep(max(0.0, CHANGE_AFTER_S - (time.monotonic() - started)))
        changed_ns = time.time_ns()
        future = params.set_parameters([Parameter('k_pf', value=NEW_K_PF)])
        executor.spin_until_future_complete(future, timeout_sec=30.0)
        assert future.result() is not None and future.result().results[0].successful
        time.sleep(max(0.0, RESET_AFTER_S - (time.monotonic() - started)))
        reset_ns = time.time_ns()
        future = reset.call_async(Trigger.Request())
        executor.spin_until_future_complete(future, timeout_sec=30.0)
        assert future.result() is not None and future.result().success
        # With a duration the run ends by itself: joint_sim, then the drained readers; the
        # launch then shuts down what is left (a separate controller), as here.
        assert session.procs[plan.last_process].wait(timeout=RUN_S + 180.0) == 0
        session.killpg(signal.SIGINT)
        codes = session.wait_exit()
    finally:
        executor.shutdown()
        session.stop()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        for hog in hogs:
            procutil.stop_process(hog)
    assert set(codes.values()) == {0}, {n: session.text(n)[-2000:] for n in session.procs}
    return changed_ns, reset_ns


@pytest.mark.parametrize('loop', ['composed', 'separate'])
def test_a_real_time_launch_bag_with_a_change_and_a_reset(ros_env, tmp_path, loop):
    env = procutil.with_repo_path(ros_env)
    changed_ns, reset_ns = _run_session(env, tmp_path, loop)
    bag = _bag_of(tmp_path / 'bags')
    stamps, rec = _records(_read_bag(bag))
    # Independently: the reset is the first record after the call whose output is back near 0.
    restart = int(np.nonzero((stamps > reset_ns) & (np.abs(rec['y']) < 0.05))[0][0])
    runs = [(0, restart), (restart, len(stamps))]
    code, doc = _analyze(bag)
    problems = doc['problems']
    print(f'\n{loop}: {len(stamps)} records, reset at record {restart}; '
          f'{len(problems)} problem(s): {problems[:3]}')
    assert [r['reason'] for r in doc['runs']] == ['start', 'reset']
    steps = [s for s in doc['segments'] if s['kind'] == 'step']
    changes = [s for s in doc['segments'] if s['kind'] == 'change']
    assert [(s['run'], s['step_time_s']) for s in steps] == [(0, 0.0), (1, 0.0)]
    assert [s['controller']['k_pf'] for s in steps] == [70.0, NEW_K_PF]
    assert [(c['run'], c['controller']['k_pf']) for c in changes] == [(0, NEW_K_PF)]
    # The change's time is seconds from the run's start: after the call, before the reset
    # (the guard's judgement and the first sample with the new gain come between).
    change_s = changes[0]['step_time_s']
    assert (changed_ns - stamps[0]) * 1e-9 - 1.0 < change_s < (reset_ns - stamps[0]) * 1e-9
    checked = []
    for seg, (first, end) in zip(steps, runs):
        t = (stamps[first:end] - stamps[first]) * 1e-9
        y = rec['y'][first:end]
        if seg['run'] == 0:
            keep = t < change_s                  # the step segment ends at the change
            t, y = t[keep], y[keep]
        if seg['truncated']:
            # a run longer than max_segment_s (a late reset on a busy host): the segment, its
            # final value and so its overshoot end there
            keep = t <= AnalysisOptions().max_segment_s + 1e-9
            t, y = t[keep], y[keep]
        ref = step_metrics(t, y, 0.0, 0.0, reference=1.0)
        print(f'run {seg["run"]}: rise {seg["rise_time_s"]} (+-{seg["rise_time_bound_s"]}), '
              f'settling {seg["settling_time_s"]} (+-{seg["settling_time_bound_s"]}), '
              f'overshoot {seg["overshoot_pct"]}; here {ref.rise_time_s:.6f}, '
              f'{ref.settling_time_s:.6f}, {ref.overshoot_pct:.6f}; missing {seg["missing"]}')
        for key, bound in (('rise_time_s', 'rise_time_bound_s'),
                           ('settling_time_s', 'settling_time_bound_s'),
                           ('overshoot_pct', 'overshoot_bound_pct')):
            if seg[key] is None:
                # null only with the reason (a gap across a crossing the metric needs); for
                # the rise, the gap is checked here from the recorded states
                assert seg['missing'], (key, seg)
                if key == 'rise_time_s':
                    gap_s = _crossing_gap_s(t, y, ref.final_value)
                    assert gap_s > MAX_GAP_FRACTION * ref.rise_time_s, (gap_s, ref, seg)
                continue
            checked.append(key)
            assert seg[key] == pytest.approx(getattr(ref, key), abs=seg[bound] + 1e-9), key
        # Times are seconds from the run's start: the first sample at 0, none in 1e9 s.
        assert seg['duration_s'] < RUN_S + 5.0
    # A gap can void a metric (the loop skipped samples at its crossing); others are checked.
    assert checked, checked
    # Whatever the analysis lists, its exit code says (1 with problems, 0 without).
    assert code == (1 if problems else 0), (code, problems)
    # The reset record states where on the samples' clock the reset fell: after the call,
    # after every state of the old run and no later than the new run's first.
    reset_clock = [r['reset_clock_ns'] for r in _joint_sim_records(bag) if r['stamp_ns'] == 0]
    assert len(reset_clock) == 1, reset_clock
    old_run = stamps[:restart][rec['y'][:restart] > 0.5]
    assert reset_ns < reset_clock[0] <= stamps[restart] and old_run[-1] < reset_clock[0]
    # A converted copy has no publish times; the record's clock time splits it the same way.
    copy = _converted(bag, tmp_path)
    _code, again = _analyze(copy)
    assert again['runs'] == doc['runs']
    assert [_metrics(s) for s in again['segments']] == [_metrics(s) for s in doc['segments']]


def _crossing_gap_s(t, y, final):
    """Return the longest interval between the samples straddling the 10 % or 90 % level."""
    out = 0.0
    for level in (0.1, 0.9):
        above = np.nonzero(y >= level * final)[0]
        if len(above) and above[0] > 0:
            out = max(out, float(t[above[0]] - t[above[0] - 1]))
    return out


def _joint_sim_records(bag):
    """Return joint_sim's config records in the bag (read with rosbags), as YAML mappings."""
    import yaml
    return [yaml.safe_load(m.data) for _, m in _read_bag(bag).get('/joint_sim/config', [])]


def _metrics(segment):
    """Return what a segment says of its step (run, kind, times, metrics and their bounds)."""
    keys = ('run', 'kind', 'step_time_s', 'rise_time_s', 'rise_time_bound_s', 'settling_time_s',
            'settling_time_bound_s', 'overshoot_pct', 'overshoot_bound_pct')
    return {k: segment.get(k) for k in keys}


def _converted(bag, tmp_path):
    """Return a ``rosbags-convert`` copy of ``bag``: to sqlite3 and back to MCAP."""
    sqlite, back = tmp_path / 'sqlite_bag', tmp_path / 'mcap_again'
    for src, dst, storage in ((bag, sqlite, 'sqlite3'), (sqlite, back, 'mcap')):
        proc = subprocess.run([str(CONVERT), '--src', str(src), '--dst', str(dst),
                               '--dst-storage', storage], capture_output=True, timeout=300)
        assert proc.returncode == 0, proc.stderr.decode()[-2000:]
    return back
