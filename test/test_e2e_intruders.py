"""
Intruders on the loop's topics: reported on /diagnostics and counted, the loop keeps running.

The composed loop runs in real time (only the loop process); the test's node listens to
/diagnostics. A second publisher on /effort_controller/commands (the test's) makes joint_sim
report ERROR with the publishers' names and count the intrusion; once it is gone the ERROR
goes, the count stays.
"""

import signal
import subprocess
import sys

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from ebac_ros.nodes.executor import make_executor
from ebac_ros.nodes.qos import COMMAND_QOS, DIAGNOSTICS_QOS
from ebac_ros.session import add_listener, overrides_yaml, plan_session, ros_args
import procutil
import pytest
import rclpy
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
