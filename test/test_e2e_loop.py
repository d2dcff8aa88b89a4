"""
The composed loop process (``ebac_loop``: joint_sim and ebac_controller on one executor).

It runs the same two nodes as the separate processes: a lockstep run equals the core's
sampled simulation to 1e-12 (both presets), ``SetParameters`` gets the same answers as the
separate nodes give, and a change acts from the sample its config record names; killing the
monitor or the recorder does not slow it, and a recorder stalled at the end of a run still
gets every sample.
"""

import collections
import os
import signal
import statistics
import sys
import time

from ebac_ros.core import simulate_sampled
from ebac_ros.nodes import conversions as conv
from ebac_ros.nodes.executor import make_executor
from ebac_ros.nodes.qos import CONFIG_QOS, DATA_QOS
from ebac_ros.preset import build_controller, build_model, build_profile, load_preset
from ebac_ros.session import add_listener, overrides_yaml, plan_session, ros_args
from ebac_ros.wire.config import parse_config
from mcap.reader import make_reader
import numpy as np
import procutil
import pytest
import rclpy
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from sensor_msgs.msg import JointState
from std_msgs.msg import String

pytestmark = pytest.mark.e2e

MS = 1_000_000


class Probe:
    """The test's node: collects joint states, controller states and config records."""

    def __init__(self, env):
        self.context, self.node = procutil.driver_node(env, 'loop_probe')
        self.joint, self.state, self.config = [], [], []
        self.node.create_subscription(JointState, '/joint_states', self.joint.append, DATA_QOS)
        self.node.create_subscription(JointState, '/ebac_controller/state', self.state.append,
                                      DATA_QOS)
        self.node.create_subscription(String, '/ebac_controller/config',
                                      lambda m: self.config.append(parse_config(m.data)),
                                      CONFIG_QOS)
        self.executor = make_executor(self.context)
        self.executor.add_node(self.node)

    def spin_until(self, condition, timeout_s, procs=()):
        return procutil.spin_until(self.executor, condition, timeout_s, procs)

    def call(self, future, procs=()):
        assert self.spin_until(future.done, 20.0, procs)
        return future.result()

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def _start(plan, env, tmp_path):
    procs = {}
    for node in plan.nodes:
        overrides = tmp_path / f'{node.name}_overrides.yaml'
        overrides.write_text(overrides_yaml(node))
        cmd = [sys.executable, '-m', f'ebac_ros.nodes.{node.name}'] + ros_args(
            node, plan.params_files, overrides)
        procs[node.name] = procutil.start_process(cmd, env)
    return procs


def _run_to_the_end(plan, env, tmp_path, samples):
    """Run a lockstep plan to its end; return the probe with what it received."""
    probe = Probe(env)
    # The probe is a subscriber too: the loop waits for it before its first sample.
    add_listener(plan, ('/joint_states', '/ebac_controller/state'))
    procs = _start(plan, env, tmp_path)
    try:
        assert probe.spin_until(lambda: probe.joint, 60.0)
        probe.subscribers = {topic: sorted(i.node_name for i in
                                           probe.node.get_subscriptions_info_by_topic(topic))
                             for topic in ('/joint_states', '/effort_controller/commands')}
        assert probe.spin_until(lambda: procs['ebac_loop'].poll() is not None, 120.0)
        assert procs['ebac_loop'].returncode == 0
        assert probe.spin_until(lambda: len(probe.joint) >= samples, 10.0)
    finally:
        for proc in procs.values():
            procutil.stop_process(proc)
        probe.close()
    return probe


def _core_run(preset, t_end_s):
    values = load_preset(preset)
    sim = values['joint_sim']
    return simulate_sampled(build_model(sim), build_controller(values['ebac_controller']),
                            t_end_s, float(sim['period_s']),
                            build_profile(values['ebac_controller']), int(sim['substeps']),
                            sim['initial_state'])


