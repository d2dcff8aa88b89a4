"""
Launch the EBAC loop with one preset: joint simulator, controller, pole monitor, recorder.

Usage (in a sourced ROS 2 Jazzy workspace)::

    ros2 launch ebac_ros ebac.launch.py preset:=paper record:=true

``preset`` names ``share/ebac_ros/config/<preset>.yaml``, which holds a ``ros__parameters``
block per node; ``record:=false`` leaves out the MCAP recorder.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.actions import OpaqueFunction
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

PACKAGE = 'ebac_ros'


def _preset_params_file(preset):
    params_file = os.path.join(
        get_package_share_directory(PACKAGE), 'config', f'{preset}.yaml')
    if not os.path.isfile(params_file):
        raise RuntimeError(
            f'preset "{preset}" not found: no {params_file} '
            f'(installed presets: {_installed_presets()})')
    return params_file


def _installed_presets():
    config_dir = os.path.join(get_package_share_directory(PACKAGE), 'config')
    return ', '.join(sorted(
        name[:-len('.yaml')] for name in os.listdir(config_dir) if name.endswith('.yaml')))


def _launch_nodes(context):
    # The preset is a launch argument, so its file can only be resolved at launch time.
    params_file = _preset_params_file(LaunchConfiguration('preset').perform(context))
    return [
        Node(
            package=PACKAGE, executable='joint_sim', name='joint_sim',
            parameters=[params_file], output='screen'),
        Node(
            package=PACKAGE, executable='ebac_controller', name='ebac_controller',
            parameters=[params_file], output='screen'),
        Node(
            package=PACKAGE, executable='dpm_monitor', name='dpm_monitor',
            parameters=[params_file], output='screen'),
        Node(
            package=PACKAGE, executable='mcap_recorder', name='mcap_recorder',
            parameters=[params_file], output='screen',
            condition=IfCondition(LaunchConfiguration('record'))),
    ]


def generate_launch_description():
    """Return the launch description: the preset and record arguments and the four nodes."""
    return LaunchDescription([
        DeclareLaunchArgument(
            'preset', default_value='paper',
            description='Parameter preset: share/ebac_ros/config/<preset>.yaml'),
        DeclareLaunchArgument(
            'record', default_value='true',
            description="Record the run to MCAP with mcap_recorder ('true' or 'false')"),
        OpaqueFunction(function=_launch_nodes),
    ])
