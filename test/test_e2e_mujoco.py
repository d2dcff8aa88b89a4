"""
The E-BAC on the MuJoCo plant, with no joint_sim process: the model as a description.

A user's own MJCF (the physical preset's joint with ros2_control-like names and an extra,
uncoupled gripper joint listed first) runs in ``mujoco_joint`` in lockstep behind remapped
topics (``/arm/joint_states``, ``/arm_effort_controller/commands``). The controller, the monitor
(given the *paper* plant as its own parameters, so a fallback would show) and the analysis all
take the model from ``/mujoco_joint/config``, the record the node derives from its MJCF. Checked:
the loop's step equals ``ebac_reproduce --preset physical --mode sampled`` within 1 % (rise,
settling; overshoot within 0.01 of a percentage point) and its link angle the core's sampled
simulation to 1e-3 rad; the monitor's poles equal the analysis' recomputation from the
description; the guard, asked as ``ros2 param set`` asks (AsyncParameterClient), refuses an
unstable K_pf with the pole and accepts the preset's; both nodes say where their model is from.
"""

import json
from pathlib import Path
import re
import subprocess
import sys

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from ebac_ros.core import simulate_sampled
from ebac_ros.mujoco_plant import default_mjcf_path
from ebac_ros.nodes import conversions as conv
from ebac_ros.preset import build_controller, build_model, build_profile, load_preset
import numpy as np
import procutil
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from test_e2e_session import _bag_of, _read_bag

pytestmark = pytest.mark.e2e

REPO = Path(__file__).resolve().parent.parent
PRESET = REPO / 'config' / 'physical.yaml'
RUN_S = 1.0
JOINTS = '/arm/joint_states'
COMMANDS = '/arm_effort_controller/commands'
GRIPPER = """    <body name="gripper" pos="0.5 0 0">
      <joint name="gripper_joint" type="hinge" axis="0 1 0"/>
      <inertial pos="0 0 0" mass="0.05" diaginertia="1e-4 1e-4 1e-4"/>
    </body>
"""


def _user_mjcf(tmp_path):
    """Return the shipped MJCF renamed as a user's arm, an extra joint first in its order."""
    text = default_mjcf_path().read_text()
    text = text.replace('"motor_joint"', '"arm_motor_joint"').replace(
        '"link_joint"', '"arm_link_joint"')
    text = text.replace('  <worldbody>\n', '  <worldbody>\n' + GRIPPER, 1)
    path = tmp_path / 'arm.xml'
    path.write_text(text)
    return path


def _module(name, *ros_args):
    return [sys.executable, '-m', f'ebac_ros.nodes.{name}', '--ros-args', *ros_args]


def test_the_mujoco_node_imports_nothing_of_the_core(ros_env):
    code = ('import sys, ebac_ros.nodes.mujoco_joint; '
            'print(sorted(m for m in sys.modules if m.startswith("ebac_ros.core")))')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         env=procutil.with_repo_path(ros_env), check=True, timeout=60)
    assert out.stdout.strip() == '[]'