@pytest.mark.parametrize('preset', ['paper', 'physical'])
def test_composed_lockstep_equals_the_core_sampled_simulation(ros_env, tmp_path, preset):
    env = procutil.with_repo_path(ros_env)
    plan = plan_session(preset=preset, mode='lockstep', duration_s='1.0', record='false')
    probe = _run_to_the_end(plan, env, tmp_path, 1001)
    run = _core_run(preset, 1.0)
    stamps = [conv.stamp_to_ns(m.header.stamp) for m in probe.joint]
    assert stamps == [k * MS for k in range(1001)]
    x = np.array([conv.joint_state_to_arrays(m).plant_state() for m in probe.joint])
    np.testing.assert_allclose(x, run.x, rtol=0, atol=1e-12)
    # The hand-over is a call: neither node of the loop subscribes to the other's topic.
    assert 'loop_probe' in probe.subscribers['/joint_states'], probe.subscribers
    assert 'ebac_controller' not in probe.subscribers['/joint_states'], probe.subscribers
    assert 'joint_sim' not in probe.subscribers['/effort_controller/commands'], probe.subscribers


def test_composed_lockstep_of_three_joints_equals_the_core_for_every_joint(ros_env, tmp_path):
    env = procutil.with_repo_path(ros_env)
    plan = plan_session(preset='paper', mode='lockstep', duration_s='0.5', record='false')
    plan.node('joint_sim')['joint_count'] = 3
    plan.node('ebac_controller')['joints'] = [f'motor_joint_{i}' for i in (1, 2, 3)]
    plan.node('ebac_controller')['feedback_joints'] = [f'link_joint_{i}' for i in (1, 2, 3)]
    probe = _run_to_the_end(plan, env, tmp_path, 501)
    run = _core_run('paper', 0.5)
    assert [conv.stamp_to_ns(m.header.stamp) for m in probe.joint] == [k * MS for k in range(501)]
    for i in (1, 2, 3):
        names = (f'motor_joint_{i}', f'link_joint_{i}')
        x = np.array([conv.joint_state_to_arrays(m, names).plant_state() for m in probe.joint])
        np.testing.assert_allclose(x, run.x, rtol=0, atol=1e-12)
    # ~/state describes the first joint's loop
    v = [conv.state_msg_to_control_output(m).v for m in probe.state]
    np.testing.assert_allclose(v, run.v, rtol=0, atol=1e-12)


REQUESTS = [
    ('/ebac_controller', Parameter('k_pf', value=80.0)),
    ('/ebac_controller', Parameter('alpha', value=5)),
    ('/ebac_controller', Parameter('k_pf', value=-1.0)),
    ('/ebac_controller', Parameter('law', value='pid')),
    ('/joint_sim', Parameter('period_s', value=0.002)),
    ('/joint_sim', Parameter('clock_period_s', value=0.02)),
]


def _answers(loop, ros_env, tmp_path):
    """Start a real-time session (``loop``), send REQUESTS, return the answers and records."""
    env = procutil.with_repo_path(ros_env)
    env['ROS_DOMAIN_ID'] = str(procutil.unique_domain_id())
    plan = plan_session(preset='paper', mode='realtime', duration_s='30.0', record='false',
                        loop=loop)
    # The answers compared are the parameters' validation; the guard's judgement depends on the
    # delay measured so far (a separate loop's first cycles, a loaded host) and is tested in
    # test_node_guard and the delay sweeps.
    plan.node('ebac_controller')['stability_guard'] = False
    probe = Probe(env)
    procs = _start(plan, env, tmp_path)
    answers = []
    try:
        assert probe.spin_until(lambda: len(probe.joint) > 50, 60.0, list(procs.values()))
        for node, param in REQUESTS:
            client = AsyncParameterClient(probe.node, node)
            assert probe.spin_until(lambda c=client: c.services_are_ready(), 20.0)
            result = probe.call(client.set_parameters([param])).results[0]
            answers.append((node, param.name, result.successful, result.reason))
        changed = len(probe.state)
        assert probe.spin_until(lambda: len(probe.config) >= 2 and len(probe.state)
                                > changed + 20, 20.0)
        got = probe.call(AsyncParameterClient(probe.node, '/ebac_controller').get_parameters(
            ['k_pf', 'alpha']))
    finally:
        for proc in procs.values():
            procutil.stop_process(proc)
        probe.close()
    return answers, [v.double_value for v in got.values], probe


