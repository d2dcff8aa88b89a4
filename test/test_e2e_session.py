"""
A ROS user's session, as ``ros2 launch ebac_ros ebac.launch.py`` runs it, with real processes.

The nodes and their parameters come from :func:`ebac_ros.session.plan_session`, the plan the
launch file starts; they run in one process group, as a terminal's foreground job, so Ctrl-C
is ``killpg(SIGINT)``. Checked: every node exits 0 with no traceback on SIGINT, on SIGINT twice
(the second during shutdown, as ``ros2 launch`` forwards the terminal's) and on SIGTERM, and the
recorder's bag is complete (rosbags reads it); a lockstep session with a client that joins the
graph, lists parameters and sets gains records a trajectory equal to the core's sampled
simulation with the same changes at the same samples, from sample 0, with no stall.
"""

import os
from pathlib import Path
import re
import signal
import subprocess
import sys
import time

from ebac_ros.core import simulate_sampled
from ebac_ros.nodes import conversions as conv
from ebac_ros.preset import build_controller, build_model, build_profile, load_preset
from ebac_ros.session import overrides_yaml, plan_session, ros_args
from ebac_ros.wire.config import parse_config
import numpy as np
import procutil
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient

pytestmark = pytest.mark.e2e

REPO = Path(__file__).resolve().parent.parent
#: Wall time of the lockstep session test (the issue's 10 minutes: EBAC_SESSION_TEST_S=600).
SESSION_S = float(os.environ.get('EBAC_SESSION_TEST_S', '30'))
SHUTDOWN_REPEATS = int(os.environ.get('EBAC_SHUTDOWN_REPEATS', '5'))
#: The real-time session's launch argument loop_cpu ('' = the launch's default, no pinning).
REALTIME_LOOP_CPU = os.environ.get('EBAC_SESSION_LOOP_CPU', '')
EXIT_TIMEOUT_S = 20.0
DONE_RE = re.compile(r'done: (\d+) samples in [0-9.]+ s.*?(\d+) missed, (\d+) stalls, '
                     r'(\d+) unsolicited')


class Session:
    """The plan's processes in one process group, each with its own log."""

    def __init__(self, plan, env, log_dir):
        self.plan = plan
        self.logs = {}
        self.procs = {}
        pgid = None
        for node in plan.nodes:
            overrides = Path(log_dir) / f'{node.name}_overrides.yaml'
            overrides.write_text(overrides_yaml(node, plan.namespace))
            cmd = [sys.executable, '-m', f'ebac_ros.nodes.{node.name}'] + ros_args(
                node, plan.params_files, overrides, plan.namespace, plan.remaps)
            self.logs[node.name] = Path(log_dir) / f'{node.name}.log'
            with open(self.logs[node.name], 'w') as log:
                proc = procutil.start_in_group(cmd, env, pgid, stdout=log,
                                               stderr=subprocess.STDOUT)
            pgid = proc.pid if pgid is None else pgid
            self.procs[node.name] = proc
        self.pgid = pgid
        #: The process that runs the plant's loop (ebac_loop when composed).
        self.loop = plan.loop_process

    def text(self, name):
        return self.logs[name].read_text(errors='replace')

    def wait_for(self, name, pattern, timeout_s):
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if re.search(pattern, self.text(name)):
                return True
            for node, proc in self.procs.items():
                assert proc.poll() is None, f'{node} exited early:\n{self.text(node)}'
            time.sleep(0.05)
        return False

    def killpg(self, sig):
        try:
            os.killpg(self.pgid, sig)
        except ProcessLookupError:
            pass            # every process has ended already (a run with a duration drains)

    def wait_exit(self, timeout_s=EXIT_TIMEOUT_S):
        end = time.monotonic() + timeout_s
        codes = {}
        for name, proc in self.procs.items():
            try:
                codes[name] = proc.wait(timeout=max(end - time.monotonic(), 0.1))
            except subprocess.TimeoutExpired:
                codes[name] = None
        return codes

    def stop(self):
        for proc in reversed(list(self.procs.values())):
            procutil.stop_process(proc)


def _bag_of(out_dir):
    bags = sorted(Path(out_dir).glob('*.mcap'))
    assert len(bags) == 1, bags
    return bags[0]


