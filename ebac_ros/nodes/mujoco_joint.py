"""
A MuJoCo joint behind ros2_control's topics: node ``/mujoco_joint``.

It loads an MJCF (``mjcf_file``; '' = ``config/mujoco/flexible_joint.xml``, the physical preset)
and speaks joint_state_broadcaster's and JointGroupEffortController's contract: every hinge of
the MJCF on ``joint_states`` in its own order (angles from the world), ``data[i]`` of
``effort_controller/commands`` the torque of ``joints[i]``; a non-finite or wrong-length command
is dropped and the last one held (forever unless ``command_timeout_s`` > 0, as ros2_control).
Relative names: remap them or push the node into a namespace. Real time: a deadline loop, wall
stamps. Lockstep: sample k at sim time k * period_s with ``/clock``, advanced only by its
command (exact, repeatable). Its counts go on ``/diagnostics``, its latched ``~/config`` carries
the model its MJCF describes (:func:`ebac_ros.mujoco_plant.describe_flexible_joint`), for
``model_node:=mujoco_joint``.
The dynamics are MuJoCo's alone: nothing of ``ebac_ros.core`` is imported (an oracle).
"""

import math
import sys
import time
from typing import Any, Dict, List, Optional, Tuple

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from ebac_ros.mujoco_plant import (default_mjcf_path, describe_flexible_joint, MujocoJoint,
                                   MujocoModelError)
from ebac_ros.nodes.entry import quiet_logger, run_node
from ebac_ros.nodes.qos import CLOCK_QOS, COMMAND_QOS, CONFIG_QOS, DATA_QOS, DIAGNOSTICS_QOS
from ebac_ros.param_tables import MUJOCO_JOINT
from ebac_ros.wire.config import config_text, ConfigRecord
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor
import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String

NODE_NAME = 'mujoco_joint'
WAIT_LOG_PERIOD_S = 5.0
#: /diagnostics once a second (wall time), as diagnostic_updater publishes.
DIAGNOSTICS_PERIOD_S = 1.0
NS_PER_S = 1_000_000_000

#: The node's parameters (the launch's params check reads the same table).
PARAMETERS = MUJOCO_JOINT


def _wanted_topics(text: str) -> List[Tuple[str, int]]:
    wanted = []
    for entry in (e.strip() for e in text.split(',')):
        if entry:
            topic, _, count = entry.partition(':')
            wanted.append((topic, int(count) if count else 1))
    return wanted


