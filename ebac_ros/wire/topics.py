"""
The package's topic names and the field names of its records, with no ROS import.

Every node, the recorder's defaults, the analysis, the demo and the tests name a topic through
these constants; the README's topic table lists them.
"""

JOINT_STATES = '/joint_states'
COMMANDS = '/effort_controller/commands'
CLOCK = '/clock'
CONTROLLER_STATE = '/ebac_controller/state'
REFERENCE = '/ebac_controller/reference'
POLES = '/dpm_monitor/poles'
DOMINANT = '/dpm_monitor/dominant'
MARKERS = '/dpm_monitor/markers'
DIAGNOSTICS = '/diagnostics'
PARAMETER_EVENTS = '/parameter_events'
#: What the monitor and the recorder did not take of what was sent to them (wire/losses.py).
MONITOR_LOSSES = '/dpm_monitor/losses'
RECORDER_LOSSES = '/mcap_recorder/losses'
ROSOUT = '/rosout'
#: The topics that stay global under a node namespace, as in ROS; every other topic of the
#: package is named relative to the node's namespace (``joint_states``), so the names above
#: are what they resolve to in the root namespace and ``/arm1/joint_states`` under ``/arm1``.
GLOBAL_TOPICS = frozenset({CLOCK, DIAGNOSTICS, PARAMETER_EVENTS, ROSOUT})


def relative(topic: str) -> str:
    """Return the name a node creates ``topic`` with: ``'/joint_states'`` -> ``'joint_states'``."""
    return topic if topic in GLOBAL_TOPICS else topic.lstrip('/')


def in_namespace(topic: str, namespace: str) -> str:
    """
    Return ``topic`` as it resolves in ``namespace`` (global topics stay as they are).

    ``('/joint_states', '/arm1')`` -> ``'/arm1/joint_states'``; a relative name is taken as
    relative to ``namespace``; ``''`` and ``'/'`` are the root namespace.
    """
    if topic in GLOBAL_TOPICS:
        return topic
    ns = '/' + namespace.strip('/') if namespace.strip('/') else ''
    return f'{ns}/{topic.lstrip("/")}'


MOTOR_JOINT = 'motor_joint'
LINK_JOINT = 'link_joint'
#: The joints of ``/joint_states`` (one simulated joint).
JOINT_NAMES = (MOTOR_JOINT, LINK_JOINT)
#: One E-BAC evaluation: error (6), gains (8), feedback u (10), command v (11), r, y (7).
STATE_NAMES = ('e', 'k_p', 'k_v', 'u', 'v', 'r', 'y')
#: The ``~/state`` record: the evaluation and the x3, x4 it used.
STATE_RECORD_NAMES = STATE_NAMES + ('x3', 'x4')
#: The loop's own timing, per cycle, after the evaluation in the controller's ``~/state``
#: (ros2_control's controller statistics): the age of the joint state the command answers
#: (node clock - its stamp), the evaluation's execution time, the period actually kept
#: (periodicity: wall time since the previous cycle) and the joint states not answered so far:
#: a newer one was there (read-update-write answers the newest only), or it was older than
#: max_state_age_s (those are also counted apart on /diagnostics as too_old_states).
STATE_STATS_NAMES = ('state_age_s', 'execution_time_s', 'periodicity_s', 'dropped_states')
#: Every name of the controller's ``~/state`` record, in order.
STATE_FULL_NAMES = STATE_RECORD_NAMES + STATE_STATS_NAMES
#: The ``~/dominant`` record of the monitor.
DOMINANT_NAMES = ('zeta', 'wn_rad_s', 'bandwidth_rad_s', 'bandwidth_3db_rad_s', 'margin_rad_s')
#: After those, the sampled loop that runs (core/sampled.py): its spectral radius at the delay
#: measured, that delay, the delay margin of the frozen loop at this point and the step's delay
#: margin (core/step_margin.py), in samples of the loop's period.
DOMINANT_SAMPLED_NAMES = ('sampled_radius', 'delay_samples', 'delay_margin_samples',
                          'step_margin_samples')
SAMPLED_POLES = '/dpm_monitor/sampled_poles'
