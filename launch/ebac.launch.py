"""
Launch the E-BAC loop: joint simulator, controller, pole monitor and (by default) the recorder.

Usage (in a sourced ROS 2 Jazzy workspace)::

    ros2 launch ebac_ros ebac.launch.py                          # paper preset, real time
    ros2 launch ebac_ros ebac.launch.py mode:=lockstep duration_s:=5.0
    ros2 launch ebac_ros ebac.launch.py preset:=physical params_file:=tuned.yaml
    ros2 launch ebac_ros ebac.launch.py record:=false loop:=separate
    ros2 launch ebac_ros ebac.launch.py preset:=physical plant:=mujoco
    ros2 launch ebac_ros ebac.launch.py plant:=none params_file:=my_arm.yaml \
        commands_topic:=/arm_effort_controller/commands             # real hardware

Arguments: ``preset`` (``share/ebac_ros/config/<preset>.yaml``), ``mode`` (``realtime`` at the
preset's rate, or ``lockstep``, flat out), ``duration_s`` (sim time; empty: forever in real
time, 10 s in lockstep), ``params_file`` (loaded after the preset), ``record`` and
``output_dir`` (the recorder's folder), ``loop`` (``composed``: joint_sim and ebac_controller in
one process, ``ebac_loop``; ``separate``: a process each), ``namespace`` (every node and topic
under it: ``namespace:=arm1`` runs ``/arm1/joint_sim`` on ``/arm1/joint_states``, a second arm
beside it), ``plant`` (``joint_sim``; ``mujoco``: ``mujoco_joint`` runs the MJCF and
describes its model; ``none``: no plant node, for hardware behind ros2_control's topics, real
time until Ctrl-C, the model from the monitor's ``plant.*``), ``commands_topic`` (the hardware's
effort commands topic). They are checked before any node starts
(:func:`ebac_ros.session.plan_session`), every params file as the nodes will check it (types,
ranges, the stability guard's judgement of the starting gains); the node list and parameters
come from that plan. The plant node starts its first sample once the others are connected. With
a duration the monitor ends once it has answered every record of the run and the recorder once
it has written the monitor's last reports; the launch ends with the last of them (forever: with
the plant node, or Ctrl-C). A node that exits with a non-zero code ends the launch with exit
code 1 and the node's reason (its last line on stderr).
"""

import os
import tempfile

from ament_index_python.packages import get_package_share_directory
from ebac_ros.session import overrides_yaml, plan_session
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, OpaqueFunction
from launch.actions import RegisterEventHandler
from launch.event_handlers import OnProcessExit, OnProcessIO
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

PACKAGE = 'ebac_ros'
ARGUMENTS = (
    ('preset', 'paper', 'Parameter preset: share/ebac_ros/config/<preset>.yaml'),
    ('mode', 'realtime', 'realtime (at the preset rate) or lockstep (flat out, needs a '
     'duration)'),
    ('duration_s', '', 'Sim time to run (s); empty: forever in real time, 10 s in lockstep'),
    ('params_file', '', 'Extra params file, loaded after the preset (its values win)'),
    ('record', 'true', 'Record the run to MCAP with mcap_recorder (true or false)'),
    ('output_dir', '', "The recorder's folder (empty: the preset's, bags/)"),
    ('loop', 'composed', 'composed (joint_sim and ebac_controller in one process) or separate'),
    ('loop_cpu', '', "CPU for joint_sim's loop thread; the monitor and the recorder run on the "
     'other CPUs (empty: no pinning)'),
    ('namespace', '', 'Namespace of every node and its topics, e.g. arm1 (empty: the root)'),
    ('plant', 'joint_sim', 'joint_sim (the simulator), mujoco (mujoco_joint, the MJCF) or none '
     '(real hardware behind ros2_control topics, started by you)'),
    ('commands_topic', '', "The hardware's effort commands topic, e.g. "
     '/arm_effort_controller/commands (empty: effort_controller/commands)'),
)


class NodeFailed(RuntimeError):
    """A launched node exited with a non-zero code: ``ros2 launch`` then exits with 1."""


def _exit_check(name, stderr_lines):
    """Return the OnProcessExit callback that raises, with the node's reason, on a failure."""
    def on_exit(event, _context):
        if event.returncode in (0, None) or event.returncode < 0:
            return None     # the end of the run, or a signal of the shutdown
        reason = next((line for line in reversed(stderr_lines) if line.strip()),
                      '(no output on stderr)')
        # An exception in an event handler makes the launch service shut down and return 1
        # ('Caught exception in launch'), which is the exit code of ros2 launch.
        raise NodeFailed(f'{name} exited with code {event.returncode}: {reason.strip()}')
    return on_exit


def _collect_stderr(stderr_lines):
    def on_stderr(event):
        stderr_lines.extend(event.text.decode(errors='replace').splitlines())
        del stderr_lines[:-20]
    return on_stderr


def _launch_nodes(context):
    values = {name: LaunchConfiguration(name).perform(context) for name, _, _ in ARGUMENTS}
    config_dir = os.path.join(get_package_share_directory(PACKAGE), 'config')
    # Raises with a reason that names the argument: nothing has been started yet.
    plan = plan_session(config_dir=config_dir, **values)
    params_files = [str(path) for path in plan.params_files]
    nodes = {}
    for node_plan in plan.nodes:
        # The session's own values, a block per node the process hosts.
        with tempfile.NamedTemporaryFile('w', prefix=f'{node_plan.name}_', suffix='.yaml',
                                         delete=False) as stream:
            stream.write(overrides_yaml(node_plan, plan.namespace))
        single = node_plan.nodes == (node_plan.name,)
        nodes[node_plan.name] = Node(
            package=PACKAGE, executable=node_plan.name, output='screen',
            parameters=params_files + [stream.name], namespace=plan.namespace,
            remappings=[tuple(rule.split(':=', 1)) for rule in plan.remaps],
            # A name would rename every node of a composed process: only for single ones.
            **({'name': node_plan.name} if single else {}))
    # With a duration the monitor and the recorder end by themselves once drained (their
    # end_with_run): the launch ends when the last of them has, so no node holding data is
    # signalled; forever, it ends with joint_sim (or Ctrl-C).
    last = plan.last_process
    end_with_the_run = RegisterEventHandler(OnProcessExit(
        target_action=nodes[last],
        on_exit=[EmitEvent(event=Shutdown(reason=f'{last} ended after the run'))]))
    failures = []
    for name, node in nodes.items():
        stderr_lines = []
        failures += [
            RegisterEventHandler(OnProcessIO(target_action=node,
                                             on_stderr=_collect_stderr(stderr_lines))),
            RegisterEventHandler(OnProcessExit(target_action=node,
                                               on_exit=_exit_check(name, stderr_lines)))]
    return list(nodes.values()) + failures + [end_with_the_run]


def generate_launch_description():
    """Return the launch description: the session's arguments and its nodes."""
    return LaunchDescription(
        [DeclareLaunchArgument(name, default_value=default, description=description)
         for name, default, description in ARGUMENTS]
        + [OpaqueFunction(function=_launch_nodes)])
