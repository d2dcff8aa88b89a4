"""
Real time with the controller in its own process, two CPU hogs beside it: what must hold.

The launch's real-time session with ``loop:=separate`` (joint_sim, ebac_controller, dpm_monitor
and mcap_recorder, each a process), or the same loop against a plant of this test's own that
behaves like ros2_control's joint_state_broadcaster and an effort forward controller (its own
joint order, an extra joint, wall-clock stamps, the last command held). Checked from the bag
(read with rosbags): where no command was held over 5 periods while the step rose, its
overshoot equals the lockstep run's (the core's sampled simulation) within 1 percentage point
(else the analysis must report the hold), and the controller's dropped-state counter equals the
joint states the bag holds without a controller record, within the recorder's own count of what
it missed (its final ``/mcap_recorder/losses`` record). The state-age percentiles are printed;
they are benchmark figures (benchmarks/bench_realtime.py), not asserted here.
"""

import contextlib
import io
from pathlib import Path
import re
import signal
import sys
import time

from ebac_ros.core import simulate_sampled, step_metrics
from ebac_ros.nodes import conversions as conv
from ebac_ros.preset import build_controller, build_model, build_profile, load_preset
from ebac_ros.session import plan_session
from ebac_ros.wire import losses
from ebac_ros.wire import topics as topics_names
import numpy as np
import procutil
import pytest
from test_e2e_session import _bag_of, _read_bag, Session

pytestmark = pytest.mark.e2e

REPO = Path(__file__).resolve().parent.parent
RUN_S = 6.0
HOGS = 2
PLANT = Path(__file__).resolve().parent / 'jsb_plant.py'
#: The longest hold of a command (the hardware stand-in's own lateness, or the loop's answers
#: that far apart) with which a real-time step is still compared with lockstep: the issue's
#: 5 ms of state age, about 5 periods.
KEPT_TIME_HOLD_SAMPLES = 5
#: The rise of the restarted step (the lockstep rise time is 0.14 s): where a held command
#: makes the overshoot.
RISE_WINDOW_S = 0.3


def start_hogs(env, count=HOGS):
    """Start ``count`` CPU-bound processes (the test stops them by pid)."""
    code = 'import signal\nsignal.signal(signal.SIGINT, signal.SIG_DFL)\nwhile True: pass'
    return [procutil.start_process([sys.executable, '-c', code], env) for _ in range(count)]


def _lockstep_overshoot(preset='paper'):
    values = load_preset(preset)
    model = build_model(values['joint_sim'])
    params = build_controller(values['ebac_controller'])
    run = simulate_sampled(model, params, t_end_s=RUN_S, dt_s=0.001,
                           profile=build_profile(values['ebac_controller']))
    return step_metrics(run.t, run.y, 0.0).overshoot_pct


def _kept_time(rec, rising):
    """
    Return (longest hold in ms, whether the loop kept its time) over the records ``rising``.

    A hold is the time between two answers (their periodicity); with no answer in the window
    the command was held for all of it. Kept: at most KEPT_TIME_HOLD_SAMPLES periods.
    """
    periods_s = rec['periodicity_s'][rising]
    held_ms = float(periods_s.max() if periods_s.size else RISE_WINDOW_S) * 1e3
    period_ms = float(load_preset('paper')['joint_sim']['period_s']) * 1e3
    return held_ms, held_ms <= KEPT_TIME_HOLD_SAMPLES * period_ms


def _records(topics):
    names = list(topics['/ebac_controller/state'][0][1].name)
    stamps = np.array([conv.stamp_to_ns(m.header.stamp)
                       for _, m in topics['/ebac_controller/state']])
    values = np.array([list(m.position) for _, m in topics['/ebac_controller/state']])
    return stamps, {name: values[:, i] for i, name in enumerate(names)}