def _read_bag(path):
    """Return {topic: [(log_time_ns, msg)]} of a bag, read with rosbags (independent)."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import get_typestore, Stores
    store = get_typestore(Stores.ROS2_JAZZY)
    out = {}
    with AnyReader([Path(path)], default_typestore=store) as reader:
        for connection, log_ns, raw in reader.messages():
            out.setdefault(connection.topic, []).append(
                (log_ns, reader.deserialize(raw, connection.msgtype)))
    return out


def _summary_present(path):
    from mcap.reader import make_reader
    with open(path, 'rb') as stream:
        return make_reader(stream).get_summary() is not None


SHUTDOWNS = {
    'sigint_group': [signal.SIGINT],
    'sigint_group_twice': [signal.SIGINT, signal.SIGINT],
    'sigterm_group': [signal.SIGTERM],
}


#: The launch's default (composed) as often as the issue asks, the separate processes twice.
CASES = [(loop, how, repeat) for how in sorted(SHUTDOWNS)
         for loop, repeats in (('composed', SHUTDOWN_REPEATS), ('separate', 2))
         for repeat in range(min(repeats, SHUTDOWN_REPEATS))]


@pytest.mark.parametrize('loop, how, repeat', CASES)
def test_every_node_exits_0_without_traceback_and_the_bag_is_complete(ros_env, tmp_path, loop,
                                                                      how, repeat):
    env = procutil.with_repo_path(ros_env)
    plan = plan_session(preset='paper', mode='realtime', record='true', loop=loop,
                        output_dir=str(tmp_path / 'bags'))
    session = Session(plan, env, tmp_path)
    try:
        assert session.wait_for(session.loop, 'first sample', 60.0), session.text(session.loop)
        time.sleep(0.5 + 0.1 * repeat)
        for i, sig in enumerate(SHUTDOWNS[how]):
            if i:
                time.sleep(0.15)   # the second Ctrl-C lands while the nodes shut down
            session.killpg(sig)
        codes = session.wait_exit()
    finally:
        session.stop()
    outputs = {name: session.text(name) for name in session.procs}
    assert codes == dict.fromkeys(session.procs, 0), outputs
    for name, text in outputs.items():
        assert 'Traceback' not in text and 'FATAL' not in text, f'{name}:\n{text}'
    bag = _bag_of(tmp_path / 'bags')
    assert _summary_present(bag), f'{bag} has no summary'
    topics = _read_bag(bag)
    assert len(topics.get('/joint_states', ())) > 100
    # What the recorder had received went into the bag (it drains its subscriptions on either
    # signal), what it missed it counted (its final loss record); only what was still in
    # flight when the processes stopped may be neither.
    published = int(DONE_RE.search(outputs[session.loop]).group(1))
    lost = _recorder_missed(topics).get('/joint_states', 0)
    recorded = len(topics['/joint_states'])
    assert published - max(50, published // 100) <= recorded + lost <= published, (
        recorded, lost, published)
    configs = [parse_config(m.data) for _, m in topics['/ebac_controller/config']]
    assert configs[0].sequence == 0 and configs[0].parameters['k_pf'] == 70.0


def _recorder_missed(topics):
    """Return {topic: missed} of the recorder's final loss record in the bag."""
    from ebac_ros.wire import losses
    records = [losses.parse_losses(m.data) for _, m in topics.get('/mcap_recorder/losses', ())]
    assert records and records[-1].final, 'no final loss record in the bag'
    return {topic: counts.missed for topic, counts in records[-1].topics.items()}


