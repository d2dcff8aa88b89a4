"""
rclpy QoS profiles of the package's topics, built from the contract in :mod:`ebac_ros.wire.qos`.

``/clock``: rclpy's ``TimeSource`` subscribes with ``QoSProfile(depth=1,
reliability=BEST_EFFORT)`` (rclpy/time_source.py). A best-effort request matches a reliable
offer, so ``/clock`` is published reliable: the node clocks still follow it, and the recorder,
which requests reliable when every publisher offers reliable (as rosbag2 does), records every
tick of a lockstep run instead of sampling it. A best-effort ``/clock`` (rclcpp's ``ClockQoS``)
would let the recorder drop ticks under load.
"""

from typing import Iterable, Sequence

from ebac_ros.wire import qos as spec
from ebac_ros.wire import topics

from rclpy.duration import Duration
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, LivelinessPolicy,
                       qos_profile_parameter_events, QoSProfile, ReliabilityPolicy)

DATA_DEPTH = spec.DATA_DEPTH


def profile_of(qos: spec.QosSpec) -> QoSProfile:
    """Return the rclpy profile of a :class:`ebac_ros.wire.qos.QosSpec`."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=qos.depth,
        reliability=(ReliabilityPolicy.RELIABLE if qos.reliable
                     else ReliabilityPolicy.BEST_EFFORT),
        durability=(DurabilityPolicy.TRANSIENT_LOCAL if qos.latched
                    else DurabilityPolicy.VOLATILE))


DATA_QOS = profile_of(spec.DATA)
COMMAND_QOS = profile_of(spec.COMMAND)
CONTROL_INPUT_QOS = profile_of(spec.CONTROL_INPUT)
MONITOR_INPUT_QOS = profile_of(spec.MONITOR_INPUT)
MONITOR_NEWEST_QOS = profile_of(spec.MONITOR_NEWEST)
CLOCK_QOS = profile_of(spec.CLOCK)
DIAGNOSTICS_QOS = profile_of(spec.DIAGNOSTICS)
MARKERS_QOS = profile_of(spec.MARKERS)
CONFIG_QOS = profile_of(spec.CONFIG)
LOSSES_QOS = profile_of(spec.LOSSES)
#: /parameter_events as rclpy publishes it.
PARAMETER_EVENTS_QOS = qos_profile_parameter_events

#: The QoS of each topic of the package (wire.qos.TOPIC_QOS, and /parameter_events).
TOPIC_QOS = {**{topic: profile_of(qos) for topic, qos in spec.TOPIC_QOS.items()},
             topics.PARAMETER_EVENTS: PARAMETER_EVENTS_QOS}


def recording_qos(offered: Sequence[QoSProfile], depth: int = DATA_DEPTH) -> QoSProfile:
    """
    Return the subscription QoS that matches every offered profile (as rosbag2 adapts).

    Reliable only when every publisher offers reliable, transient-local only when every one
    offers it; otherwise best effort / volatile, which match any offer. Deadline and liveliness
    stay unset, which every offer satisfies.
    """
    reliable = bool(offered) and all(
        p.reliability == ReliabilityPolicy.RELIABLE for p in offered)
    latched = bool(offered) and all(
        p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in offered)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=(DurabilityPolicy.TRANSIENT_LOCAL if latched
                    else DurabilityPolicy.VOLATILE))


def playback_qos(recorded: Iterable[dict], depth: int = DATA_DEPTH) -> QoSProfile:
    """
    Return the publisher QoS for replaying a topic from its recorded offered profiles.

    ``recorded`` are the parsed ``offered_qos_profiles`` mappings. The first profile's
    reliability and durability are offered when all agree (rosbag2 does the same); otherwise,
    or with none recorded, the package's reliable/volatile data profile. History is
    keep_last ``depth`` (a recorded publisher's history is not visible in the graph).
    """
    items = list(recorded)
    reliability = ReliabilityPolicy.RELIABLE
    durability = DurabilityPolicy.VOLATILE
    if items and all(p.get('reliability') == items[0].get('reliability')
                     and p.get('durability') == items[0].get('durability') for p in items):
        # strings in metadata version 9, the rmw enum values in older bags
        if items[0].get('reliability') in ('best_effort', 2):
            reliability = ReliabilityPolicy.BEST_EFFORT
        if items[0].get('durability') in ('transient_local', 1):
            durability = DurabilityPolicy.TRANSIENT_LOCAL
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=reliability,
                      durability=durability, liveliness=LivelinessPolicy.SYSTEM_DEFAULT,
                      deadline=Duration(), lifespan=Duration())
