"""The stack's QoS profiles, named once (README, "Nodes and topics") and passed in by name."""
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, qos_profile_sensor_data, QoSProfile,
                       ReliabilityPolicy)

from monet_ros import topics

# Camera, scan, pose, maps: best effort, keep last 5 (a late frame is worth less than a new one).
SENSOR = qos_profile_sensor_data

# Commands: reliable, depth 1 (only the newest command matters; never queue stale ones).
COMMAND = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE, history=HistoryPolicy.KEEP_LAST)

# Latched configuration (route goal, class names): late joiners get the last value.
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL, history=HistoryPolicy.KEEP_LAST)

# Model outputs and decisions: reliable, a short queue so a slow subscriber sees recent history.
DECISION = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE, history=HistoryPolicy.KEEP_LAST)

# /diagnostics, as diagnostic_updater publishes it.
DIAGNOSTICS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE, history=HistoryPolicy.KEEP_LAST)

# tf2_ros's TransformBroadcaster profile (DynamicBroadcasterQoS), so RViz, Foxglove and tf2
# listeners match /tf; its StaticTransformBroadcaster profile is LATCHED (depth 1) for /tf_static.
TF = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                durability=DurabilityPolicy.VOLATILE, history=HistoryPolicy.KEEP_LAST)
TF_STATIC = LATCHED

# The profile of each QoS kind monet_ros/topics.py gives a topic (topics.QOS).
PROFILES = {'sensor': SENSOR, 'command': COMMAND, 'latched': LATCHED, 'decision': DECISION,
            'diagnostics': DIAGNOSTICS, 'tf': TF, 'tf_static': TF_STATIC}


def of(topic):
    """Return the QoS profile of stack topic ``topic`` (a name of monet_ros/topics.py)."""
    return PROFILES[topics.QOS[topic]]


def matching_profile(*, reliable, latched, depth):
    """Keep-last profile for subscribing to (or republishing) publishers with known QoS.

    ``reliable``/``latched``: whether every publisher offers reliable delivery / transient
    local durability (rosbag2's rule: only then may a subscriber ask for it).
    """
    return QoSProfile(
        depth=depth, history=HistoryPolicy.KEEP_LAST,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)