def _client_session(context, session_s):
    """
    Join the graph, list the controller's parameters and set a gain every 10 s for session_s.

    As ``ros2 param list`` and ``ros2 param set`` would; returns whether each set succeeded.
    """
    client_node = rclpy.create_node('session_client', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(client_node)
    results = []
    try:
        client = AsyncParameterClient(client_node, '/ebac_controller')
        assert client.wait_for_services(timeout_sec=20.0)
        end = time.monotonic() + session_s
        k_pf = [70.0, 65.0, 72.0, 68.0]
        while time.monotonic() < end:
            listed = client.list_parameters()
            executor.spin_until_future_complete(listed, timeout_sec=10.0)
            assert listed.done() and 'k_pf' in listed.result().result.names
            future = client.set_parameters([Parameter('k_pf', value=k_pf[
                (len(results) + 1) % len(k_pf)])])
            executor.spin_until_future_complete(future, timeout_sec=10.0)
            result = future.result().results[0]
            results.append((result.successful, result.reason))
            time.sleep(min(10.0, max(end - time.monotonic(), 0.0)))
    finally:
        executor.shutdown()
        client_node.destroy_node()
    return results


def _run_with_client(plan, env, tmp_path, guard_may_refuse=False):
    """
    Run ``plan`` as the launch does with the client of :func:`_client_session`, then SIGINT.

    Checks every exit code and every set: each accepted, or with ``guard_may_refuse`` (real
    time: the guard judges the gains at the delay it measured, which a loaded host raises)
    refused by the stability guard with its reason. Returns (session, the successful flags of
    the sets, the loop's log, its ``done`` line match).
    """
    session = Session(plan, env, tmp_path)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=int(env['ROS_DOMAIN_ID']))
    set_results = []
    try:
        assert session.wait_for(session.loop, 'first sample', 60.0), session.text(session.loop)
        set_results = _client_session(context, SESSION_S)
        session.killpg(signal.SIGINT)
        codes = session.wait_exit(60.0)
    finally:
        rclpy.try_shutdown(context=context)
        session.stop()
    assert codes == dict.fromkeys(session.procs, 0), {
        name: session.text(name)[-2000:] for name in session.procs}
    assert set_results
    for ok, reason in set_results:
        assert ok or (guard_may_refuse and 'refused by the stability guard' in reason
                      and 'delay' in reason), reason
    set_results = [ok for ok, _reason in set_results]
    loop_log = session.text(session.loop)
    done = DONE_RE.search(loop_log)
    assert done, loop_log
    return session, set_results, loop_log, done


def test_a_lockstep_session_with_a_client_equals_the_core_from_sample_0(ros_env, tmp_path):
    env = procutil.with_repo_path(ros_env)
    plan = plan_session(preset='paper', mode='lockstep', duration_s='1e6', record='true',
                        output_dir=str(tmp_path / 'bags'))
    values = load_preset('paper')
    session, set_results, loop_log, done = _run_with_client(plan, env, tmp_path)
    samples, missed, stalls, unsolicited = (int(g) for g in done.groups())

    topics = _read_bag(_bag_of(tmp_path / 'bags'))
    joints = topics['/joint_states']
    stamps = np.array([conv.stamp_to_ns(m.header.stamp) for _, m in joints])
    # From sample 0, every sample, in order: the bag holds the whole run.
    np.testing.assert_array_equal(stamps, np.arange(len(stamps)) * 1_000_000)
    assert len(stamps) >= samples - 1
    log_ns = np.array([t for t, _ in joints])
    gap_s = float(np.max(np.diff(log_ns))) * 1e-9
    # The gains as the controller's config records say, from the sample each names.
    records = [parse_config(m.data) for _, m in topics['/ebac_controller/config']]
    assert records[0].stamp_ns is None
    changes = [(r.stamp_ns // 1_000_000, build_controller({**values['ebac_controller'],
                                                           **r.parameters}))
               for r in records[1:]]
    assert len(changes) == len(set_results)
    model = build_model(values['joint_sim'])
    run = simulate_sampled(model, build_controller(values['ebac_controller']),
                           (len(stamps) - 1) * 1e-3, 1e-3,
                           build_profile(values['ebac_controller']), changes=changes)
    x = np.array([[m.position[0], m.velocity[0], m.position[1], m.velocity[1]]
                  for _, m in joints])
    np.testing.assert_allclose(x, run.x, rtol=0, atol=1e-9)
    print(f'lockstep session: {samples} samples in {SESSION_S:g} s, {len(changes)} gain '
          f'changes, {stalls} stalls, largest gap between joint states {gap_s * 1e3:.1f} ms')
    # Exact whatever happened (above); and nothing outside the loop held it up.
    stall_lines = [line for line in loop_log.splitlines() if 'stall' in line]
    assert (missed, stalls, unsolicited) == (0, 0, 0), '\n'.join([done.group(0)] + stall_lines)


