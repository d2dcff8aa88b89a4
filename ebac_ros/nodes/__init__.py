"""rclpy nodes of ebac_ros: message <-> numpy around one call into ``ebac_ros.core``."""

import os
import sys

# The ROS 2 wheels from PyPI install share/ (ament index, type support descriptions) under the
# venv prefix, and ament_index raises OSError when AMENT_PREFIX_PATH is unset. Setting it here,
# before any node module imports rclpy, lets `python -m ebac_ros.nodes.<name>` work from a venv
# without a sourced setup file; a value already set (a colcon install, a real ROS) is kept.
os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)

# A process that runs a node notes SIGINT/SIGTERM from here on, before the node's module imports
# rclpy, numpy and scipy: a Ctrl-C during those imports ends the node quietly (start.py).
from ebac_ros.nodes import start  # noqa: E402 - after the environment is set, on purpose

start.install_for_node_program()