def _recorder_missed(topics):
    """Return {topic: missed} of the recorder's final loss record in the bag."""
    recorded = topics.get(topics_names.RECORDER_LOSSES, ())
    records = [losses.parse_losses(m.data) for _, m in recorded]
    assert records and records[-1].final, 'no final loss record in the bag'
    return {topic: counts.missed for topic, counts in records[-1].topics.items()}


def _assert_dropped_adds_up(topics, dropped, unanswered, joint_topic='/joint_states'):
    """
    Check the controller's dropped count against the bag and the recorder's loss counts.

    A joint state the recorder missed was answered or dropped, so it may be a dropped one the
    bag cannot show; a controller record it missed makes its state look unanswered. With no
    loss the two are equal.
    """
    missed = _recorder_missed(topics)
    lost_states = missed.get(joint_topic, 0)
    lost_records = missed.get(topics_names.CONTROLLER_STATE, 0)
    print(f'recorder missed {lost_states} joint states, {lost_records} controller records')
    assert len(unanswered) - lost_records <= dropped <= len(unanswered) + lost_states, (
        dropped, len(unanswered), lost_states, lost_records)


def _check(topics, joint_topic='/joint_states'):
    stamps, rec = _records(topics)
    joint = sorted({conv.stamp_to_ns(m.header.stamp) for _, m in topics[joint_topic]})
    t_s = (stamps - stamps[0]) * 1e-9
    first = t_s <= RUN_S
    metrics = step_metrics(t_s[first], rec['y'][first], 0.0)
    age_ms = rec['state_age_s'] * 1e3
    unanswered = [s for s in joint if stamps[0] <= s <= stamps[-1] and s not in set(stamps)]
    print(f'\nstate age p50 {np.percentile(age_ms, 50):.3f} ms, p99 '
          f'{np.percentile(age_ms, 99):.3f} ms, max {age_ms.max():.3f} ms; '
          f'{len(stamps)} records, dropped {int(rec["dropped_states"][-1])}, '
          f'{len(unanswered)} joint states without a record; overshoot '
          f'{metrics.overshoot_pct:.4f} %, rise {metrics.rise_time_s:.4f} s')
    return metrics, int(rec['dropped_states'][-1]) - int(rec['dropped_states'][0]), unanswered


def test_separate_loop_under_load_answers_the_newest_state(ros_env, tmp_path):
    env = procutil.with_repo_path(ros_env)
    plan = plan_session(preset='paper', mode='realtime', duration_s=str(RUN_S), record='true',
                        output_dir=str(tmp_path / 'bags'), loop='separate')
    hogs = start_hogs(env)
    session = Session(plan, env, tmp_path)
    try:
        assert session.procs['joint_sim'].wait(timeout=120.0) == 0
        time.sleep(1.0)          # the recorder and the monitor drain
        session.killpg(signal.SIGINT)
        codes = session.wait_exit()
    finally:
        session.stop()
        for hog in hogs:
            procutil.stop_process(hog)
    assert set(codes.values()) == {0}, codes
    topics = _read_bag(_bag_of(tmp_path / 'bags'))
    metrics, dropped, unanswered = _check(topics)
    # Every joint state between the first and the last answer was answered or counted.
    _assert_dropped_adds_up(topics, dropped, unanswered)
    # The analysis reports the loop's timing per segment, as the records say it.
    from ebac_ros.tools.analysis.analyzer import analyze_bag
    segment = analyze_bag(_bag_of(tmp_path / 'bags')).segments[0]
    stamps, rec = _records(topics)
    # The longest a command was held while the step rose (the answers' periodicity).
    t_s = (stamps - stamps[0]) * 1e-9
    held_ms, kept = _kept_time(rec, np.nonzero(t_s <= RISE_WINDOW_S)[0][1:])
    print(f'longest hold while rising {held_ms:.1f} ms')
    if kept:
        # The loop kept its time: the step is the lockstep step.
        assert abs(metrics.overshoot_pct - _lockstep_overshoot()) <= 1.0
    else:
        # The host starved the loop: no figure of the method; the analysis says the hold.
        assert segment.timing['periodicity_max_ms'] >= held_ms * (1.0 - 1e-9)
    first = stamps < stamps[0] + int(segment.duration_s * 1e9) + 1
    ages_ms = rec['state_age_s'][first] * 1e3
    assert segment.timing['state_age_p99_ms'] == pytest.approx(np.percentile(ages_ms, 99))
    assert segment.timing['state_age_max_ms'] == pytest.approx(ages_ms.max())


