"""
Two arms in one graph, as two ``ros2 launch ... namespace:=arm1`` / ``arm2`` sessions would run.

Each arm is the launch's plan (:func:`ebac_ros.session.plan_session`) with its own namespace,
preset and gains, a process per node (the controller in its own process), in lockstep; one
recorder records both (``namespaces:=[/arm1, /arm2]``). Checked: no cross-talk (each arm's
recorded trajectory equals its own ``simulate_sampled`` from sample 0), each stability guard
judges its own arm's model (a gain unstable on one model and stable on the other is refused
by the arm it is unstable on), each monitor describes its own model, the status names carry
the namespace, ``ebac_analyze --namespace`` reports each arm, a third publisher on
``/arm1/joint_states`` is reported as ERROR by arm1's controller only, and a second writer of
``/arm2/effort_controller/commands`` by arm2's. Also: the recorder records what its remaps
name, and a namespaced session as the launch starts it records its arm from sample 0.
"""

import json
import os
from pathlib import Path
import subprocess
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from ebac_ros.core import simulate_sampled
from ebac_ros.core.guard import find_unstable_point
from ebac_ros.nodes import conversions as conv
from ebac_ros.nodes.qos import DATA_QOS, DIAGNOSTICS_QOS
from ebac_ros.preset import (build_controller, build_model, build_profile, check_params_files,
                             load_preset)
from ebac_ros.session import add_listener, overrides_yaml, plan_session, ros_args
from ebac_ros.tools.analysis.analyzer import AnalysisOptions, analyze_bag
from ebac_ros.tools.analyze import main as analyze_main
from ebac_ros.wire import topics
from ebac_ros.wire.config import parse_config
import numpy as np
import procutil
import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

pytestmark = pytest.mark.e2e

#: Per arm: its preset, its own gains (an arm-specific key and a wildcard key) and a value of
#: k_vf that its guard must refuse (unstable on its model, stable on the other arm's).
ARMS = {
    '/arm1': ('paper', '/arm1/ebac_controller:\n  ros__parameters:\n    k_pf: 65.0\n', 0.05),
    '/arm2': ('physical', '/**/ebac_controller:\n  ros__parameters:\n    k_pf: 0.45\n', 0.5),
}
#: What the shared recorder must subscribe to before an arm's first sample (its start gate).
RECORDED = (topics.JOINT_STATES, topics.CONTROLLER_STATE, topics.COMMANDS, topics.POLES,
            topics.DOMINANT, '/joint_sim/config', '/ebac_controller/config',
            '/dpm_monitor/config')
#: Wall time the arms run after both started (lockstep: thousands of samples each).
RUN_S = 4.0
MS = 1_000_000


def _start_arm(namespace, tmp_path, env, record=False, duration_s='1e6', loop='separate'):
    preset, gains, _refused = ARMS[namespace]
    extra = tmp_path / f'{namespace.strip("/")}_gains.yaml'
    extra.write_text(gains)
    plan = plan_session(preset=preset, mode='lockstep', duration_s=duration_s,
                        record=str(record), loop=loop, namespace=namespace,
                        params_file=str(extra), output_dir=str(tmp_path / 'bags'))
    if not record:
        add_listener(plan, RECORDED)    # the shared recorder
    procs, logs = {}, {}
    for node in plan.nodes:
        overrides = tmp_path / f'{namespace.strip("/")}_{node.name}_overrides.yaml'
        overrides.write_text(overrides_yaml(node, plan.namespace))
        cmd = [sys.executable, '-m', f'ebac_ros.nodes.{node.name}'] + ros_args(
            node, plan.params_files, overrides, plan.namespace, plan.remaps)
        logs[node.name] = tmp_path / f'{namespace.strip("/")}_{node.name}.log'
        with open(logs[node.name], 'w') as log:
            procs[node.name] = procutil.start_process(cmd, env, stdout=log,
                                                      stderr=subprocess.STDOUT)
    return plan, procs, logs


def _wait_for_log(path, text, procs, timeout_s):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if text in path.read_text(errors='replace'):
            return True
        for name, proc in procs.items():
            assert proc.poll() is None, f'{name} exited {proc.returncode}'
        time.sleep(0.05)
    return False


