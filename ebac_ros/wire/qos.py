"""
The QoS contract of the package's topics as plain data, with no ROS import.

Every data topic is reliable, volatile, keep_last 1000: a subscriber that falls behind for up to
a second of 1 kHz samples loses nothing, and a reliable offer matches both reliable and
best-effort requests. The nodes turn a :class:`QosSpec` into an rclpy profile
(:mod:`ebac_ros.nodes.qos`); synthetic bags write it as a recorded offer.
"""

from dataclasses import dataclass
from typing import Any, Dict

from ebac_ros.wire import topics
from ebac_ros.wire.config import CONFIG_DEPTH

DATA_DEPTH = 1000


@dataclass(frozen=True)
class QosSpec:
    """Keep-last ``depth``; reliable or best effort; transient-local (latched) or volatile."""

    depth: int
    reliable: bool = True
    latched: bool = False

    def offered_profile(self) -> Dict[str, Any]:
        """Return the offer as rosbag2 records it (``qos_profiles_yaml`` input; no deadline)."""
        return {'history': 'keep_last', 'depth': self.depth,
                'reliability': 'reliable' if self.reliable else 'best_effort',
                'durability': 'transient_local' if self.latched else 'volatile',
                'deadline': 0, 'lifespan': 0, 'liveliness': 'automatic',
                'liveliness_lease_duration': 0, 'avoid_ros_namespace_conventions': False}


#: Samples and derived records: /joint_states, /ebac_controller/state, /dpm_monitor/*.
DATA = QosSpec(DATA_DEPTH)
#: Commands and set-points: /effort_controller/commands, /ebac_controller/reference.
COMMAND = QosSpec(DATA_DEPTH)
#: The controller's input, /joint_states as the controller subscribes it: read newest first
#: (ros2_control's read-update-write: each cycle takes everything queued, answers the newest and
#: counts the rest as dropped), so the queue is never worked through; it is deep only so that
#: the dropped count stays exact through a stall of up to a second.
CONTROL_INPUT = QosSpec(DATA_DEPTH)
#: The monitor's batched input (/ebac_controller/state): ten seconds of 1 kHz records, so a
#: monitor whose main thread runs at idle priority loses nothing while the loop has the CPU.
MONITOR_INPUT = QosSpec(10 * DATA_DEPTH)
#: The monitor's input with ``input_policy: newest``: only the newest record matters, and a
#: best-effort reader costs the loop's writer no acknowledgements.
MONITOR_NEWEST = QosSpec(1, reliable=False)
#: Simulated time (lockstep); reliable, which rclpy's best-effort TimeSource request matches.
CLOCK = QosSpec(DATA_DEPTH)
#: Health on /diagnostics (low rate; diagnostic_aggregator subscribes reliable/volatile).
DIAGNOSTICS = QosSpec(10)
#: RViz markers: only the latest matters.
MARKERS = QosSpec(10)
#: Each node's ``~/config`` record: latched like /robot_description.
CONFIG = QosSpec(CONFIG_DEPTH, latched=True)

#: Each reader's ``~/losses`` counts (wire/losses.py): latched, the newest few are enough (each
#: record holds the totals so far).
LOSSES = QosSpec(10, latched=True)
#: The QoS of each topic of the package (the README's topic table); /parameter_events is
#: rclpy's own profile (nodes/qos.py).
TOPIC_QOS = {
    topics.JOINT_STATES: DATA,
    topics.COMMANDS: COMMAND,
    topics.CLOCK: CLOCK,
    topics.CONTROLLER_STATE: DATA,
    topics.REFERENCE: COMMAND,
    topics.POLES: DATA,
    topics.DOMINANT: DATA,
    topics.MARKERS: MARKERS,
    topics.DIAGNOSTICS: DIAGNOSTICS,
    '/joint_sim/config': CONFIG,
    '/ebac_controller/config': CONFIG,
    '/dpm_monitor/config': CONFIG,
    # The MuJoCo plant's model description: recorded by default, so its bag describes itself.
    '/mujoco_joint/config': CONFIG,
    topics.MONITOR_LOSSES: LOSSES,
    topics.RECORDER_LOSSES: LOSSES,
}
