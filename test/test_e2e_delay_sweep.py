"""
The delay sweep on the nodes: the monitor's delay margin against where the loop goes unstable.

A plant of the tests' own (``delayed_plant.py``) runs the paper preset in lockstep with its
sensor path D samples late, so the loop is z[k+1] = Phi z[k] + Gamma v(z[k - D]) exactly; the
controller (ebac_controller) and the monitor (dpm_monitor) are the package's, the recorder
records. Checked from the bag, for D below and above the margin: the trajectory equals the
core's ``simulate_sampled(command_delay_samples=D)``; the monitor measures D from the records'
state age; its delay margin at the run's end is within one sample of the smallest D whose
simulated step does not settle; and where the loop diverges, the monitor said so (the measured
delay at or over its margin, and an ERROR on /diagnostics) before the divergence.
"""

from pathlib import Path
import sys
import time

from ebac_ros.core import simulate_sampled
from ebac_ros.core.step_margin import settles
from ebac_ros.nodes import conversions as conv
from ebac_ros.preset import build_controller, build_model, build_profile, load_preset
import numpy as np
import procutil
import pytest
from test_e2e_session import _bag_of, _read_bag

pytestmark = pytest.mark.e2e

REPO = Path(__file__).resolve().parent.parent
PRESET = REPO / 'config' / 'paper.yaml'
PLANT = Path(__file__).resolve().parent / 'delayed_plant.py'
RUN_S = 2.0
T_S = 1e-3
#: The smallest delay whose paper step does not settle (test_core_sampled: the sweep of the
#: core's simulation), and the monitor's margin must be within one sample of it.
ONSET = 23


def _core_run(delay):
    values = load_preset('paper')
    return simulate_sampled(build_model(values['joint_sim']),
                            build_controller(values['ebac_controller']), RUN_S, T_S,
                            build_profile(values['ebac_controller']),
                            values['joint_sim']['substeps'], command_delay_samples=delay)


def _run(env, tmp_path, delay, host=None, preset=PRESET, run_s=RUN_S, plant_args=()):
    """Run the sweep's nodes; ``host(role)`` gives a command prefix (a namespace) per role."""
    out = tmp_path / f'd{delay}'
    host = host or (lambda role: [])
    node = [sys.executable, '-m']
    procs = []
    try:
        procs.append(procutil.start_process(host('controller') + node + [
            'ebac_ros.nodes.ebac_controller', '--ros-args', '--params-file', preset,
            # States this old would get the safe command (max_state_age_s 0.02): the sweep
            # asks what the loop does when they are answered. The plant publishes D samples of
            # /clock before its first state; a busy host may hand the controller that state
            # before the /clock burst, and the sim time then jumps by D periods since it: more
            # than state_timeout_s (0.1 s) at D > 100, a safe command the plant would take for
            # the next state's answer.
            '-p', 'use_sim_time:=true', '-p', 'max_state_age_s:=1.0',
            '-p', 'state_timeout_s:=1.0'], env))
        procs.append(procutil.start_process(host('monitor') + node + [
            'ebac_ros.nodes.dpm_monitor', '--ros-args', '--params-file', preset,
            '-p', 'wait_for_readers:=1'], env))
        procs.append(procutil.start_process(host('recorder') + node + [
            'ebac_ros.nodes.mcap_recorder', '--ros-args', '-p', f'output_dir:={out}'], env))
        plant = procutil.start_process(
            host('plant') + [sys.executable, str(PLANT), str(preset), str(run_s), str(delay),
                             '--wait-subscribers', '2', *plant_args], env)
        procs.append(plant)
        assert plant.wait(timeout=240.0) == 0
        time.sleep(3.0)          # the monitor and the recorder take their queues
    finally:
        for proc in reversed(procs):
            procutil.stop_process(proc)
    return _read_bag(_bag_of(out))


def _dominant(topics):
    names = list(topics['/dpm_monitor/dominant'][0][1].name)
    stamps = np.array([conv.stamp_to_ns(m.header.stamp) for _, m in
                       topics['/dpm_monitor/dominant']]) * 1e-9
    values = np.array([list(m.position) for _, m in topics['/dpm_monitor/dominant']])
    return stamps, {name: values[:, i] for i, name in enumerate(names)}


@pytest.mark.parametrize('delay', [0, 21, 26])
def test_the_monitor_predicts_where_the_delayed_loop_goes_unstable(ros_env, tmp_path, delay):
    env = procutil.with_repo_path(ros_env)
    check_prediction(_run(env, tmp_path, delay), delay)


