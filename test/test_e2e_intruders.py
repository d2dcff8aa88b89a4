"""
Intruders on the loop's topics: reported on /diagnostics and counted, the loop keeps running.

The composed loop runs in real time (only the loop process); the test's node listens to
/diagnostics. A second publisher on /effort_controller/commands (the test's) makes joint_sim
report ERROR with the publishers' names and count the intrusion; once it is gone the ERROR
goes, the count stays. A joint at 10x the rate (a script publishing ``/joint_states`` stamped
every 0.1 ms, with the paper joint's config record, so the controller knows the 1 ms period)
does not make the controller command at 10 kHz: after the FLOOD_WINDOW states that reveal the
flood it answers no two states less than half a period apart, WARNs on /diagnostics and
counts every state it did not answer, so that received = answered + dropped exactly.
"""

import signal
import subprocess
import sys
import textwrap

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from ebac_ros.nodes import conversions as conv
from ebac_ros.nodes.ebac_controller import FLOOD_WINDOW
from ebac_ros.nodes.executor import make_executor
from ebac_ros.nodes.qos import COMMAND_QOS, DATA_QOS, DIAGNOSTICS_QOS
from ebac_ros.session import add_listener, overrides_yaml, plan_session, ros_args
import procutil
import pytest
import rclpy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

pytestmark = pytest.mark.e2e

RUN_S = 60.0


def _start_loop(env, tmp_path):
    plan = plan_session(preset='paper', mode='realtime', duration_s=str(RUN_S), record='false')
    plan.node('joint_sim')['wait_for_topics'] = ''
    add_listener(plan, ('/diagnostics',))
    (loop,) = [node for node in plan.nodes if node.name == 'ebac_loop']
    overrides = tmp_path / 'ebac_loop_overrides.yaml'
    overrides.write_text(overrides_yaml(loop))
    cmd = [sys.executable, '-m', 'ebac_ros.nodes.ebac_loop'] + ros_args(
        loop, plan.params_files, overrides)
    log_path = tmp_path / 'ebac_loop.log'
    with open(log_path, 'w') as log:
        return procutil.start_process(cmd, env, stdout=log, stderr=subprocess.STDOUT), log_path


def test_a_second_command_publisher_is_an_error_and_counted(ros_env, tmp_path):
    env = procutil.with_repo_path(ros_env)
    context, node = procutil.driver_node(env, 'command_intruder')
    reports = []

    def on_diagnostics(msg):
        for status in msg.status:
            if status.name.startswith('joint_sim'):
                reports.append((status.level, status.message,
                                {kv.key: kv.value for kv in status.values}))

    node.create_subscription(DiagnosticArray, '/diagnostics', on_diagnostics, DIAGNOSTICS_QOS)
    executor = make_executor(context)
    executor.add_node(node)
    proc, log_path = _start_loop(env, tmp_path)

    def seen(level_ok, publishers):
        return any(level_ok(level) and values.get('command_publishers') == publishers
                   for level, _m, values in reports)

    try:
        alone = procutil.spin_until(
            executor, lambda: seen(lambda lv: lv != DiagnosticStatus.ERROR, '1'), 60.0, [proc])
        assert alone, (reports[-3:], log_path.read_text())
        intruder = node.create_publisher(Float64MultiArray, '/effort_controller/commands',
                                         COMMAND_QOS)
        del reports[:]
        assert procutil.spin_until(
            executor, lambda: seen(lambda lv: lv == DiagnosticStatus.ERROR, '2'), 20.0, [proc])
        level, message, values = next(r for r in reports if r[2].get('command_publishers') == '2')
        assert '/command_intruder' in message and '/ebac_controller' in message, message
        assert values['command_intrusions'] == '1'
        node.destroy_publisher(intruder)
        del reports[:]
        assert procutil.spin_until(
            executor, lambda: seen(lambda lv: lv != DiagnosticStatus.ERROR, '1'), 20.0, [proc])
        assert reports[-1][2]['command_intrusions'] == '1'   # counted, not forgotten
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=30) == 0
    finally:
        procutil.stop_process(proc)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    output = log_path.read_text()
    assert 'Traceback' not in output, output
    assert '2 publishers on /effort_controller/commands' in output