def _read_bag(path):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import get_typestore, Stores
    out = {}
    with AnyReader([Path(path)], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        for connection, _log_ns, raw in reader.messages():
            out.setdefault(connection.topic, []).append(
                reader.deserialize(raw, connection.msgtype))
    return out


def _set(executor, node, target, name, value):
    client = AsyncParameterClient(node, target)
    assert client.wait_for_services(timeout_sec=20.0), target
    future = client.set_parameters([Parameter(name, value=value)])
    executor.spin_until_future_complete(future, timeout_sec=20.0)
    return future.result().results[0]


def _values(status):
    return {kv.key: kv.value for kv in status.values}


def _guard_refuses(values, k_vf):
    controller = dict(values['ebac_controller'], k_vf=k_vf)
    return find_unstable_point(
        build_model(values['joint_sim']), build_controller(controller),
        controller['step_final'], abs(controller['step_final'] - controller['step_initial']),
        period_s=values['joint_sim']['period_s']) is not None


def test_two_arms_in_one_graph_run_apart_and_a_third_publisher_is_an_error(ros_env, tmp_path,
                                                                           capsys):
    env = procutil.with_repo_path(ros_env)
    bag = tmp_path / 'arms.mcap'
    recorder = procutil.start_process(
        [sys.executable, '-m', 'ebac_ros.nodes.mcap_recorder', '--ros-args', '-p',
         'namespaces:=[/arm1, /arm2]', '-p', f'path:={bag}'], env,
        stdout=open(tmp_path / 'recorder.log', 'w'), stderr=subprocess.STDOUT)
    arms = {ns: _start_arm(ns, tmp_path, env) for ns in ARMS}
    context, driver = procutil.driver_node(env, 'arms_test')
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(driver)
    statuses = []
    driver.create_subscription(DiagnosticArray, '/diagnostics',
                               lambda msg: statuses.extend(msg.status), DIAGNOSTICS_QOS)
    try:
        for ns, (_plan, procs, logs) in arms.items():
            assert _wait_for_log(logs['joint_sim'], 'first sample', procs, 90.0), \
                logs['joint_sim'].read_text()
        # Each guard judges on its own arm's model: refused where unstable, and that value
        # is stable on the other arm's model (a guard on the wrong model would accept it).
        values = {ns: check_params_files(plan.params_files, ns)
                  for ns, (plan, _p, _l) in arms.items()}
        for ns, (_preset, _gains, k_vf) in ARMS.items():
            other = next(o for o in ARMS if o != ns)
            assert _guard_refuses(values[ns], k_vf) and not _guard_refuses(values[other], k_vf)
            result = _set(executor, driver, f'{ns}/ebac_controller', 'k_vf', k_vf)
            assert not result.successful and 'refused by the stability guard' in result.reason, \
                (ns, result.reason)
        # Nothing foreign yet: each controller sees one writer per loop topic.
        procutil.spin_for(executor, 2.5)
        name = {ns: f'{ns.strip("/")}/ebac_controller: E-BAC controller' for ns in ARMS}
        before = {ns: [s for s in statuses if s.name == name[ns]] for ns in ARMS}
        for ns, seen in before.items():
            assert seen, (ns, sorted({s.name for s in statuses}))
            assert all(s.hardware_id == f'ebac_ros/{ns.strip("/")}/ebac_controller'
                       for s in seen)
            assert {_values(s)['second_publishers']
                    for s in seen} == {'none'}, ns
            assert {_values(s)['model_source']
                    for s in seen[-1:]} == {f'{ns}/joint_sim/config'}
        # A third publisher on arm1's joint states (it never publishes: the loops stay exact).
        intruder = driver.create_publisher(JointState, '/arm1/joint_states', DATA_QOS)
        statuses.clear()
        assert procutil.spin_until(
            executor, lambda: any(s.name == name['/arm1'] and s.level == DiagnosticStatus.ERROR
                                  and '2 publishers on /arm1/joint_states' in s.message
                                  for s in statuses), 10.0)
        procutil.spin_for(executor, 1.2)
        arm2 = [s for s in statuses if s.name == name['/arm2']]
        assert arm2 and all('publishers' not in s.message for s in arm2)
        assert all(_values(s)['second_publishers'] == 'none'
                   for s in arm2)
        driver.destroy_publisher(intruder)
        # A second writer of arm2's commands: arm2's controller says so.
        intruder = driver.create_publisher(Float64MultiArray, '/arm2/effort_controller/commands',
                                           DATA_QOS)
        statuses.clear()
        assert procutil.spin_until(
            executor, lambda: any(s.name == name['/arm2'] and s.level == DiagnosticStatus.ERROR
                                  and '2 publishers on /arm2/effort_controller/commands'
                                  in s.message for s in statuses), 10.0)
        driver.destroy_publisher(intruder)
        time.sleep(max(0.0, RUN_S - 3.7))
        codes = {}
        for ns, (_plan, procs, _logs) in arms.items():
            for node_name in ('joint_sim', 'ebac_controller', 'dpm_monitor'):
                codes[f'{ns}/{node_name}'] = procutil.stop_process(procs[node_name])
        codes['recorder'] = procutil.stop_process(recorder)
    finally:
        executor.shutdown()
        driver.destroy_node()
        import rclpy
        rclpy.try_shutdown(context=context)
        for _plan, procs, _logs in arms.values():
            for proc in procs.values():
                procutil.stop_process(proc)
        procutil.stop_process(recorder)
    assert set(codes.values()) == {0}, codes

    recorded = _read_bag(bag)
    reports = {}
    lost = {}
    for ns, (plan, _procs, _logs) in arms.items():
        joints = recorded[f'{ns}/joint_states']
        stamps = np.array([conv.stamp_to_ns(m.header.stamp) for m in joints])
        # This arm's samples from sample 0, in order, each once. Two lockstep arms flat out
        # on a small host can outrun the recorder's queue: the samples it did record are
        # checked one by one against the simulation at their own index (their stamps).
        index = stamps // MS
        assert index[0] == 0 and np.all(np.diff(index) > 0) and np.all(stamps % MS == 0), ns
        assert len(stamps) > 500, (ns, len(stamps))
        lost[ns] = int(index[-1] + 1 - len(index))
        own = values[ns]
        assert own['ebac_controller']['k_pf'] == (65.0 if ns == '/arm1' else 0.45)
        run = simulate_sampled(build_model(own['joint_sim']),
                               build_controller(own['ebac_controller']),
                               int(index[-1]) * own['joint_sim']['period_s'],
                               own['joint_sim']['period_s'],
                               build_profile(own['ebac_controller']),
                               substeps=int(own['joint_sim']['substeps']))
        x = np.array([[m.position[0], m.velocity[0], m.position[1], m.velocity[1]]
                      for m in joints])
        np.testing.assert_allclose(x, run.x[index], rtol=0, atol=1e-9)
        # Each monitor describes its own arm's model; each record names its node in the arm.
        monitor = parse_config(recorded[f'{ns}/dpm_monitor/config'][0].data)
        assert monitor.node == f'{ns}/dpm_monitor'
        assert monitor.parameters['plant.model'] == own['dpm_monitor']['plant.model']
        assert len(recorded[f'{ns}/dpm_monitor/poles']) > 10
        analysis = analyze_bag(bag, AnalysisOptions(namespace=ns, pole_check_max=20))
        reports[ns] = analysis
        # The analysis reads this arm's controller states, all of them, and only them.
        assert analysis.samples == len(recorded[f'{ns}/ebac_controller/state']), \
            (ns, analysis.samples, analysis.problems)
        assert analysis.config.values('joint_sim')['plant.model'] == \
            own['joint_sim']['plant.model']
        assert analysis.config.values('ebac_controller')['k_pf'] == \
            own['ebac_controller']['k_pf']
        assert analysis.pole_check['checked'] > 0
        assert not analysis.pole_check['max_relative_difference'] > 1e-6, analysis.pole_check
    assert load_preset('physical')['joint_sim']['plant.model'] == 'physical'
    # The command line: one report per arm, as --namespace names it.
    capsys.readouterr()
    for ns, analysis in reports.items():
        analyze_main([str(bag), '--namespace', ns, '--json', '--no-report', '--quiet',
                      '--pole-check-max', '5'])
        assert json.loads(capsys.readouterr().out)['samples'] == analysis.samples
    # ... or one report per arm the bag holds, side by side.
    analyze_main([str(bag), '--namespace', 'all', '--json', '--no-report', '--quiet',
                  '--pole-check-max', '5'])
    both = json.loads(capsys.readouterr().out)
    assert [(b['label'], b['samples']) for b in both['bags']] == [
        ('arms_arm1', reports['/arm1'].samples), ('arms_arm2', reports['/arm2'].samples)]
    # The root namespace holds no arm: the analysis of it finds no samples.
    assert analyze_bag(bag, AnalysisOptions(pole_check_max=1)).samples == 0
    print('two arms: ' + ', '.join(f'{ns} {a.samples} samples recorded ({lost[ns]} not)'
                                   for ns, a in reports.items()))
    assert os.path.getsize(bag) > 0


def test_the_recorder_records_what_its_remaps_name(ros_env, tmp_path):
    """``-r`` applies to what the recorder records, as it would to any subscription."""
    env = procutil.with_repo_path(ros_env)
    bag = tmp_path / 'remapped.mcap'
    recorder = procutil.start_process(
        [sys.executable, '-m', 'ebac_ros.nodes.mcap_recorder', '--ros-args',
         '-r', 'joint_states:=/robot/joint_states', '-p', f'path:={bag}',
         '-p', 'discovery_period_s:=0.05'], env,
        stdout=open(tmp_path / 'recorder.log', 'w'), stderr=subprocess.STDOUT)
    context, driver = procutil.driver_node(env, 'remap_test')
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(driver)
    try:
        robot = driver.create_publisher(JointState, '/robot/joint_states', DATA_QOS)
        plain = driver.create_publisher(JointState, '/joint_states', DATA_QOS)
        assert procutil.spin_until(executor, lambda: robot.get_subscription_count() == 1,
                                   30.0, [recorder])
        procutil.spin_for(executor, 0.5)
        for i in range(20):
            msg = JointState(name=['motor_joint'], position=[float(i)])
            robot.publish(msg)
            plain.publish(msg)
        procutil.spin_for(executor, 0.5)
        assert plain.get_subscription_count() == 0
        code = procutil.stop_process(recorder)
    finally:
        executor.shutdown()
        driver.destroy_node()
        import rclpy
        rclpy.try_shutdown(context=context)
        procutil.stop_process(recorder)
    assert code == 0
    recorded = _read_bag(bag)
    assert [m.position[0] for m in recorded['/robot/joint_states']] == [float(i)
                                                                        for i in range(20)]
    assert '/joint_states' not in recorded


def test_a_namespaced_session_records_its_arm_from_sample_0(ros_env, tmp_path):
    """The launch's plan with namespace:=arm2 and its own recorder, composed, to its end."""
    env = procutil.with_repo_path(ros_env)
    plan, procs, logs = _start_arm('/arm2', tmp_path, env, record=True, duration_s='0.8',
                                   loop='composed')
    try:
        loop = procs['ebac_loop']
        loop.wait(timeout=120)
        codes = {name: procutil.stop_process(proc) for name, proc in procs.items()}
    finally:
        for proc in procs.values():
            procutil.stop_process(proc)
    assert set(codes.values()) == {0}, {n: logs[n].read_text()[-1500:] for n in logs}
    (bag,) = sorted((tmp_path / 'bags').glob('*.mcap'))
    recorded = _read_bag(bag)
    stamps = [conv.stamp_to_ns(m.header.stamp) for m in recorded['/arm2/joint_states']]
    assert stamps == [i * MS for i in range(801)]
    # The arm's own clock, and nothing in the root namespace but the global topics.
    assert recorded['/arm2/clock'] and '/clock' not in recorded
    root = {t for t in recorded if not t.startswith('/arm2/')}
    assert root <= {'/diagnostics', '/parameter_events'}, root
    values = check_params_files(plan.params_files, '/arm2')
    x = np.array([[m.position[0], m.velocity[0], m.position[1], m.velocity[1]]
                  for m in recorded['/arm2/joint_states']])
    run = simulate_sampled(build_model(values['joint_sim']),
                           build_controller(values['ebac_controller']), 0.8, 1e-3,
                           build_profile(values['ebac_controller']),
                           substeps=int(values['joint_sim']['substeps']))
    np.testing.assert_allclose(x, run.x, rtol=0, atol=1e-9)