def test_a_realtime_session_with_a_client_answers_every_sample_or_counts_it(ros_env, tmp_path):
    """The launch's default mode: every sample answered, dropped or counted as lost."""
    env = procutil.with_repo_path(ros_env)
    plan = plan_session(preset='paper', mode='realtime', duration_s='1e6', record='true',
                        output_dir=str(tmp_path / 'bags'), loop_cpu=REALTIME_LOOP_CPU)
    session, set_results, loop_log, done = _run_with_client(plan, env, tmp_path,
                                                            guard_may_refuse=True)
    samples, missed, stalls, unsolicited = (int(g) for g in done.groups())
    skipped = int(re.search(r'(\d+) skipped \(late timer\)', loop_log).group(1))
    topics = _read_bag(_bag_of(tmp_path / 'bags'))
    joint_stamps = [conv.stamp_to_ns(m.header.stamp) for _, m in topics['/joint_states']]
    state_stamps = [conv.stamp_to_ns(m.header.stamp)
                    for _, m in topics['/ebac_controller/state']]
    print(f'real-time session: {samples} samples in {SESSION_S:g} s, {missed} without their '
          f'command at the next tick, {skipped} skipped (tick reached late), {len(set_results)} '
          f'gain changes, loop_cpu {REALTIME_LOOP_CPU or "-"}')
    # Counts that add up, on any machine: every published sample is in the bag or counted by
    # the recorder as missed (its final loss record), but for the last tens of ms that the same
    # SIGINT may cut off; each controller record answers a sample (one the bag lacks is one the
    # recorder missed); a sample without a record in the bag was dropped by the controller
    # (newest-state semantics), or its record was missed, or it is in the cut-off tail; no
    # command answers no sample. How many commands came back in time is a benchmark figure
    # (bench_realtime.py), printed here.
    missed_by = _recorder_missed(topics)
    lost_joint = missed_by.get('/joint_states', 0)
    lost_records = missed_by.get('/ebac_controller/state', 0)
    tail = 50
    print(f'recorder missed {lost_joint} joint states and {lost_records} controller records')
    assert 0 <= samples - len(joint_stamps) - lost_joint <= tail, (
        samples, len(joint_stamps), lost_joint)
    assert joint_stamps == sorted(joint_stamps)
    assert len(set(state_stamps) - set(joint_stamps)) <= lost_joint
    dropped = int(topics['/ebac_controller/state'][-1][1].position[
        list(topics['/ebac_controller/state'][-1][1].name).index('dropped_states')])
    unanswered = set(joint_stamps) - set(state_stamps)
    assert len(unanswered) <= dropped + lost_records + tail, (
        len(unanswered), dropped, lost_records)
    assert unsolicited == 0, done.group(0)


