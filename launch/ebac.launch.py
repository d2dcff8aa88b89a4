"""
Launch the E-BAC loop: joint simulator, controller, pole monitor and (by default) the recorder.

Usage (in a sourced ROS 2 Jazzy workspace)::

    ros2 launch ebac_ros ebac.launch.py                          # paper preset, real time
    ros2 launch ebac_ros ebac.launch.py mode:=lockstep duration_s:=5.0
    ros2 launch ebac_ros ebac.launch.py preset:=physical params_file:=tuned.yaml
    ros2 launch ebac_ros ebac.launch.py record:=false loop:=separate

Arguments: ``preset`` (``share/ebac_ros/config/<preset>.yaml``), ``mode`` (``realtime`` at the
preset's rate, or ``lockstep``, flat out), ``duration_s`` (sim time; empty: forever in real
time, 10 s in lockstep), ``params_file`` (loaded after the preset), ``record`` and
``output_dir`` (the recorder's folder), ``loop`` (``composed``: joint_sim and ebac_controller in
one process, ``ebac_loop``; ``separate``: a process each). They are checked before any node starts
(:func:`ebac_ros.session.plan_session`); the node list and parameters come from that plan.
joint_sim starts its first sample once the others are connected. With a duration the monitor
ends once it has answered every record of the run and the recorder once it has written the
monitor's last reports; the launch ends with the last of them (forever: with joint_sim).
"""

import os
import tempfile

from ament_index_python.packages import get_package_share_directory
from ebac_ros.session import overrides_yaml, plan_session
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, OpaqueFunction
from launch.actions import RegisterEventHandler
from launch.event_handlers import OnProcessExit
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
)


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
            stream.write(overrides_yaml(node_plan))
        single = node_plan.nodes == (node_plan.name,)
        nodes[node_plan.name] = Node(
            package=PACKAGE, executable=node_plan.name, output='screen',
            parameters=params_files + [stream.name],
            # A name would rename every node of a composed process: only for single ones.
            **({'name': node_plan.name} if single else {}))
    # With a duration the monitor and the recorder end by themselves once drained (their
    # end_with_run): the launch ends when the last of them has, so no node holding data is
    # signalled; forever, it ends with joint_sim (or Ctrl-C).
    last = plan.last_process
    end_with_the_run = RegisterEventHandler(OnProcessExit(
        target_action=nodes[last],
        on_exit=[EmitEvent(event=Shutdown(reason=f'{last} ended after the run'))]))
    return list(nodes.values()) + [end_with_the_run]


def generate_launch_description():
    """Return the launch description: the session's arguments and its nodes."""
    return LaunchDescription(
        [DeclareLaunchArgument(name, default_value=default, description=description)
         for name, default, description in ARGUMENTS]
        + [OpaqueFunction(function=_launch_nodes)])