def check_prediction(topics, delay):
    """Check a sweep run's bag: exact trajectory, measured delay, margin, ERROR in time."""
    records = topics['/ebac_controller/state']
    stamps = np.array([conv.stamp_to_ns(m.header.stamp) for _, m in records])
    y = np.array([m.position[list(m.name).index('y')] for _, m in records])
    core = _core_run(delay)
    index = np.rint(stamps * 1e-9 / T_S).astype(int)
    np.testing.assert_allclose(y, core.y[index], rtol=0, atol=1e-9)
    when, dominant = _dominant(topics)
    measured = dominant['delay_samples'][when > 0.1]
    margin = dominant['delay_margin_samples']
    print(f'\nD = {delay}: measured {sorted(set(measured.astype(int)))}, margin at the end '
          f'{margin[-1]:g}, first/last |y - r| {abs(y[0] - 1):.3g}/{abs(y[-1] - 1):.3g}')
    # The delay the monitor measured is the relay's (the clock may reach the controller just
    # after the state, one sample short).
    assert set(measured.astype(int)) <= {delay - 1, delay} if delay else {0}
    diverges = delay >= ONSET
    if not diverges:
        # Settled: the margin at the rest point is the onset, within one sample.
        assert abs(margin[-1] - ONSET) <= 1
        assert abs(y[-1] - 1.0) < 0.05
        return
    swing = np.nonzero(np.abs(y - 1.0) > 0.5)[0]
    swing = swing[stamps[swing] * 1e-9 > 0.3]
    assert swing.size, 'the delayed loop was expected to diverge'
    diverged_s = stamps[swing[0]] * 1e-9
    # The report that first had the measured delay at the margin is ERROR by the monitor's rule
    # (its level changes there); /diagnostics says it too, though the recorder may have matched
    # the monitor's diagnostics writer after that first transition, so only its presence counts.
    said = when[(dominant['delay_samples'] >= margin) & np.isfinite(margin)]
    assert said.size and said[0] < diverged_s, (said[:3], diverged_s)
    errors = [m for _, m in topics['/diagnostics'] for s in m.status
              if s.name.startswith('dpm_monitor') and s.level in (2, b'\x02')]
    assert errors


PHYSICAL = REPO / 'config' / 'physical.yaml'
#: The physical step is slow to settle near its onset (12 s at one sample below it).
PHYSICAL_RUN_S = 20.0


@pytest.mark.parametrize('delay', [221, 222])
def test_the_monitor_predicts_where_the_physical_step_stops_settling(ros_env, tmp_path, delay):
    """
    The physical preset, where the frozen margins miss: the step's margin is the onset.

    Its frozen margin at the rest point is 244 samples and its linearization's 342, while the
    step stops settling at 222 (test_core_sampled): the swing leaves the rest point's basin. The
    monitor's step margin (a search on the simulated step) predicts it: the run one sample below
    settles, the run at the margin does not, and there the monitor says ERROR before the swing's
    first peak.
    """
    env = procutil.with_repo_path(ros_env)
    topics = _run(env, tmp_path, delay, preset=PHYSICAL, run_s=PHYSICAL_RUN_S,
                  plant_args=['--wait-step-margin'])
    records = topics['/ebac_controller/state']
    stamps = np.array([conv.stamp_to_ns(m.header.stamp) for _, m in records]) * 1e-9
    y = np.array([m.position[list(m.name).index('y')] for _, m in records])
    values = load_preset('physical')
    core = simulate_sampled(build_model(values['joint_sim']),
                            build_controller(values['ebac_controller']), PHYSICAL_RUN_S, T_S,
                            build_profile(values['ebac_controller']),
                            values['joint_sim']['substeps'], command_delay_samples=delay)
    np.testing.assert_allclose(y, core.y[np.rint(stamps / T_S).astype(int)], rtol=0,
                               atol=1e-9)
    when, dominant = _dominant(topics)
    margins = set(dominant['step_margin_samples'].tolist())
    assert len(margins) == 1, margins        # known from the first report on (the plant waited)
    margin = margins.pop()
    settled = settles(y, float(values['ebac_controller']['step_final']))
    print(f'\nD = {delay}: step margin {margin:g}, frozen margin at the end '
          f'{dominant["delay_margin_samples"][-1]:g}, settled {settled}')
    assert settled == (delay < margin)
    assert abs(margin - delay) <= 1          # the sweep sits at the boundary
    if settled:
        return
    peak = np.argmax((np.diff(y[:-1]) > 0) & (np.diff(y[1:]) <= 0) & (y[1:-1] > y[-1]))
    said = when[dominant['delay_samples'] >= margin]
    assert said.size and said[0] < stamps[peak + 1], (said[:3], stamps[peak + 1])
