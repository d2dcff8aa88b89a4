"""
The live nodes as real processes: install tree, gain changes, lockstep equality, bad input.

Every process is started with procutil (own session) and stopped by pid in a finally block.
The test's own node (the listener) lives in its own rclpy Context on the test's domain.
"""

import math
import os
from pathlib import Path
import sys

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from ebac_ros.core import analyze_poles, evaluate, simulate_sampled
from ebac_ros.nodes import conversions as conv
from ebac_ros.nodes.executor import make_executor
from ebac_ros.nodes.qos import COMMAND_QOS, DATA_QOS
from ebac_ros.preset import build_controller, build_model, build_profile, load_preset
from ebac_ros.wire import cdr
import numpy as np
import procutil
import pytest
import rclpy
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

pytestmark = pytest.mark.e2e

REPO = Path(__file__).resolve().parent.parent
PRESET = REPO / 'config' / 'paper.yaml'
VALUES = load_preset('paper')
MODEL = build_model(VALUES['joint_sim'])
PARAMS = build_controller(VALUES['ebac_controller'])
MS = 1_000_000


class Listener:
    """The test's node: raw subscriptions with arrival order, publishers for bad input."""

    def __init__(self, env, topics):
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=int(env['ROS_DOMAIN_ID']))
        self.node = rclpy.create_node('e2e_listener', context=self.context)
        self.raw = {topic: [] for topic in topics}
        self.subs = {topic: self.node.create_subscription(
            JointState, topic, self.raw[topic].append, DATA_QOS, raw=True) for topic in topics}
        self.executor = make_executor(self.context)
        self.executor.add_node(self.node)

    def spin_until(self, condition, timeout_s, procs=()):
        return procutil.spin_until(self.executor, condition, timeout_s, procs)

    def wait_connected(self, procs, timeout_s=60.0):
        """
        Spin until every subscription but /joint_states has a publisher.

        joint_sim only waits for its own subscribers; discovery of the other publishers can take
        seconds on a loaded machine, so a test starts joint_sim after this.
        """
        subs = [sub for topic, sub in self.subs.items() if topic != '/joint_states']
        assert self.spin_until(lambda: all(s.get_publisher_count() >= 1 for s in subs),
                               timeout_s, procs), 'the nodes did not connect'

    def spin_for(self, wall_s):
        procutil.spin_for(self.executor, wall_s)

    def decoded(self, topic):
        msgs = [deserialize_message(data, JointState) for data in self.raw[topic]]
        return sorted(msgs, key=lambda m: conv.stamp_to_ns(m.header.stamp))

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


@pytest.fixture
def env(ros_env, monkeypatch):
    """ros_env for the children, and the same discovery settings for this process."""
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', ros_env['ROS_AUTOMATIC_DISCOVERY_RANGE'])
    monkeypatch.setenv('ROS_LOG_DIR', ros_env['ROS_LOG_DIR'])
    return procutil.with_repo_path(ros_env)


def node_cmd(name, *params, executable=None, params_file=PRESET):
    head = [executable] if executable else [sys.executable, '-m', f'ebac_ros.nodes.{name}']
    cmd = head + ['--ros-args', '--params-file', params_file]
    for param in params:
        cmd += ['-p', param]
    return cmd


def stop_all(procs):
    for proc in reversed(procs):
        procutil.stop_process(proc)


def test_nodes_start_from_the_colcon_install_and_talk(colcon_install, env):
    install_env = colcon_install.env(env)
    install_env['PYTHONPATH'] = os.pathsep.join(
        p for p in install_env['PYTHONPATH'].split(os.pathsep) if p != str(REPO))
    params_file = colcon_install.prefix / 'share' / 'ebac_ros' / 'config' / 'paper.yaml'
    assert params_file.is_file()
    exe = {name: colcon_install.lib_dir / name
           for name in ('joint_sim', 'ebac_controller', 'dpm_monitor')}
    for path in exe.values():
        assert path.is_file() and os.access(path, os.X_OK), path
    listener = Listener(install_env, ['/ebac_controller/state', '/dpm_monitor/poles',
                                      '/joint_states'])
    procs = []
    try:
        for name in ('ebac_controller', 'dpm_monitor'):
            procs.append(procutil.start_process(node_cmd(
                name, 'use_sim_time:=true', executable=exe[name], params_file=params_file),
                install_env))
        listener.wait_connected(procs)
        sim = procutil.start_process(node_cmd(
            'joint_sim', 'duration_s:=0.2', 'wait_for_subscribers:=2', 'start_delay_s:=0.5',
            executable=exe['joint_sim'], params_file=params_file), install_env)
        procs.append(sim)
        assert listener.spin_until(lambda: sim.poll() is not None, 90.0), 'joint_sim runs on'
        assert sim.returncode == 0
        assert listener.spin_until(
            lambda: len(listener.raw['/ebac_controller/state']) >= 201
            and len(listener.raw['/dpm_monitor/poles']) >= 21, 10.0)
        states = listener.decoded('/ebac_controller/state')
        assert [conv.stamp_to_ns(s.header.stamp) for s in states] == [k * MS
                                                                      for k in range(201)]
        poles = listener.decoded('/dpm_monitor/poles')
        assert [conv.stamp_to_ns(p.header.stamp) for p in poles] == [k * 10 * MS
                                                                     for k in range(21)]
        for proc in procs[:2]:
            assert proc.poll() is None, 'a node stopped by itself'
    finally:
        stop_all(procs)
        listener.close()