@pytest.mark.parametrize('loop', ['composed', 'separate'])
def test_a_lockstep_launch_bag_holds_every_pole_report_of_its_run(ros_env, tmp_path, loop):
    # As `ros2 launch ... mode:=lockstep duration_s:=2.0` runs it: nothing waits for joint_sim
    # but the plan's own nodes; the monitor and the recorder end by themselves once drained,
    # and the launch's Shutdown (SIGINT to the rest) comes when plan.last_process has ended.
    from analyze_helpers import analyze_main
    env = procutil.with_repo_path(ros_env)
    plan = plan_session(preset='paper', mode='lockstep', duration_s='2.0', record='true',
                        loop=loop, output_dir=str(tmp_path / 'bags'))
    assert plan.last_process == 'mcap_recorder'
    session = Session(plan, env, tmp_path)
    try:
        last = session.procs[plan.last_process]
        try:
            last.wait(timeout=120.0)
        except subprocess.TimeoutExpired:
            pytest.fail('the recorder did not end by itself:\n'
                        + '\n'.join(session.text(n)[-1500:] for n in session.procs))
        ended = {name: proc.poll() for name, proc in session.procs.items()}
        for proc in session.procs.values():    # the launch's Shutdown: SIGINT to the rest
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        codes = session.wait_exit()
    finally:
        session.stop()
    outputs = {name: session.text(name) for name in session.procs}
    # the monitor and the recorder had ended by themselves before the Shutdown, with code 0
    assert ended['dpm_monitor'] == 0 and ended['mcap_recorder'] == 0, (ended, outputs)
    assert codes == dict.fromkeys(session.procs, 0), outputs
    for name, text in outputs.items():
        assert 'Traceback' not in text, f'{name}:\n{text}'
    bag = _bag_of(tmp_path / 'bags')
    topics = _read_bag(bag)
    samples = int(DONE_RE.search(outputs[session.loop]).group(1))
    assert samples == 2001
    assert len(topics['/joint_states']) == len(topics['/ebac_controller/state']) == samples
    stamps = [conv.stamp_to_ns(m.header.stamp) for _, m in topics['/dpm_monitor/poles']]
    # one report per 10 ms of sample time, from 0 to 2.0 s: every report of the run
    assert sorted(stamps) == [k * 10_000_000 for k in range(201)]
    assert len(topics['/dpm_monitor/dominant']) == 201
    assert ('the loop has ended: 2001 records taken, 201 reports published, 0 lost'
            in outputs['dpm_monitor'])
    doc, _err = analyze_main(bag, expect=0)
    rows = {c['topic']: c for c in doc['coverage']}
    assert rows['/dpm_monitor/poles']['count'] == rows['/dpm_monitor/poles']['expected'] == 201


def test_a_realtime_launch_bag_holds_every_report_the_monitor_published(ros_env, tmp_path):
    # `ros2 launch ... duration_s:=3.0` in real time: the loop may skip late ticks, but what
    # the controller and the monitor published is all in the bag, the monitor having answered
    # every record before it ended, and the analysis lists no coverage problem.
    from ebac_ros.tools.analysis.analyzer import analyze_bag
    env = procutil.with_repo_path(ros_env)
    plan = plan_session(preset='paper', mode='realtime', duration_s='3.0', record='true',
                        output_dir=str(tmp_path / 'bags'))
    session = Session(plan, env, tmp_path)
    try:
        try:
            session.procs[plan.last_process].wait(timeout=120.0)
        except subprocess.TimeoutExpired:
            pytest.fail('the recorder did not end by itself:\n'
                        + '\n'.join(session.text(n)[-1500:] for n in session.procs))
        for proc in session.procs.values():    # the launch's Shutdown: SIGINT to the rest
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        codes = session.wait_exit()
    finally:
        session.stop()
    outputs = {name: session.text(name) for name in session.procs}
    assert codes == dict.fromkeys(session.procs, 0), outputs
    # In real time the monitor takes the newest record (input_policy newest) and counts the
    # records it skipped: taken and skipped are every record the controller sent.
    ended = re.search(r'the loop has ended: (\d+) records taken, (\d+) reports published, '
                      r'(\d+) skipped', outputs['dpm_monitor'])
    assert ended, outputs['dpm_monitor'][-2000:]
    taken, published, skipped = (int(g) for g in ended.groups())
    topics = _read_bag(_bag_of(tmp_path / 'bags'))
    states = [conv.stamp_to_ns(m.header.stamp) for _, m in topics['/ebac_controller/state']]
    assert taken + skipped == len(states)
    assert len(topics['/dpm_monitor/poles']) == len(topics['/dpm_monitor/dominant']) == published
    # Each report is of a record the bag holds, the reports at least the monitor's period
    # apart (its decimation rule). How many there are is the monitor's share of the CPU (a
    # starved one reports the newest record less often), not a fact of any machine.
    reported = [conv.stamp_to_ns(m.header.stamp) for _, m in topics['/dpm_monitor/poles']]
    assert set(reported) <= set(states)
    assert min(np.diff(reported)) >= 10_000_000
    analysis = analyze_bag(_bag_of(tmp_path / 'bags'))   # gaps of skipped ticks may be listed
    coverage = [p.text for p in analysis.problem_records if p.kind == 'coverage']
    assert not coverage, coverage
    rows = {c.topic: c for c in analysis.coverage}
    assert rows['/dpm_monitor/poles'].count == published
