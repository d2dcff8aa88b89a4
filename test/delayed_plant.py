"""
A lockstep plant of the tests' own whose sensor path is D samples late (a delaying relay).

At sample k it publishes ``/clock`` = k T and, as ``/joint_states``, the state of sample k - D
with that sample's stamp, then waits for the command answering it and steps the joint with it:
z[k+1] = Phi z[k] + Gamma v(z[k - D]), the loop with a D-sample delay, exactly the core's
``simulate_sampled(command_delay_samples=D)``. The first D samples get v = 0. The controller
(under use_sim_time) measures the delay as the state age, as a real relay would show it. Its
model goes out as joint_sim's latched ``/joint_sim/config`` record would (the preset's
joint_sim values and the period), so the guard and the monitor judge the plant that runs.

Usage: ``python delayed_plant.py PRESET DURATION_S DELAY_SAMPLES [--wait-subscribers N]
[--wait-step-margin]``; the last waits (before the first sample) until the monitor's
/diagnostics carry a step delay margin, so that its reports from the first sample on have it.
"""

import argparse
import collections
import math
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray

from ebac_ros.core import JointSimulator
from ebac_ros.nodes import conversions as conv
from ebac_ros.nodes.qos import CONFIG_QOS
from ebac_ros.preset import build_model, load_preset
from ebac_ros.wire.config import config_body, config_tail
import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.qos import QoSProfile
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String

PERIOD_NS = 1_000_000


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument('preset')
    parser.add_argument('duration_s', type=float)
    parser.add_argument('delay_samples', type=int)
    parser.add_argument('--wait-subscribers', type=int, default=1)
    parser.add_argument('--wait-step-margin', action='store_true')
    args = parser.parse_args(rclpy.utilities.remove_ros_args(sys.argv)[1:])
    rclpy.init()
    node = rclpy.create_node('delayed_plant')
    values = load_preset(args.preset)['joint_sim']
    sim = JointSimulator(build_model(values), PERIOD_NS * 1e-9, int(values['substeps']),
                         values['initial_state'])
    commands = []
    qos = QoSProfile(depth=1000)
    config_pub = node.create_publisher(String, '/joint_sim/config', CONFIG_QOS)
    config_pub.publish(String(data=config_body('/joint_sim', dict(
        values, period_s=PERIOD_NS * 1e-9)) + config_tail(0, None)))
    state_pub = node.create_publisher(JointState, '/joint_states', qos)
    clock_pub = node.create_publisher(Clock, '/clock', qos)
    node.create_subscription(Float64MultiArray, '/effort_controller/commands',
                             lambda msg: commands.append(float(msg.data[0])), qos)
    step_margins = []

    def on_diagnostics(msg):
        step_margins.extend(float(kv.value) for status in msg.status
                            if status.name.startswith('dpm_monitor') for kv in status.values
                            if kv.key == 'step_margin_samples')

    node.create_subscription(DiagnosticArray, '/diagnostics', on_diagnostics, qos)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    past = collections.deque()
    try:
        # The controller and the recorder on the states, the monitor and the recorder on the
        # controller's records, the recorder on the monitor's reports (as joint_sim's gate).
        while (state_pub.get_subscription_count() < args.wait_subscribers
               or node.count_subscribers('/ebac_controller/state') < 2
               or node.count_subscribers('/dpm_monitor/dominant') < 1):
            executor.spin_once(timeout_sec=0.02)
        end = time.monotonic() + 300.0
        while (args.wait_step_margin and time.monotonic() < end
               and not any(math.isfinite(m) for m in step_margins)):
            executor.spin_once(timeout_sec=0.1)
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.02)
        steps = int(round(args.duration_s * 1e9 / PERIOD_NS))
        for k in range(steps + 1):
            stamp_ns = k * PERIOD_NS
            past.append((stamp_ns, sim.x.copy(), sim.drive_output(0.0)))
            clock_pub.publish(Clock(clock=conv.ns_to_stamp(stamp_ns)))
            v = 0.0
            if k >= args.delay_samples:
                seen_ns, x, tau = past.popleft()
                answered = len(commands)
                state_pub.publish(conv.arrays_to_joint_state(seen_ns, x, tau))
                deadline = time.monotonic() + 10.0
                while len(commands) == answered and time.monotonic() < deadline:
                    executor.spin_once(timeout_sec=0.01)
                if len(commands) == answered:
                    raise RuntimeError(f'no command for the state of {seen_ns} ns')
                v = commands[-1]
            if k < steps:
                sim.step(v)
        for _ in range(50):
            executor.spin_once(timeout_sec=0.01)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