def test_the_composed_nodes_answer_set_parameters_like_the_separate_ones(ros_env, tmp_path):
    composed, composed_values, probe = _answers('composed', ros_env, tmp_path)
    (tmp_path / 'separate').mkdir()
    separate, separate_values, _ = _answers('separate', ros_env, tmp_path / 'separate')
    assert composed == separate
    assert [ok for _n, _p, ok, _r in composed] == [True, False, False, False, False, True]
    for _node, name, ok, reason in composed:
        assert ok or reason.startswith(f'{name}:'), reason
    assert composed_values == separate_values == [80.0, 2.0]
    # The change acts from the sample its config record names: K_p(e) = K_pf (1 + alpha e^2),
    # or K_p = K_pf where e = r - K_p(e) x3 has no real root (the fixed-gain fallback, which a
    # step up of K_pf at rest takes: docs/model.md).
    record = probe.config[-1]
    assert record.sequence == 1 and record.parameters['k_pf'] == 80.0
    by_stamp = {conv.stamp_to_ns(m.header.stamp): conv.state_msg_to_control_output(m)
                for m in probe.state}
    stamps = sorted(by_stamp)
    first = stamps.index(record.stamp_ns)
    for stamp, k_pf in ((stamps[first - 1], 70.0), (stamps[first], 80.0)):
        out = by_stamp[stamp]
        ebac = k_pf * (1.0 + 2.0 * float(out.e) ** 2)
        assert float(out.k_p) in (pytest.approx(ebac, rel=1e-12), k_pf), (stamp, out)


def _rate_hz(probe, start_ns, end_ns):
    """Return the samples per second joint_sim stamped in [start, end) (its clock: wall time)."""
    stamps = [conv.stamp_to_ns(m.header.stamp) for m in probe.joint]
    return sum(start_ns <= t < end_ns for t in stamps) / ((end_ns - start_ns) * 1e-9)


@pytest.mark.parametrize('victim', ['dpm_monitor', 'mcap_recorder'])
def test_killing_the_monitor_or_the_recorder_leaves_the_loop_at_its_rate(ros_env, tmp_path,
                                                                         victim):
    env = procutil.with_repo_path(ros_env)
    plan = plan_session(preset='paper', mode='realtime', duration_s='60.0', record='true',
                        output_dir=str(tmp_path / 'bags'))
    plan.node('joint_sim')['loop_priority'] = 50   # the loop's own rate, not the machine's
    probe = Probe(env)
    procs = _start(plan, env, tmp_path)
    try:
        assert probe.spin_until(lambda: len(probe.joint) > 200, 60.0, list(procs.values()))
        procutil.spin_for(probe.executor, 3.0)
        killed_ns = time.time_ns()
        os.kill(procs[victim].pid, signal.SIGKILL)
        procs[victim].wait(timeout=10.0)
        procutil.spin_for(probe.executor, 9.0)
        assert procs['ebac_loop'].poll() is None
        # By the samples' own stamps: what this probe receives late does not count as slow.
        # From 4 s on: a killed reader's participant is dropped when its 3 s lease runs out
        # (config/fastdds.xml); until then the writers still send to it.
        # Medians of 1 s windows: a second the machine takes from the loop is load, not the
        # kill; a loop the dead reader blocks has every window after the lease near 0.
        second = 10**9
        before = statistics.median(_rate_hz(probe, killed_ns - i * second,
                                            killed_ns - (i - 1) * second) for i in (3, 2, 1))
        per_second = [_rate_hz(probe, killed_ns + i * second, killed_ns + (i + 1) * second)
                      for i in range(8)]
        after = statistics.median(per_second[4:])
        print(f'{victim} killed: the loop stamped {before:.0f} samples/s before, {after:.0f} '
              'after (medians of 1 s); per second after the kill: '
              + ', '.join(f'{r:.0f}' for r in per_second))
    finally:
        for proc in procs.values():
            procutil.stop_process(proc)
        probe.close()
    # The loop goes on at the rate the machine allows: a loop the dead reader blocked would
    # have every window after the lease near 0. (How close to the rate before is a benchmark
    # figure: the windows of one run vary by 30 % on a busy host, 695-983 samples/s here.)
    assert after >= 0.5 * before, (before, after, per_second)