FLOODER = textwrap.dedent("""
    import sys
    import time

    from ebac_ros.nodes import conversions as conv
    from ebac_ros.nodes.qos import CONFIG_QOS, DATA_QOS
    from ebac_ros.preset import load_preset
    from ebac_ros.wire.config import config_text, ConfigRecord
    import numpy as np
    import rclpy
    from rclpy.duration import Duration
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String

    rate_hz, duration_s = float(sys.argv[1]), float(sys.argv[2])
    rclpy.init()
    node = rclpy.create_node('joint_sim')
    config = node.create_publisher(String, '/joint_sim/config', CONFIG_QOS)
    config.publish(String(data=config_text(ConfigRecord(
        '/joint_sim', 0, None, load_preset('paper')['joint_sim']))))
    states = node.create_publisher(JointState, '/joint_states', DATA_QOS)
    while states.get_subscription_count() < 1:
        time.sleep(0.02)
    time.sleep(1.0)  # discovery both ways; the controller reads the config record
    print('flooding', flush=True)
    x = np.zeros(4)
    sent = 0
    start = time.monotonic()
    # A joint sampled at rate_hz: its stamps are its sample times, whenever the process runs.
    first_ns = time.time_ns()
    while time.monotonic() - start < duration_s:
        states.publish(conv.joint_state_bytes(first_ns + int(sent * 1e9 / rate_hz), x, 0.0))
        sent += 1
        while time.monotonic() < start + sent / rate_hz:
            pass
    acked = states.wait_for_all_acked(Duration(seconds=10))
    print('sent', sent, 'acked' if acked else 'NOT ACKED', flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
""")


def test_joint_states_at_10x_the_rate_do_not_raise_the_command_rate(ros_env, tmp_path):
    env = procutil.with_repo_path(ros_env)
    period_ns = 1_000_000
    context, node = procutil.driver_node(env, 'flood_probe')
    answered, reports = [], []
    node.create_subscription(JointState, '/ebac_controller/state',
                             lambda m: answered.append(conv.stamp_to_ns(m.header.stamp)),
                             DATA_QOS)

    all_reports = []

    def on_diagnostics(msg):
        got = [(s.level, s.message, {kv.key: kv.value for kv in s.values})
               for s in msg.status if s.name.startswith('ebac_controller')]
        reports.extend(got)
        all_reports.extend(got)

    node.create_subscription(DiagnosticArray, '/diagnostics', on_diagnostics, DIAGNOSTICS_QOS)
    executor = make_executor(context)
    executor.add_node(node)
    log_path = tmp_path / 'controller.log'
    with open(log_path, 'w') as log:
        controller = procutil.start_process(
            [sys.executable, '-m', 'ebac_ros.nodes.ebac_controller', '--ros-args',
             '-p', 'stability_guard:=false'], env, stdout=log, stderr=subprocess.STDOUT)
    script = tmp_path / 'flooder.py'
    script.write_text(FLOODER)
    flooder = procutil.start_process([sys.executable, script, '10000', '2.0'], env,
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     text=True)
    try:
        assert procutil.spin_until(executor, lambda: flooder.poll() is not None, 120.0,
                                   [controller])
        out = flooder.stdout.read()
        assert flooder.returncode == 0 and 'acked' in out.split(), out
        sent = int(out.split()[out.split().index('sent') + 1])
        # two more reports (1 s each) after the flood: the counts are final
        del reports[:]
        assert procutil.spin_until(executor, lambda: len(reports) >= 2, 20.0, [controller])
        controller.send_signal(signal.SIGINT)
        assert controller.wait(timeout=30) == 0
    finally:
        procutil.stop_process(flooder)
        procutil.stop_process(controller)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    assert 'Traceback' not in log_path.read_text()
    values = reports[-1][2]
    received = int(values['received_states'])
    flooded = int(values['flooded_states'])
    # the counts add up: each state received (or lost by DDS before the node) is answered or
    # counted as dropped
    assert received + int(values['lost_states']) == (int(values['samples'])
                                                     + int(values['dropped_states']))
    assert 0 < flooded <= int(values['dropped_states']) and received <= sent
    # the rate kept: no two answers closer than half a period once FLOOD_WINDOW states were
    # read (answers are reads; records the probe missed only widen the gaps it sees)
    late = [b - a for a, b in zip(answered[FLOOD_WINDOW:], answered[FLOOD_WINDOW + 1:])]
    assert late and min(late) >= period_ns // 2, sorted(late)[:10]
    assert int(values['samples']) <= sent // 5 + FLOOD_WINDOW, (values['samples'], sent)
    assert any(lv == DiagnosticStatus.WARN and 'faster than twice the rate' in m
               for lv, m, _v in all_reports), [m for _l, m, _v in all_reports]