def test_lockstep_run_equals_simulate_sampled(env):
    listener = Listener(env, ['/joint_states', '/ebac_controller/state'])
    procs = []
    try:
        for name in ('ebac_controller', 'dpm_monitor'):
            procs.append(procutil.start_process(node_cmd(name, 'use_sim_time:=true'), env))
        listener.wait_connected(procs)
        sim = procutil.start_process(node_cmd(
            'joint_sim', 'use_sim_time:=true', 'duration_s:=1.0', 'wait_for_subscribers:=2',
            'start_delay_s:=0.5'), env)
        procs.append(sim)
        assert listener.spin_until(lambda: sim.poll() is not None, 120.0)
        assert sim.returncode == 0
        assert listener.spin_until(
            lambda: len(listener.raw['/ebac_controller/state']) >= 1001, 10.0)
    finally:
        stop_all(procs)
        listener.close()
    run = simulate_sampled(MODEL, PARAMS, 1.0, 1e-3, build_profile(VALUES['ebac_controller']),
                           int(VALUES['joint_sim']['substeps']))
    joints = [conv.joint_state_to_arrays(m) for m in listener.decoded('/joint_states')]
    assert [j.stamp_ns for j in joints] == [k * MS for k in range(1001)]
    x = np.array([j.plant_state() for j in joints])
    np.testing.assert_allclose(x[:, 2], run.x[:, 2], rtol=0.0, atol=1e-9)
    np.testing.assert_allclose(x, run.x, rtol=0.0, atol=1e-9)
    states = [conv.state_msg_to_control_output(m)
              for m in listener.decoded('/ebac_controller/state')]
    np.testing.assert_allclose([s.y for s in states], run.y, rtol=0.0, atol=1e-9)
    np.testing.assert_allclose([s.v for s in states], run.v, rtol=0.0, atol=1e-9)


def _future(listener, future, timeout_s=10.0):
    assert listener.spin_until(future.done, timeout_s), 'no answer from the parameter service'
    return future.result()


def _kpf_of(state):
    # The law K_p = K_pf (1 + alpha e^2) (alpha = 2 in this test) read back from a record.
    return state.k_p / (1.0 + 2.0 * state.e ** 2)


