"""
Energy-based adaptive control (EBAC) with dominant-pole monitoring (DPM) for ROS 2.

Subpackages: ``core`` (numpy/scipy model, gain laws, poles; no ROS import), ``nodes`` (thin
rclpy nodes), ``bag`` (rosbag2-compatible MCAP) and ``tools`` (command-line entry points).
"""

__version__ = '0.1.0'
