"""Listen to the stack's /diagnostics while ``monet-ros up`` runs; tell ``up`` what each node said.

``python -m monet_ros.nodes.stack_summary --namespace NS --nodes a,b,c`` joins the domain of
its environment as a node that publishes nothing, subscribes /diagnostics (absolute in every
namespace, nodes/diagnostics.py) and keeps, per node of those names in namespace NS (a status's
``hardware_id`` is the node's full name), its newest status (level, message, key/values), how
many statuses it sent and whether any of them was below ERROR. On SIGTERM or SIGINT it prints
all of that as one JSON line on stdout and exits 0; a domain it cannot join is one line on
stderr and status 1. monet_ros/bringup/summary.py starts it beside the nodes, as a process of
its own (``up`` itself stays free of ROS), stops it after them and prints the summary from its
line (``bringup.summary.node_summary``).
"""
import argparse
import json
import signal
import sys
import threading

from monet_ros import topics
from monet_ros.nodes.domain_check import full_name, join_domain

FAILED = 1
# The listener's node name: no node of the stack has it (``up``'s domain check looks for those).
LISTENER_NODE = 'monet_ros_up_summary'
ERROR_LEVEL = 2          # diagnostic_msgs/DiagnosticStatus.ERROR


class Statuses:
    """The newest status of each watched node, and whether it ever was below ERROR."""

    def __init__(self, namespace, nodes):
        self._wanted = {full_name(namespace, name): name for name in nodes}
        self._lock = threading.Lock()
        self.nodes = {}

    def add(self, status):
        """Take one diagnostic_msgs/DiagnosticStatus (others' nodes are ignored)."""
        name = self._wanted.get(status.hardware_id)
        if name is None or status.name != name:
            return
        level = int.from_bytes(status.level, 'little') if isinstance(status.level, bytes) \
            else int(status.level)
        with self._lock:
            node = self.nodes.setdefault(name, {'statuses': 0, 'ever_below_error': False})
            node['statuses'] += 1
            node['ever_below_error'] = node['ever_below_error'] or level < ERROR_LEVEL
            node.update(level=level, message=status.message,
                        values={kv.key: kv.value for kv in status.values})

    def snapshot(self):
        """Everything kept so far, as plain data."""
        with self._lock:
            return json.loads(json.dumps(self.nodes))


def main(argv=None):
    """Listen until SIGTERM or SIGINT, then print the JSON line; return the exit status."""
    parser = argparse.ArgumentParser(prog='python -m monet_ros.nodes.stack_summary',
                                     description=__doc__.splitlines()[0])
    parser.add_argument('--namespace', default='/')
    parser.add_argument('--nodes', default='', help='node names, comma separated')
    args = parser.parse_args(argv)
    stop = threading.Event()
    for signum in (signal.SIGTERM, signal.SIGINT):
        signal.signal(signum, lambda *_: stop.set())
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from diagnostic_msgs.msg import DiagnosticArray

    from monet_ros.nodes import qos
    statuses = Statuses(args.namespace, [s.strip() for s in args.nodes.split(',') if s.strip()])
    context, node = join_domain(LISTENER_NODE)
    if node is None:
        return FAILED  # up says the summary is missing

    def on_array(msg):
        for status in msg.status:
            statuses.add(status)
    node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, on_array, qos.DIAGNOSTICS)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.1)
        # What is already delivered still counts: the nodes' last statuses.
        for _ in range(20):
            executor.spin_once(timeout_sec=0.0)
    finally:
        print(json.dumps(statuses.snapshot()), flush=True)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    return 0


if __name__ == '__main__':
    sys.exit(main())
