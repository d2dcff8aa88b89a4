"""The process helpers stop what they start, and ros_env isolates ROS processes."""

import os
import signal
import subprocess
import sys
import textwrap
import time

import procutil
import pytest

pytestmark = pytest.mark.e2e

_STUBBORN = textwrap.dedent("""
    import signal, subprocess, sys, time
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    child = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(600)'])
    print(child.pid, flush=True)
    time.sleep(600)
""")

_SPINNING_NODE = textwrap.dedent("""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    rclpy.init()
    node = rclpy.create_node('procutil_probe')
    # said from inside the spin (a busy host may signal between a print before it and the spin)
    said = node.create_timer(0.01, lambda: said.cancel() or print('spinning', flush=True))
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
""")


def _alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie still answers kill(0); it is gone as far as a test is concerned.
    with open(f'/proc/{pid}/stat') as stat:
        return stat.read().split(')')[-1].split()[0] != 'Z'


def test_stop_process_kills_a_process_that_ignores_sigint_and_sigterm(tmp_path):
    proc = procutil.start_process(
        [sys.executable, '-c', _STUBBORN], dict(os.environ), stdout=subprocess.PIPE, text=True)
    try:
        child_pid = int(proc.stdout.readline())
        started = time.monotonic()
        returncode = procutil.stop_process(proc, timeout_s=0.5)
    finally:
        procutil.stop_process(proc)
    assert returncode == -signal.SIGKILL
    assert time.monotonic() - started < 5.0
    # Its child was in the same process group and went with it.
    deadline = time.monotonic() + 5.0
    while _alive(child_pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _alive(child_pid)
    assert proc not in procutil._STARTED


def test_ros_env_is_isolated(tmp_path):
    first = procutil.make_ros_env(tmp_path / 'a')
    second = procutil.make_ros_env(tmp_path / 'b')
    assert first['ROS_DOMAIN_ID'] != second['ROS_DOMAIN_ID']
    for env in (first, second):
        assert 1 <= int(env['ROS_DOMAIN_ID']) <= 100
        assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
        assert env['PYTHONUNBUFFERED'] == '1'
        assert env['AMENT_PREFIX_PATH']
    assert first['ROS_LOG_DIR'] == str(tmp_path / 'a')


@pytest.mark.timeout(60)
def test_sigint_shuts_a_spinning_node_down_cleanly(ros_env):
    proc = procutil.start_process(
        [sys.executable, '-c', _SPINNING_NODE], ros_env, stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == 'spinning'
        started = time.monotonic()
        returncode = procutil.stop_process(proc, timeout_s=10.0)
    finally:
        procutil.stop_process(proc)
    # SIGINT, not SIGTERM or SIGKILL, stopped it. With the demo_nodes_py pattern the exit code
    # is 0 or, now and then, -SIGINT: rclpy's handler shuts the context down (spin raises
    # ExternalShutdownException) and the interpreter then still dies of the SIGINT itself.
    assert returncode in (0, -signal.SIGINT)
    assert time.monotonic() - started < 10.0