def test_a_ros2_control_like_plant_under_load(ros_env, tmp_path):
    """
    The launch's ``plant:=none`` against hardware-like topics, not joint_sim, then Ctrl-C.

    The session is the launch's plan (controller, monitor, recorder; the commands topic by
    ``commands_topic``, the joints by the user's params file); the plant is started by the user
    (here the test's ros2_control stand-in), and the session ends with SIGINT to its group.
    """
    env = procutil.with_repo_path(ros_env)
    arm = tmp_path / 'arm.yaml'
    arm.write_text('/**/ebac_controller:\n  ros__parameters:\n'
                   '    joints: [arm_motor_joint]\n    feedback_joint: arm_link_joint\n')
    plan = plan_session(preset='paper', plant='none', params_file=str(arm),
                        commands_topic='/arm_effort_controller/commands',
                        output_dir=str(tmp_path / 'bags'))
    assert [p.name for p in plan.nodes] == ['ebac_controller', 'dpm_monitor', 'mcap_recorder']
    hogs = start_hogs(env)
    session = Session(plan, env, tmp_path)
    plant = None
    try:
        with open(tmp_path / 'plant.log', 'w') as log:
            plant = procutil.start_process(
                [sys.executable, str(PLANT), str(REPO / 'config' / 'paper.yaml'), str(RUN_S),
                 '--wait-subscribers', '2'], env, stdout=log)
            assert plant.wait(timeout=120.0) == 0
        time.sleep(1.0)
        session.killpg(signal.SIGINT)
        codes = session.wait_exit()
    finally:
        session.stop()
        if plant is not None:
            procutil.stop_process(plant)
        for hog in hogs:
            procutil.stop_process(hog)
    assert set(codes.values()) == {0}, {n: session.text(n)[-2000:] for n in session.procs}
    topics = _read_bag(_bag_of(tmp_path / 'bags'))
    metrics, dropped, unanswered = _check(topics)
    _assert_dropped_adds_up(topics, dropped, unanswered)
    late = re.search(r'late cycles (\d+), longest hold (\d+) samples',
                     (tmp_path / 'plant.log').read_text())
    assert late, (tmp_path / 'plant.log').read_text()
    longest_hold = int(late.group(2))
    print(f'the plant: {late.group(0)}')
    # Each hold is in the bag: the plant published no state for the samples it stepped late.
    joint = np.array(sorted({conv.stamp_to_ns(m.header.stamp)
                             for _, m in topics['/joint_states']}))
    assert int(round(np.max(np.diff(joint)) * 1e-6)) >= longest_hold - 1
    # The analysis takes the model the controller used (its config record's model_node).
    from analyze_helpers import strict_json
    from ebac_ros.tools.analyze import main as analyze
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(io.StringIO()):
        assert analyze([str(_bag_of(tmp_path / 'bags')), '--json', '--no-report',
                        '--quiet']) in (0, 1)
    doc = strict_json(out.getvalue())
    assert doc['config']['model_node'] == 'dpm_monitor'
    assert [s['kind'] for s in doc['segments']][:1] == ['step'], doc['segments']
    if longest_hold <= KEPT_TIME_HOLD_SAMPLES:
        # The hardware kept its time: what the package's loop did is the lockstep step.
        assert abs(metrics.overshoot_pct - _lockstep_overshoot()) <= 1.0
    else:
        # The stand-in hardware's own process was starved (it held one command for that many
        # samples, as a real joint moves on meanwhile): a figure of the host, not of the loop.
        print(f'the plant held a command {longest_hold} samples: the step is not compared '
              f'with lockstep (overshoot {metrics.overshoot_pct:.4f} %)')