def test_the_ebac_on_the_mujoco_plant_with_the_model_from_its_description(ros_env, tmp_path):
    env = procutil.with_repo_path(ros_env)
    bags = tmp_path / 'bags'
    remaps = ['-r', f'/joint_states:={JOINTS}', '-r', f'/effort_controller/commands:={COMMANDS}']
    record_topics = ('[/ebac_controller/state,/ebac_controller/config,/dpm_monitor/poles,'
                     f'/dpm_monitor/dominant,/dpm_monitor/config,/mujoco_joint/config,{JOINTS},'
                     f'{COMMANDS},/clock]')
    gate = ','.join(['/ebac_controller/state:2', '/clock:2', '/mujoco_joint/config:3',
                     f'{COMMANDS}:1', '/dpm_monitor/poles:1', '/dpm_monitor/dominant:1',
                     '/ebac_controller/config:1', '/dpm_monitor/config:1'])
    context, node = procutil.driver_node(env, 'mujoco_test')
    statuses = {}

    def on_diagnostics(msg):
        for status in msg.status:
            values = {kv.key: kv.value for kv in status.values}
            if 'model_source' in values:
                statuses[status.name.split(':')[0]] = values['model_source']

    node.create_subscription(DiagnosticArray, '/diagnostics', on_diagnostics, 100)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    procs = {}
    try:
        procs['controller'] = procutil.start_process(_module(
            'ebac_controller', '--params-file', PRESET, '-p', 'use_sim_time:=true',
            '-p', 'joints:=[arm_motor_joint]', '-p', 'feedback_joint:=arm_link_joint',
            '-p', 'model_node:=mujoco_joint', *remaps), env)
        # No preset: its own plant.* are the paper's, so a fallback would give other poles.
        procs['monitor'] = procutil.start_process(_module(
            'dpm_monitor', '-p', 'model_node:=mujoco_joint', '-p', 'wait_for_readers:=1'), env)
        procs['recorder'] = procutil.start_process(_module(
            'mcap_recorder', '-p', f'output_dir:={bags}', '-p', 'use_sim_time:=true',
            '-p', f'topics:={record_topics}'), env)
        procs['plant'] = procutil.start_process(_module(
            'mujoco_joint', '-p', f'mjcf_file:={_user_mjcf(tmp_path)}',
            '-p', 'clock_mode:=lockstep', '-p', f'duration_s:={RUN_S}',
            '-p', 'joints:=[arm_motor_joint]', '-p', 'link_joint:=arm_link_joint',
            '-p', 'wait_for_subscribers:=2', '-p', f'wait_for_topics:={gate}',
            '-r', f'joint_states:={JOINTS}', '-r', f'effort_controller/commands:={COMMANDS}'),
            env)
        ended = procutil.spin_until(executor, lambda: procs['plant'].poll() is not None, 180.0,
                                    [p for k, p in procs.items() if k != 'plant'])
        assert ended and procs['plant'].returncode == 0
        procutil.spin_for(executor, 1.5)      # the recorder drains, diagnostics come
        assert procutil.stop_process(procs.pop('recorder')) == 0

        # The guard with the description's model, asked as `ros2 param set` asks.
        client = AsyncParameterClient(node, 'ebac_controller')
        assert client.wait_for_services(timeout_sec=10.0)

        def set_gain(value):
            future = client.set_parameters([Parameter('k_pf', value=value)])
            executor.spin_until_future_complete(future, timeout_sec=30.0)
            return future.result().results[0]

        refused = set_gain(5.0)
        accepted = set_gain(0.5)
        assert procutil.spin_until(executor, lambda: len(statuses) >= 2, 10.0)
    finally:
        for proc in procs.values():
            procutil.stop_process(proc)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)

    assert not refused.successful
    match = re.search(r'refused by the stability guard: .*\|z\| = (\S+) \(s = (\S+)j, loop '
                      r'unstable\)', refused.reason)
    assert match, refused.reason
    assert float(match.group(1)) > 1.0 and complex(match.group(2) + 'j').real > 0.0
    assert accepted.successful, accepted.reason
    assert statuses == {'ebac_controller': '/mujoco_joint/config',
                        'dpm_monitor': '/mujoco_joint/config'}, statuses

    # The loop's trajectory against the core's sampled simulation of the physical preset.
    values = load_preset('physical')
    run = simulate_sampled(build_model(values['joint_sim']),
                           build_controller(values['ebac_controller']), RUN_S, 0.001,
                           build_profile(values['ebac_controller']),
                           substeps=int(values['joint_sim']['substeps']))
    bag = _bag_of(bags)
    states = _read_bag(bag)['/ebac_controller/state']
    names = list(states[0][1].name)
    x3 = np.array([m.position[names.index('x3')] for _, m in states])
    stamps = np.array([conv.stamp_to_ns(m.header.stamp) for _, m in states])
    assert stamps[0] == 0 and len(stamps) == int(round(RUN_S / 0.001))
    x3_diff = float(np.abs(x3 - run.x[:len(x3), 2]).max())
    print(f'\nMuJoCo loop vs simulate_sampled: max |x3| difference {x3_diff:.3g} rad')
    assert x3_diff < 3e-4          # measured 6.4e-5 rad (docs/model.md)

    analyzed = subprocess.run(
        [sys.executable, '-m', 'ebac_ros.tools.analyze', str(bag), '--model-node',
         'mujoco_joint', '--json', '--no-report', '--quiet'], capture_output=True, text=True,
        env=env, cwd=tmp_path, timeout=300)
    assert analyzed.returncode in (0, 1), analyzed.stderr
    doc = json.loads(analyzed.stdout)
    reproduced = subprocess.run(
        [sys.executable, '-m', 'ebac_ros.tools.reproduce', '--preset', 'physical', '--mode',
         'sampled', '--json', '--figures', ''], capture_output=True, text=True, env=env,
        cwd=tmp_path, timeout=300, check=True)
    ref = json.loads(reproduced.stdout)
    print(f'analysis: rise {doc["rise_time_s"]}, settling {doc["settling_time_s"]}, overshoot '
          f'{doc["overshoot_pct"]}; reproduce: rise {ref["rise_time_s"]}, settling '
          f'{ref["settling_time_s"]}, overshoot {ref["overshoot_pct"]}; problems '
          f'{doc["problems"]}')
    assert doc['config']['model_node'] == 'mujoco_joint'
    assert doc['config']['nodes']['joint_sim']['source'] == 'config topic'
    assert doc['preset'] == 'physical'
    for key in ('rise_time_s', 'settling_time_s'):
        assert doc[key] == pytest.approx(ref[key], rel=0.01), key
    assert abs(doc['overshoot_pct'] - ref['overshoot_pct']) <= 0.01
    assert doc['pole_check']['checked'] > 0 and doc['pole_check']['mismatches'] == 0


