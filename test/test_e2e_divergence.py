"""
A diverging loop stops the run: joint_sim ends with an ERROR on /diagnostics and exits 0.

The paper preset with fixed gains K_p = 1e4, K_v = 0 is unstable (two root-locus asymptotes
at +1 rad/s); with the command limit raised to 1e12 (the preset's old value) the link passes
``max_link_turns`` within a second of simulated time. The composed loop runs it in lockstep,
which is exactly :func:`ebac_ros.core.simulate_sampled`, so the sample at which the run stops
is the first at which the core's trajectory is beyond the bound. With the preset's own
``effort_limit`` the same gains saturate and the link stays bounded (no stop).
"""

import math
import subprocess
import sys

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from ebac_ros.core import simulate_sampled
from ebac_ros.nodes.executor import make_executor
from ebac_ros.nodes.qos import DIAGNOSTICS_QOS
from ebac_ros.preset import build_controller, build_model, build_profile, load_preset
from ebac_ros.session import add_listener, overrides_yaml, plan_session, ros_args
import numpy as np
import procutil
import pytest
import rclpy

pytestmark = pytest.mark.e2e

UNSTABLE = {'law': 'fixed', 'k_pf': 1.0e4, 'k_vf': 0.0, 'effort_limit': 1.0e12}
TURNS = 10.0
DURATION_S = 3.0


def _core_run(values, t_end_s):
    sim = values['joint_sim']
    return simulate_sampled(build_model(sim), build_controller(values['ebac_controller']),
                            t_end_s, float(sim['period_s']),
                            build_profile(values['ebac_controller']), int(sim['substeps']),
                            sim['initial_state'])


def _unstable_values(limit):
    values = load_preset('paper')
    values['ebac_controller'].update(UNSTABLE, effort_limit=limit)
    return values


def test_the_preset_effort_limit_keeps_the_unstable_gains_bounded():
    # the same gains with the paper preset's effort_limit: saturated, not diverging
    limit = load_preset('paper')['ebac_controller']['effort_limit']
    run = _core_run(_unstable_values(limit), DURATION_S)
    assert np.all(np.isfinite(run.x)) and np.abs(run.x[:, 2]).max() < 2 * math.pi * TURNS
    assert np.abs(run.v).max() == limit


def test_a_diverging_loop_ends_the_run_with_an_error(ros_env, tmp_path):
    values = _unstable_values(UNSTABLE['effort_limit'])
    run = _core_run(values, DURATION_S)
    beyond = np.flatnonzero(np.abs(run.x[:, 2]) > 2 * math.pi * TURNS)
    assert beyond.size, 'the gains must diverge within the duration'
    first = int(beyond[0])

    env = procutil.with_repo_path(ros_env)
    plan = plan_session(preset='paper', mode='lockstep', duration_s=str(DURATION_S),
                        record='false')
    plan.node('ebac_controller').update(UNSTABLE)
    plan.node('joint_sim')['max_link_turns'] = TURNS
    # Only the loop runs (no monitor, no recorder): it waits for this test's /diagnostics.
    plan.node('joint_sim')['wait_for_topics'] = ''
    add_listener(plan, ('/diagnostics',))
    (loop,) = [node for node in plan.nodes if node.name == 'ebac_loop']
    overrides = tmp_path / 'ebac_loop_overrides.yaml'
    overrides.write_text(overrides_yaml(loop))
    cmd = [sys.executable, '-m', 'ebac_ros.nodes.ebac_loop'] + ros_args(
        loop, plan.params_files, overrides)

    context, node = procutil.driver_node(env, 'divergence_probe')
    errors = []

    def on_diagnostics(msg):
        errors.extend(s for s in msg.status
                      if s.name.startswith('joint_sim') and s.level == DiagnosticStatus.ERROR)

    node.create_subscription(DiagnosticArray, '/diagnostics', on_diagnostics, DIAGNOSTICS_QOS)
    executor = make_executor(context)
    executor.add_node(node)
    log_path = tmp_path / 'ebac_loop.log'
    with open(log_path, 'w') as log:
        proc = procutil.start_process(cmd, env, stdout=log, stderr=subprocess.STDOUT)
    try:
        ended = procutil.spin_until(executor, lambda: proc.poll() is not None, 120.0)
        assert ended and proc.returncode == 0, log_path.read_text()
        assert procutil.spin_until(executor, lambda: errors, 5.0)
    finally:
        procutil.stop_process(proc)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    output = log_path.read_text()
    assert 'Traceback' not in output, output
    status = errors[0]
    values_of = {kv.key: kv.value for kv in status.values}
    assert 'max_link_turns' in status.message and values_of['stop_reason'] == status.message
    # lockstep is the core's simulation: the stop is at its first sample beyond the bound
    assert f'(sample {first})' in status.message, (status.message, first)
    assert first * 1e-3 < DURATION_S
    assert 'stopped (diverged' in output and 'run stopped' in output
