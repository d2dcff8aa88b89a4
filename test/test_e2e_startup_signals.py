"""
A SIGINT at any moment of a node's start-up ends it with exit 0 and no traceback.

Each node process is started as ``python -m ebac_ros.nodes.<node>`` (what the executables run,
with the same imports) and sent one SIGINT, as Ctrl-C would, at delays from 0 (the interpreter
starting) through 0.05-0.4 s (importing rclpy, numpy, scipy) to 1.5 s (building the node or
running). Whatever it was doing, it must end within the wait with exit code 0, and print no
traceback and no ``KeyboardInterrupt``. ``blocked``: started as ebac_demo starts the nodes,
with the signals blocked until the node's handlers are in place (nodes/start.py), so every
delay counts. ``plain``: started as a shell would; before the package's first line (the
interpreter's start-up, 0.1 s here, seconds on a loaded host) Python's own handler is in place,
so the delays count from the first library the node's modules load (numpy or rclpy mapped in
the process: the package's handlers are installed before either).
"""

import signal
import subprocess
import sys
import time

from ebac_ros.nodes.start import signals_blocked
import procutil
import pytest

pytestmark = pytest.mark.e2e

NODES = ('dpm_monitor', 'ebac_controller', 'mcap_recorder', 'joint_sim', 'ebac_loop',
         'mujoco_joint')
DELAYS_S = {'blocked': (0.0, 0.05, 0.15, 0.4, 0.8, 1.5), 'plain': (0.0, 0.25, 0.6)}
EXIT_WAIT_S = 30.0
IMPORT_WAIT_S = 60.0


def _wait_for_the_node_modules(proc):
    """Wait until ``proc`` has mapped numpy or rclpy: its node modules are importing."""
    end = time.monotonic() + IMPORT_WAIT_S
    while time.monotonic() < end and proc.poll() is None:
        try:
            with open(f'/proc/{proc.pid}/maps') as maps:
                if any('/numpy/' in line or '/rclpy/' in line for line in maps):
                    return
        except OSError:
            return
        time.sleep(0.002)


@pytest.mark.parametrize('launcher', ['blocked', 'plain'])
@pytest.mark.parametrize('node', NODES)
def test_sigint_during_start_up_ends_the_node_quietly(ros_env, tmp_path, node, launcher):
    env = procutil.with_repo_path(ros_env)
    results = []
    for delay_s in DELAYS_S[launcher]:
        log_path = tmp_path / f'{node}_{delay_s:g}.log'
        cmd = [sys.executable, '-m', f'ebac_ros.nodes.{node}', '--ros-args',
               '-p', f'path:={tmp_path / f"{delay_s:g}.mcap"}'] if node == 'mcap_recorder' \
            else [sys.executable, '-m', f'ebac_ros.nodes.{node}']
        with open(log_path, 'w') as log:
            if launcher == 'blocked':
                with signals_blocked():
                    proc = procutil.start_process(cmd, env, stdout=log,
                                                  stderr=subprocess.STDOUT)
            else:
                proc = procutil.start_process(cmd, env, stdout=log, stderr=subprocess.STDOUT)
        try:
            if launcher == 'plain':
                _wait_for_the_node_modules(proc)
            time.sleep(delay_s)
            proc.send_signal(signal.SIGINT)
            try:
                code = proc.wait(timeout=EXIT_WAIT_S)
            except subprocess.TimeoutExpired:
                code = 'still running'
        finally:
            procutil.stop_process(proc)
        output = log_path.read_text()
        results.append((delay_s, code, 'Traceback' in output or 'KeyboardInterrupt' in output,
                        output[-1500:]))
    bad = [r for r in results if r[1] != 0 or r[2]]
    assert not bad, '\n'.join(f'SIGINT after {d:g} s: exit {c}, traceback {t}:\n{o}'
                              for d, c, t, o in bad)
