"""
The parameter tables of the nodes outside the preset: the recorder and the MuJoCo joint.

``ParamSpec`` (re-exported by :mod:`ebac_ros.preset`, whose :data:`~ebac_ros.preset.PARAMETERS`
holds the loop's nodes) lives here so that ``mujoco_joint``, the independent oracle, declares its
parameters without importing ``ebac_ros.core``; the launch's params check
(:func:`ebac_ros.preset.check_params_files`) checks these nodes' blocks by the same tables the
nodes declare from. No ROS, numpy or core import here (``ebac_ros.wire`` is ROS-free).
"""

from dataclasses import dataclass
from typing import Any, Callable, Dict, Optional, Sequence

from ebac_ros.wire import qos as wire_qos, topics


@dataclass(frozen=True)
class ParamSpec:
    """A ROS parameter of one node: default, description, range and whether it is read-only."""

    default: Any
    description: str
    min_value: Optional[float] = None
    max_value: Optional[float] = None
    read_only: bool = False
    choices: Sequence[str] = ()
    #: A further check of a value: why it is refused, or None.
    check: Optional[Callable[[Any], Optional[str]]] = None


#: mujoco_joint's parameters (nodes/mujoco_joint.py).
MUJOCO_JOINT: Dict[str, ParamSpec] = {
    'mjcf_file': ParamSpec('', "MJCF file of the plant ('' = the physical preset's "
                           'config/mujoco/flexible_joint.xml)', read_only=True),
    'period_s': ParamSpec(0.001, 'Sample period (s): a whole number of the MJCF timestep',
                          1e-5, 1.0, read_only=True),
    'clock_mode': ParamSpec('realtime', '"realtime": deadline loop, wall-clock stamps; '
                            '"lockstep": publish /clock, one sample per command',
                            read_only=True, choices=('realtime', 'lockstep')),
    'joints': ParamSpec(['motor_joint'], 'Joints commanded, in command order (data[i] -> '
                        'joints[i])', read_only=True),
    'link_joint': ParamSpec('link_joint', "The link's hinge, for the model description (the "
                            'motor is joints[0])', read_only=True),
    'world_angles': ParamSpec(True, 'Publish hinge angles from the world (theta_L), not '
                              'relative to the parent body', read_only=True),
    'publish_model': ParamSpec(True, 'Describe the MJCF as eq. (12) on ~/config (plant.*, '
                               'drive.*)', read_only=True),
    'duration_s': ParamSpec(0.0, 'Stop after this much simulated time (s); 0 = run forever',
                            0.0, 1e7, read_only=True),
    'wait_for_subscribers': ParamSpec(1, 'Before the first sample wait for this many '
                                      'subscriptions on joint_states (and, in lockstep, a '
                                      'command publisher)', read_only=True),
    'wait_for_topics': ParamSpec('', 'Also wait for subscriptions on these topics: '
                                 'TOPIC[:COUNT],...', read_only=True),
    'start_delay_s': ParamSpec(0.0, 'Wall time to wait before the first sample (s)', 0.0, 60.0,
                               read_only=True),
    'command_timeout_s': ParamSpec(0.0, 'Real time: a command older than this becomes 0 (s); '
                                   '0 = hold the last command forever (ros2_control)', 0.0,
                                   10.0),
    'clock_period_s': ParamSpec(0.01, 'Lockstep: /clock every this much sim time (s)', 0.0,
                                10.0),
    'lockstep_timeout_s': ParamSpec(0.5, 'Lockstep: log a stall after this much wall time '
                                    "without the sample's command (s); time holds", 1e-3, 60.0),
}

#: The package's topics (the contract table, wire.qos.TOPIC_QOS, and /parameter_events),
#: relative to the recorder's namespace (or to each of its ``namespaces``); /diagnostics,
#: /clock and /parameter_events stay global.
RECORDED_TOPICS = [topics.relative(topic)
                   for topic in (*wire_qos.TOPIC_QOS, topics.PARAMETER_EVENTS)]

#: mcap_recorder's parameters (nodes/mcap_recorder.py); ``cpus`` is checked by the node as a
#: CPU list.
MCAP_RECORDER: Dict[str, ParamSpec] = {
    'topics': ParamSpec(RECORDED_TOPICS, 'topics to record (subscribed when they appear in '
                        'the graph)', read_only=True),
    'namespaces': ParamSpec([''], 'relative topics are recorded in each of these namespaces '
                            "([''] = the recorder's own), e.g. [/arm1, /arm2]: one bag of "
                            'several arms', read_only=True),
    'output_dir': ParamSpec('bags', 'directory of the timestamped bag when path is empty',
                            read_only=True),
    'prefix': ParamSpec('ebac', 'bag name prefix: <output_dir>/<prefix>_YYYYmmdd_HHMMSS.mcap',
                        read_only=True),
    'path': ParamSpec('', "explicit bag path ('' = timestamped name in output_dir)",
                      read_only=True),
    'compression': ParamSpec('zstd', 'chunk compression: zstd, lz4 or none', read_only=True,
                             choices=('zstd', 'lz4', 'none')),
    'chunk_size_bytes': ParamSpec(1024 * 1024, 'a chunk is written when its uncompressed size '
                                  'exceeds this', 1, 2 ** 31 - 1, read_only=True),
    'rosbag2_directory': ParamSpec(False, 'write a rosbag2 directory (<name>/<name>_0.mcap + '
                                   'metadata.yaml)', read_only=True),
    'discovery_period_s': ParamSpec(0.5, 'period of the graph look-up for new topics', 0.01,
                                    60.0),
    'end_with_run': ParamSpec(False, 'close the bag and end once the loop (joint_states) and '
                              'the monitor (~/poles, ~/dominant) have left the graph and their '
                              'last messages are written: a session with a duration sets it',
                              read_only=True),
    'flush_period_s': ParamSpec(1.0, 'close the open chunk at least this often (0 = only by '
                                'size); bounds what a SIGKILL loses', 0.0, 3600.0),
    'cpus': ParamSpec('', 'CPUs this process runs on, as taskset -c takes them (0,2 or 1-3; '
                      "'' = any): the session's loop_cpu keeps the loop's CPU free of the "
                      'recorder', read_only=True),
}

#: The tables of the nodes outside :data:`ebac_ros.preset.PARAMETERS`, by node name.
OTHER_PARAMETERS: Dict[str, Dict[str, ParamSpec]] = {
    'mcap_recorder': MCAP_RECORDER, 'mujoco_joint': MUJOCO_JOINT}
