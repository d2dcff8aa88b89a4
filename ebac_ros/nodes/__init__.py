"""rclpy nodes of ebac_ros: message <-> numpy around one call into ``ebac_ros.core``."""

import os
import sys

# The ROS 2 wheels from PyPI install share/ (ament index, type support descriptions) under the
# venv prefix, and ament_index raises OSError when AMENT_PREFIX_PATH is unset. Setting it here,
# before any node module imports rclpy, lets `python -m ebac_ros.nodes.<name>` work from a venv
# without a sourced setup file; a value already set (a colcon install, a real ROS) is kept.
os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)