def test_real_time_at_1khz_holds_the_last_finite_command(ros_env, tmp_path):
    """Wall-clock stamps in order, every sample published or counted late, bad commands dropped."""
    env = procutil.with_repo_path(ros_env)
    context, node = procutil.driver_node(env, 'mujoco_rt_test')
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray
    states = []
    pub = node.create_publisher(Float64MultiArray, '/effort_controller/commands', 100)
    sends = {50: [0.2], 300: [float('nan')], 400: [0.1, 0.3]}

    def on_state(msg):
        states.append((conv.stamp_to_ns(msg.header.stamp), list(msg.name),
                       list(msg.effort), list(msg.position)))
        if len(states) in sends:
            pub.publish(Float64MultiArray(data=sends[len(states)]))

    node.create_subscription(JointState, '/joint_states', on_state, 1000)
    reports = []
    node.create_subscription(DiagnosticArray, '/diagnostics', lambda msg: reports.extend(
        {kv.key: kv.value for kv in s.values} | {'': s.message, 'level': s.level}
        for s in msg.status if s.name == 'mujoco_joint: MuJoCo joint'), 100)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    log = tmp_path / 'plant.log'
    try:
        with open(log, 'w') as out:
            plant = procutil.start_process(_module(
                'mujoco_joint', '-p', f'duration_s:={RUN_S}'), env, stdout=out,
                stderr=subprocess.STDOUT)
            ended = procutil.spin_until(executor, lambda: plant.poll() is not None, 120.0)
            code = procutil.stop_process(plant)
            text = log.read_text()
            done = re.search(r'done: (\d+) samples, (\d+) dropped commands, \d+ unsolicited, '
                             r'(\d+) samples skipped', text)
            assert done, text
            samples, dropped, skipped = (int(g) for g in done.groups())
            # what is still in flight to this probe on a busy host (reliable: it comes)
            procutil.spin_until(executor, lambda: len(states) + skipped >= samples, 10.0)
            procutil.spin_until(executor, lambda: any(
                r[''].startswith('done: ') for r in reports), 10.0)
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    assert ended and code == 0
    assert samples == int(round(RUN_S / 0.001)) and dropped == 2
    assert len(states) + skipped == samples     # each sample published or counted as skipped
    stamps = [s[0] for s in states]
    assert all(b > a for a, b in zip(stamps, stamps[1:]))
    assert stamps[-1] - stamps[0] >= 0.9 * RUN_S * 1e9       # wall-clock stamps
    assert all(s[1] == ['motor_joint', 'link_joint'] for s in states)
    # From well after the first command on, the motor's effort is it: NaN and a wrong length
    # were dropped, the last finite command held (ros2_control's hold, command_timeout_s 0).
    assert {s[2][0] for s in states[350:]} == {0.2}
    assert states[-1][3][1] > 0.01                 # the link turned under the held torque
    # /diagnostics says the same: the two dropped commands (WARN in the report after them),
    # and at the end the counts of the log line.
    last = next(r for r in reports if r[''].startswith('done: '))
    assert last[''] == re.search(r'done: [^\n]*stalls', text).group(0)
    assert (int(last['samples']), int(last['dropped_commands']), int(last['skipped_samples'])) \
        == (samples, dropped, skipped)
    assert any(r['level'] == DiagnosticStatus.WARN and 'dropped commands' in r['']
               for r in reports), reports
