"""The ``realtime_priority`` parameter of the control path's nodes (monet, serial_bridge).

One description and one default for both, and one way to take it: after the node's threads
are started, every thread of the process goes on SCHED_FIFO (``monet_ros/realtime.py``). The
result is logged once (INFO when taken, WARN when the system refuses it) and kept on
/diagnostics as ``realtime``; a refusal is not a fault (the status level stays) and the node
runs on either way. ``monet-ros up robot`` asks for ``realtime.ROBOT_PRIORITY``
(bringup/stack.py MODE_PARAMS). docs/performance.md "Real-time priority for the control path"
has the measurement behind it.
"""
from dataclasses import field

from monet_ros import realtime
from monet_ros.nodes.params import param


def realtime_priority_field():
    """Return the dataclass field of ``realtime_priority`` (default 0: off)."""
    return field(default=0, metadata=param(
        'SCHED_FIFO priority of every thread of this node (0: off, the normal scheduler). '
        'Needs CAP_SYS_NICE or an rtprio limit; refused, the node runs on with a WARN '
        f'(up robot sets {realtime.ROBOT_PRIORITY})', range=(0, realtime.MAX_PRIORITY)))


def take_realtime_priority(node, diag, priority):
    """Put ``node``'s process on SCHED_FIFO ``priority``; log and record it; return the result."""
    result = realtime.set_fifo(priority)
    diag.set('realtime', result.describe())
    if result.refused:
        node.get_logger().warning(f'realtime_priority {priority}: {result.refused}; running '
                                  'on the normal scheduler')
    elif result.applied:
        node.get_logger().info(f'real-time priority: {result.describe()}')
    return result
