"""
``ebac_demo`` (the launch's plan, run as processes) ends non-zero, with the reason, on bad input.

A params file the nodes would refuse is refused before any node starts, with the reason the
node would give (``k_pf: 80`` is an integer, ``k_vf: 0.0`` fails the stability guard); a node
that dies while the session runs (the recorder, given a topic that is not a ROS name: rcl
resolves the names in the node, with its namespace and remaps) ends the demo with exit code 1
and that node's reason. ``test/test_launch_file.py`` checks the same of
``ros2 launch`` through the launch file's handlers.
"""

import subprocess
import sys

import procutil
import pytest

pytestmark = pytest.mark.e2e


def _demo(env, tmp_path, params_text):
    params = tmp_path / 'extra.yaml'
    params.write_text(params_text)
    proc = procutil.start_process(
        [sys.executable, '-m', 'ebac_ros.tools.demo', '--preset', 'paper', '--params-file',
         params, '--domain-id', env['ROS_DOMAIN_ID'], '--out', tmp_path / 'out'],
        env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    try:
        _out, err = proc.communicate(timeout=180)
    finally:
        procutil.stop_process(proc)
    return proc.returncode, err


@pytest.mark.parametrize('text, reason', [
    ('/**/ebac_controller:\n  ros__parameters:\n    k_pf: 80\n',
     'k_pf: wrong type: expected a double, got an integer 80 (a double needs a decimal point: '
     'write 80.0)'),
    ('ebac_controller:\n  ros__parameters:\n    k_vf: 0.0\n',
     'the starting gains are refused by the stability guard on the joint_sim model'),
])
def test_a_params_file_the_nodes_would_refuse_starts_no_node(ros_env, tmp_path, text, reason):
    code, err = _demo(procutil.with_repo_path(ros_env), tmp_path, text)
    assert code == 1, err
    assert reason in err, err
    assert not list((tmp_path / 'out' / 'logs').glob('*.log')), 'a node was started'


def test_a_node_that_dies_ends_the_session_with_its_reason(ros_env, tmp_path):
    code, err = _demo(procutil.with_repo_path(ros_env), tmp_path,
                      '/**/mcap_recorder:\n  ros__parameters:\n'
                      "    topics: ['/bad topic']\n")
    assert code == 1, err
    assert 'mcap_recorder exited with code 2' in err, err
    assert "topics: '/bad topic' is not a topic name" in err, err