class MujocoJointNode(Node):
    """Node ``/mujoco_joint``: an MJCF plant in real time or lockstep."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        for name, spec in PARAMETERS.items():
            descriptor = ParameterDescriptor(description=spec.description,
                                             read_only=spec.read_only)
            if spec.min_value is not None and isinstance(spec.default, float):
                descriptor.floating_point_range = [FloatingPointRange(
                    from_value=spec.min_value, to_value=spec.max_value)]
            self.declare_parameter(name, spec.default, descriptor)
        self._values = {name: self.get_parameter(name).value for name in PARAMETERS}
        for name, spec in PARAMETERS.items():
            if spec.choices and self._values[name] not in spec.choices:
                raise MujocoModelError(f'{name}: {self._values[name]!r} is not '
                                       f'{" or ".join(spec.choices)}')
        path = str(self._values['mjcf_file']) or str(default_mjcf_path())
        self._joints = [str(j) for j in self._values['joints']]
        self._plant = MujocoJoint(path, float(self._values['period_s']), self._joints,
                                  bool(self._values['world_angles']))
        self._dt_ns = int(round(float(self._values['period_s']) * NS_PER_S))
        self._lockstep = self._values['clock_mode'] == 'lockstep'
        if self._lockstep and self.get_parameter('use_sim_time').value:
            self.set_parameters([Parameter('use_sim_time', value=False)])

        self._state_pub = self.create_publisher(JointState, 'joint_states', DATA_QOS)
        self._clock_pub = (self.create_publisher(ClockMsg, '/clock', CLOCK_QOS)
                           if self._lockstep else None)
        self._command_sub = self.create_subscription(
            Float64MultiArray, 'effort_controller/commands', self._on_command, COMMAND_QOS)
        self._config_pub = self.create_publisher(String, '~/config', CONFIG_QOS)
        self._config_pub.publish(String(data=config_text(ConfigRecord(
            self.get_fully_qualified_name(), 0, None, self._record(path)))))

        self._command = [0.0] * len(self._joints)
        self._command_time_s = -math.inf
        self._published = 0
        self._answers = 0
        self._dropped = 0
        self._unsolicited = 0
        self._skipped = 0
        self._stalls = 0
        self._next_clock_ns = 0
        self._reported = (0, 0, 0, 0)
        self._diagnostics_pub = self.create_publisher(DiagnosticArray, '/diagnostics',
                                                      DIAGNOSTICS_QOS)
        self._diagnostics_timer = self.create_timer(
            DIAGNOSTICS_PERIOD_S, self._on_diagnostics_timer,
            clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._msg = JointState()
        self._msg.name = list(self._plant.names)
        self.get_logger().info(
            f'{self._values["clock_mode"]} at {1.0 / float(self._values["period_s"]):g} Hz: '
            f'{path} ({self._plant.substeps} MuJoCo steps of {self._plant.model.opt.timestep:g}'
            f' s per sample), joints {self._plant.names}, commands {self._joints}')

    def _record(self, path: str) -> Dict[str, Any]:
        """Return the ~/config parameters: this node's, and the model the MJCF describes."""
        record: Dict[str, Any] = dict(self._values)
        record['mjcf_file'] = path
        if not self._values['publish_model']:
            return record
        try:
            record.update(describe_flexible_joint(self._plant, self._joints[0],
                                                  str(self._values['link_joint'])))
        except MujocoModelError as err:
            # No plant.* a reader could mistake for a model: 'unknown' builds none.
            record['plant.model'] = 'unknown'
            record['model_error'] = str(err)
            self.get_logger().warning(f'no model description of {path}: {err}')
        return record

    # -- callbacks -------------------------------------------------------------------------
    def _on_command(self, msg: Float64MultiArray) -> None:
        # Lockstep: the n-th command answers the n-th sample; a dropped one answers it too
        # (the joint must not wait because the controller sent NaN) and the last is held.
        if self._lockstep:
            if self._answers >= self._published:
                self._unsolicited += 1
                return
            self._answers += 1
        else:
            self._answers = self._published
        data = list(msg.data)
        if len(data) != len(self._joints) or not all(math.isfinite(v) for v in data):
            self._dropped += 1
            if self._dropped == 1 or self._dropped % 1000 == 0:
                self.get_logger().warning(
                    f'dropped command {data!r} ({self._dropped} so far): needs '
                    f'{len(self._joints)} finite values for {self._joints}; holding '
                    f'{self._command}')
            return
        self._command = data
        self._command_time_s = time.monotonic()

    # -- diagnostics -----------------------------------------------------------------------
    def _on_diagnostics_timer(self) -> None:
        self._publish_diagnostic()

    def _publish_diagnostic(self, message: str = '') -> None:
        """
        Publish the joint's counts on /diagnostics: WARN while one grew since the last report.

        Named as diagnostic_updater names a status (``<node>: MuJoCo joint``, the node with its
        namespace, so that two arms' joints do not report under one name).
        """
        counts = (self._dropped, self._unsolicited, self._skipped, self._stalls)
        grew = [name for name, now, before in zip(
            ('dropped commands', 'unsolicited commands', 'samples skipped (late)', 'stalls'),
            counts, self._reported) if now > before]
        self._reported = counts
        level = DiagnosticStatus.WARN if grew else DiagnosticStatus.OK
        name = self.get_fully_qualified_name().lstrip('/')
        age_s = time.monotonic() - self._command_time_s
        status = DiagnosticStatus(
            level=level, name=f'{name}: MuJoCo joint', hardware_id=f'ebac_ros/{name}',
            message=message or ('more ' + ', '.join(grew) if grew else 'running'))
        status.values = [KeyValue(key=key, value=str(value)) for key, value in (
            ('clock_mode', self._values['clock_mode']),
            ('samples', self._plant.step_index),
            ('sim_time_s', f'{self._plant.step_index * self._plant.period_s:.6f}'),
            ('dropped_commands', self._dropped),
            ('unsolicited_commands', self._unsolicited),
            ('skipped_samples', self._skipped),
            ('stalls', self._stalls),
            ('command_age_ms', f'{age_s * 1e3:.3f}' if math.isfinite(age_s) else 'inf'))]
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self._diagnostics_pub.publish(array)

    # -- samples ---------------------------------------------------------------------------
    def _publish_sample(self, stamp_ns: int) -> None:
        msg = self._msg
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, NS_PER_S)
        msg.position = self._plant.positions()
        msg.velocity = self._plant.velocities()
        msg.effort = self._plant.efforts()
        self._published += 1
        self._state_pub.publish(msg)
        if self._clock_pub is not None and stamp_ns >= self._next_clock_ns:
            clock = ClockMsg()
            clock.clock.sec, clock.clock.nanosec = divmod(stamp_ns, NS_PER_S)
            self._clock_pub.publish(clock)
            self._next_clock_ns = stamp_ns + int(
                round(float(self.get_parameter('clock_period_s').value) * NS_PER_S))

    def _end_index(self) -> Optional[int]:
        """Return the sample at which the run ends (None: forever)."""
        duration = float(self._values['duration_s'])
        return int(round(duration / self._plant.period_s)) if duration > 0.0 else None

    def _duration_reached(self) -> bool:
        end = self._end_index()
        return end is not None and self._plant.step_index >= end

    def _wait_for_peers(self, executor: SingleThreadedExecutor) -> None:
        wanted = int(self._values['wait_for_subscribers'])
        topics = _wanted_topics(str(self._values['wait_for_topics']))
        next_log_s = time.monotonic() + WAIT_LOG_PERIOD_S
        while rclpy.ok(context=self.context):
            missing = []
            if self._state_pub.get_subscription_count() < wanted:
                missing.append(f'{wanted} subscriptions on {self._state_pub.topic_name}')
            if self._lockstep and wanted > 0 and self._command_sub.get_publisher_count() < 1:
                missing.append(f'a publisher on {self._command_sub.topic_name}')
            missing += [f'{n} subscriptions on {t}' for t, n in topics
                        if self.count_subscribers(t) < n]
            if not missing:
                break
            if time.monotonic() >= next_log_s:
                next_log_s += WAIT_LOG_PERIOD_S
                self.get_logger().info('waiting for ' + ', '.join(missing))
            executor.spin_once(timeout_sec=0.02)
        end_s = time.monotonic() + float(self._values['start_delay_s'])
        while rclpy.ok(context=self.context) and time.monotonic() < end_s:
            executor.spin_once(timeout_sec=0.02)

    def run(self) -> None:
        """Run until ``duration_s`` of simulated time or a shutdown."""
        executor = SingleThreadedExecutor(context=self.context)
        executor.add_node(self)
        try:
            self._wait_for_peers(executor)
            self.get_logger().info('first sample')
            if self._lockstep:
                self._run_lockstep(executor)
            else:
                self._run_realtime(executor)
            if rclpy.ok(context=self.context):      # not after a signal shut the context
                self._publish_diagnostic(self._done_text())
            # Let reliable readers take the last samples (and that report) before the exit.
            end_s = time.monotonic() + 0.5
            while rclpy.ok(context=self.context) and time.monotonic() < end_s:
                executor.spin_once(timeout_sec=0.02)
        finally:
            executor.remove_node(self)
            quiet_logger(self).info(self._done_text())     # also after a signal

    def _done_text(self) -> str:
        return (f'done: {self._plant.step_index} samples, {self._dropped} dropped commands, '
                f'{self._unsolicited} unsolicited, {self._skipped} samples skipped (late), '
                f'{self._stalls} stalls')

    def _run_lockstep(self, executor: SingleThreadedExecutor) -> None:
        while rclpy.ok(context=self.context) and not self._duration_reached():
            self._publish_sample(self._plant.step_index * self._dt_ns)
            stall_at_s = time.monotonic() + float(
                self.get_parameter('lockstep_timeout_s').value)
            stalled = False
            while self._answers < self._published:
                if not rclpy.ok(context=self.context):
                    return
                if not stalled and time.monotonic() > stall_at_s:
                    stalled = True
                    self._stalls += 1
                    self.get_logger().error(f'stalled: no command for sample '
                                            f'{self._plant.step_index}; time holds')
                executor.spin_once(timeout_sec=0.1)
            self._plant.step(self._command)

    def _run_realtime(self, executor: SingleThreadedExecutor) -> None:
        period_s = float(self._values['period_s'])
        start_s = time.monotonic()
        while rclpy.ok(context=self.context):
            now_s = time.monotonic()
            due = int((now_s - start_s) / period_s)
            timeout_s = float(self.get_parameter('command_timeout_s').value)
            if timeout_s > 0.0 and now_s - self._command_time_s > timeout_s:
                self._command = [0.0] * len(self._joints)
            end = self._end_index()
            if end is not None:
                due = min(due, end)     # a late wake-up at the end does not run past it
            if due - self._plant.step_index > 1:
                self._skipped += due - self._plant.step_index - 1
            while self._plant.step_index < due:     # a late wake-up catches up, command held
                self._plant.step(self._command)
            if self._duration_reached():
                return
            self._publish_sample(self.get_clock().now().nanoseconds)
            next_s = start_s + (due + 1) * period_s
            while rclpy.ok(context=self.context):
                wait_s = next_s - time.monotonic()
                if wait_s <= 0.0:
                    break
                executor.spin_once(timeout_sec=wait_s)


def main(args: Optional[List[str]] = None) -> int:
    """Run the node; exit code 0 when the run ends (duration or a signal), 2 on a bad MJCF."""
    return run_node(NODE_NAME, MujocoJointNode, MujocoJointNode.run, args,
                    refusals=(MujocoModelError,))


if __name__ == '__main__':
    sys.exit(main())