def test_a_gain_change_takes_effect_within_one_sample_and_bad_values_are_refused(env):
    topics = ['/ebac_controller/state', '/dpm_monitor/poles', '/joint_states']
    listener = Listener(env, topics)
    states_raw = listener.raw['/ebac_controller/state']
    procs = []
    try:
        for name in ('ebac_controller', 'dpm_monitor'):
            procs.append(procutil.start_process(node_cmd(name, 'use_sim_time:=true'), env))
        listener.wait_connected(procs)
        procs.append(procutil.start_process(node_cmd(
            'joint_sim', 'use_sim_time:=true', 'duration_s:=600.0', 'wait_for_subscribers:=2',
            'start_delay_s:=0.5'), env))
        assert listener.spin_until(lambda: len(states_raw) >= 300, 60.0, procs)
        client = AsyncParameterClient(listener.node, 'ebac_controller')
        assert listener.spin_until(client.services_are_ready, 10.0)

        result = _future(listener, client.set_parameters([Parameter('k_pf', value=60.0)]))
        answered_at = len(states_raw)
        assert result.results[0].successful, result.results[0].reason
        assert listener.spin_until(lambda: len(states_raw) >= answered_at + 300, 30.0, procs)

        refused = {}
        for name, value in (('k_pf', -1.0), ('alpha', 5), ('alpha', 'abc'),
                            ('alpha', math.nan), ('k_vf', math.inf)):
            answer = _future(listener, client.set_parameters([Parameter(name, value=value)]))
            refused[(name, repr(value))] = answer.results[0]
        values = _future(listener, client.get_parameters(['k_pf', 'alpha', 'k_vf'])).values
        checked_at = len(states_raw)
        assert listener.spin_until(lambda: len(states_raw) >= checked_at + 50, 30.0, procs)
        # The monitor runs behind the loop on a loaded machine: wait for its poles of the
        # samples just checked (it reports one sample in ten).
        last_ns = cdr.stamp_ns_of(states_raw[checked_at + 49])
        poles_raw = listener.raw['/dpm_monitor/poles']
        assert listener.spin_until(lambda: poles_raw and cdr.stamp_ns_of(poles_raw[-1])
                                   >= last_ns - 20 * MS, 30.0, procs), 'the monitor fell behind'
    finally:
        stop_all(procs)
        listener.close()

    for (name, value), res in refused.items():
        assert not res.successful, f'{name} = {value} was accepted'
        assert res.reason.startswith(f'{name}: '), res.reason
    assert 'write 5.0' in refused[('alpha', '5')].reason
    assert [v.double_value for v in values] == [60.0, 2.0, 5.5]

    # The states in arrival order: K_pf 70 until the change, 60 from the sample after it.
    arrival = [conv.state_msg_to_control_output(deserialize_message(d, JointState))
               for d in states_raw]
    kpf = np.array([_kpf_of(s) for s in arrival])
    old = np.isclose(kpf, 70.0, rtol=1e-9)
    new = np.isclose(kpf, 60.0, rtol=1e-9)
    assert np.all(old | new)
    switch = int(np.argmax(new))
    assert switch > 0 and np.all(old[:switch]) and np.all(new[switch:])
    # Lockstep keeps one sample in flight: at most one old-gain record after the answer.
    assert switch <= answered_at + 1
    assert np.all(new[checked_at:]), 'a refused value changed the gains'

    # The monitor's poles follow: the first poles at or after the switch use the new gains.
    by_stamp = {conv.stamp_to_ns(m.header.stamp): m for m in listener.decoded('/joint_states')}
    state_at = {conv.stamp_to_ns(m.header.stamp): conv.state_msg_to_control_output(m)
                for m in listener.decoded('/ebac_controller/state')}
    switch_ns = min(s for s, st in state_at.items() if np.isclose(_kpf_of(st), 60.0))
    later = [m for m in listener.decoded('/dpm_monitor/poles')
             if conv.stamp_to_ns(m.header.stamp) >= switch_ns]
    first = later[0]
    stamp_ns = conv.stamp_to_ns(first.header.stamp)
    st = state_at[stamp_ns]
    x3 = conv.feedback_of(by_stamp[stamp_ns], 'link_joint')[1]
    expected = analyze_poles(MODEL, st.k_p, st.k_v, x3)
    np.testing.assert_allclose(conv.poles_from_msg(first), expected.poles, rtol=1e-9)
    assert stamp_ns - switch_ns <= 10 * MS


def test_malformed_and_missing_joint_states_get_safe_commands(env):
    listener = Listener(env, [])
    commands, diagnostics = [], []
    node = listener.node
    node.create_subscription(Float64MultiArray, '/effort_controller/commands', commands.append,
                             COMMAND_QOS)
    node.create_subscription(DiagnosticArray, '/diagnostics', diagnostics.append, 100)
    pub = node.create_publisher(JointState, '/joint_states', DATA_QOS)
    procs = []

    def send(msg):
        n = len(commands)
        pub.publish(msg)
        assert listener.spin_until(lambda: len(commands) > n, 10.0, procs), 'no command'
        return list(commands[-1].data)

    def controller_status(level):
        return [s for a in diagnostics for s in a.status
                if s.name.startswith('ebac_controller') and s.level == level]

    try:
        procs.append(procutil.start_process(
            node_cmd('ebac_controller', 'state_timeout_s:=0.2'), env))
        assert listener.spin_until(lambda: pub.get_subscription_count() >= 1
                                   and node.count_publishers('/effort_controller/commands'),
                                   30.0, procs)
        listener.spin_for(0.5)
        good = conv.arrays_to_joint_state(1 * MS, [0.0, 0.0, 0.004, 0.1], 0.0)
        no_link = conv.arrays_to_joint_state(2 * MS, [0.0, 0.0, 0.004, 0.1], 0.0)
        no_link.name = ['motor_joint', 'elbow_joint']
        nan = conv.arrays_to_joint_state(3 * MS, [0.0, 0.0, math.nan, 0.1], 0.0)
        short = conv.arrays_to_joint_state(4 * MS, [0.0, 0.0, 0.004, 0.1], 0.0)
        short.velocity = [0.0]
        for bad in (no_link, nan, short):
            assert send(bad) == [0.0]
        assert listener.spin_until(lambda: controller_status(DiagnosticStatus.WARN), 5.0, procs)
        assert any('malformed' in s.message for s in controller_status(DiagnosticStatus.WARN))
        # Still running and computing: a good state gets the E-BAC command.
        v = float(evaluate(PARAMS, 1.0, 0.004, 0.1).v)
        assert send(good) == [v]
        # States stop: the controller publishes 0.0 and an ERROR.
        n = len(commands)
        assert listener.spin_until(lambda: controller_status(DiagnosticStatus.ERROR), 5.0, procs)
        assert len(commands) > n and list(commands[-1].data) == [0.0]
        assert procs[0].poll() is None
    finally:
        stop_all(procs)
        listener.close()
