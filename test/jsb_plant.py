"""
A plant node of the tests' own, as ros2_control would present real hardware.

Written like joint_state_broadcaster and an effort forward controller (JointGroupEffortController).

``/joint_states`` in its own joint order with an extra joint, wall-clock stamps, at 1 kHz from a
deadline loop; ``/arm_effort_controller/commands`` (``std_msgs/Float64MultiArray``, one entry per
commanded joint): the last finite command is held and written at the next cycle (read-update-
write), non-finite ones dropped; a cycle this process reaches late steps the held command over the
samples it missed (as the hardware moves on meanwhile), and the end prints how often and the
longest such hold. ``--hold-samples D`` applies each command D samples later than
it would be (an actuator delay the controller cannot see). The dynamics are the package's core
simulator of the preset (the oracle of the E-BAC loop); the node itself is not the package's.

Usage: ``python jsb_plant.py PRESET DURATION_S [--hold-samples D] [--wait-subscribers N]``.
"""

import argparse
import collections
import math
import sys
import time

from ebac_ros.core import JointSimulator
from ebac_ros.preset import build_model, load_preset
import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

NAMES = ['gripper_joint', 'arm_link_joint', 'arm_motor_joint']
PERIOD_S = 0.001


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument('preset')
    parser.add_argument('duration_s', type=float)
    parser.add_argument('--hold-samples', type=int, default=0)
    parser.add_argument('--wait-subscribers', type=int, default=1)
    args = parser.parse_args(rclpy.utilities.remove_ros_args(sys.argv)[1:])
    rclpy.init()
    node = rclpy.create_node('arm_hardware')
    values = load_preset(args.preset)['joint_sim']
    sim = JointSimulator(build_model(values), PERIOD_S, int(values['substeps']),
                         values['initial_state'])
    held = collections.deque([0.0] * (args.hold_samples + 1), maxlen=args.hold_samples + 1)
    latest = [0.0]

    def on_command(msg):
        if len(msg.data) == 1 and math.isfinite(msg.data[0]):
            latest[0] = float(msg.data[0])

    pub = node.create_publisher(JointState, '/joint_states', 1000)
    node.create_subscription(Float64MultiArray, '/arm_effort_controller/commands', on_command,
                             1000)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        while pub.get_subscription_count() < args.wait_subscribers:
            executor.spin_once(timeout_sec=0.02)
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.02)
        msg = JointState()
        msg.name = NAMES
        start = time.monotonic()
        late_cycles = longest = 0
        while True:
            due = int((time.monotonic() - start) / PERIOD_S)
            if due * PERIOD_S > args.duration_s:
                break
            behind = due - sim.step_index
            if behind > 1:                   # this process was late: the command was held
                late_cycles += 1
                longest = max(longest, behind)
            while sim.step_index < due:      # a late cycle catches up on the held command
                held.append(latest[0])       # write: the newest command, D samples late
                sim.step(held[0])
            x1, x2, x3, x4 = (float(v) for v in sim.x)
            msg.header.stamp = node.get_clock().now().to_msg()
            msg.position = [0.0, x3, x1]
            msg.velocity = [0.0, x4, x2]
            msg.effort = [0.0, 0.0, held[0]]
            pub.publish(msg)
            next_s = start + (due + 1) * PERIOD_S
            while time.monotonic() < next_s:
                executor.spin_once(timeout_sec=max(next_s - time.monotonic(), 0.0))
        for _ in range(20):
            executor.spin_once(timeout_sec=0.01)
        print(f'late cycles {late_cycles}, longest hold {longest} samples', flush=True)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