def _affinities(pid):
    """Return {thread id: Cpus_allowed_list} of every thread of process ``pid``."""
    out = {}
    for tid in os.listdir(f'/proc/{pid}/task'):
        try:
            with open(f'/proc/{pid}/task/{tid}/status') as status:
                out[int(tid)] = next(line.split(':', 1)[1].strip() for line in status
                                     if line.startswith('Cpus_allowed_list'))
        except (FileNotFoundError, ProcessLookupError):
            pass    # a thread that ended meanwhile
    return out


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason='needs two CPUs')
def test_loop_cpu_keeps_its_cpu_for_the_loop_thread_and_moves_the_readers_off_it(ros_env,
                                                                                 tmp_path):
    env = procutil.with_repo_path(ros_env)
    allowed = sorted(os.sched_getaffinity(0))
    loop_cpu = allowed[-1]
    plan = plan_session(preset='paper', mode='realtime', duration_s='3.0', record='true',
                        output_dir=str(tmp_path / 'bags'), loop_cpu=str(loop_cpu))
    procs = _start(plan, env, tmp_path)
    try:
        loop = procs['ebac_loop']
        # The loop thread (the loop process's main thread) takes its CPU when the run starts.
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and loop.poll() is None:
            if _affinities(loop.pid).get(loop.pid) == str(loop_cpu):
                break
            time.sleep(0.05)
        assert _affinities(loop.pid)[loop.pid] == str(loop_cpu)
        for name in ('dpm_monitor', 'mcap_recorder'):
            threads = _affinities(procs[name].pid)
            assert len(threads) > 3      # the middleware's threads, not the main one alone
            listed = {c for text in threads.values() for part in text.split(',')
                      for c in _cpu_range(part)}
            assert listed == set(allowed[:-1]), (name, threads)
        assert loop.wait(timeout=60.0) == 0
    finally:
        for proc in procs.values():
            procutil.stop_process(proc)


def _cpu_range(part):
    first, _, last = part.partition('-')
    return range(int(first), int(last or first) + 1)


def test_a_recorder_that_stalls_at_the_end_of_the_run_still_gets_every_sample(ros_env, tmp_path):
    # The composed process ends with its run and destroys its writers; a reader that was
    # stalled (here: stopped for 2.5 s from the first sample, past joint_sim's own 2 s flush)
    # gets what it missed only while they live. Both nodes wait for acknowledgements first.
    # 501 samples: the writers keep the last 1000 for a reader that falls behind (qos.py).
    env = procutil.with_repo_path(ros_env)
    plan = plan_session(preset='paper', mode='lockstep', duration_s='0.5', record='true',
                        output_dir=str(tmp_path / 'bags'))
    plan.node('mcap_recorder')['path'] = str(tmp_path / 'stalled.mcap')
    probe = Probe(env)
    add_listener(plan, ('/joint_states',))
    procs = _start(plan, env, tmp_path)
    recorder = procs['mcap_recorder']
    try:
        assert probe.spin_until(lambda: probe.joint, 60.0, list(procs.values()))
        os.kill(recorder.pid, signal.SIGSTOP)
        time.sleep(2.5)
        os.kill(recorder.pid, signal.SIGCONT)
        assert probe.spin_until(lambda: procs['ebac_loop'].poll() is not None, 30.0)
        assert procs['ebac_loop'].returncode == 0
        assert procutil.stop_process(recorder) == 0
    finally:
        if recorder.poll() is None:
            os.kill(recorder.pid, signal.SIGCONT)
        for proc in procs.values():
            procutil.stop_process(proc)
        probe.close()
    counts = collections.Counter()
    with open(tmp_path / 'stalled.mcap', 'rb') as stream:
        for _schema, channel, _message in make_reader(stream).iter_messages():
            counts[channel.topic] += 1
    for topic in ('/joint_states', '/effort_controller/commands', '/ebac_controller/state'):
        assert counts.get(topic) == 501, (topic, counts)