def test_a_reset_in_a_separate_real_time_loop_steps_as_the_first_run(ros_env, tmp_path):
    """
    joint_sim's ~/reset mid-run: the next step overshoots no more than the lockstep run's.

    That holds where the loop kept its time; where the host held commands longer, the analysis
    of the second run reports that hold (its controller records' periodicity).

    It once overshot 604 % here: the controller judged joint_sim's republished model record on
    its loop thread (the sampled guard, 90 ms) while the joint held its last command open loop.
    """
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from std_srvs.srv import Trigger
    env = procutil.with_repo_path(ros_env)
    plan = plan_session(preset='paper', mode='realtime', duration_s=str(2 * RUN_S),
                        record='true', output_dir=str(tmp_path / 'bags'), loop='separate')
    hogs = start_hogs(env)
    session = Session(plan, env, tmp_path)
    context, node = procutil.driver_node(env, 'reset_client')
    client = node.create_client(Trigger, '/joint_sim/reset')
    try:
        assert session.wait_for(session.loop, 'first sample', 120.0)
        time.sleep(RUN_S * 0.5)
        assert client.wait_for_service(timeout_sec=30.0)
        future = client.call_async(Trigger.Request())
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        executor.spin_until_future_complete(future, timeout_sec=30.0)
        executor.shutdown()
        assert future.result() is not None and future.result().success
        assert session.procs[session.loop].wait(timeout=120.0) == 0
        time.sleep(1.0)
        session.killpg(signal.SIGINT)
        codes = session.wait_exit()
    finally:
        session.stop()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        for hog in hogs:
            procutil.stop_process(hog)
    assert set(codes.values()) == {0}, codes
    stamps, rec = _records(_read_bag(_bag_of(tmp_path / 'bags')))
    t_s = (stamps - stamps[0]) * 1e-9
    settled = np.nonzero((t_s > 0.5) & (rec['y'] > 0.9))[0]
    # The reset takes y from the settled 1 back to 0 (a command that answered a state of the
    # first run may still reach the joint after it and move it a little).
    restart = np.nonzero((np.arange(len(t_s)) > settled[0]) & (rec['y'] < 0.5))[0]
    assert restart.size, 'no reset seen in the records'
    second = (t_s >= t_s[restart[0]]) & (t_s <= t_s[restart[0]] + 2.0)
    metrics = step_metrics(t_s[second] - t_s[restart[0]], rec['y'][second], 0.0)
    # The longest a command was held while the step rose: the time between two answers (the
    # first answer's period spans the reset itself, with the joint at rest on a zero command).
    held_ms, kept = _kept_time(
        rec, np.nonzero(second & (t_s <= t_s[restart[0]] + RISE_WINDOW_S))[0][1:])
    print(f'\nafter the reset: overshoot {metrics.overshoot_pct:.4f} %, rise '
          f'{metrics.rise_time_s:.4f} s, longest hold {held_ms:.1f} ms')
    assert abs(rec['y'][second][-1] - 1.0) < 0.05
    if kept:
        # The loop kept its time: the restarted step is the lockstep step.
        assert abs(metrics.overshoot_pct - _lockstep_overshoot()) <= 1.0
        return
    # The host starved the loop (four processes and two hogs on two cores held commands for
    # 8-40 ms; an 18 ms hold once made 100 % overshoot, 24 ms another time none): no figure of
    # the method, but the analysis must say what that loop did.
    from ebac_ros.tools.analysis.analyzer import analyze_bag
    runs = [s for s in analyze_bag(_bag_of(tmp_path / 'bags')).segments if s.run == 1]
    assert runs, 'the analysis found no second run'
    assert runs[0].timing['periodicity_max_ms'] >= held_ms * (1.0 - 1e-9), runs[0].timing
    print(f'the loop held a command {held_ms:.1f} ms: the step is not compared with lockstep')
