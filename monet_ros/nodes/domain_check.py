"""Look for a stack already running on this ROS domain: ``monet-ros up`` asks before it starts.

``python -m monet_ros.nodes.domain_check --namespace NS --nodes a,b --topics t1,t2 --wait S``
joins the domain of its environment (ROS_DOMAIN_ID, ROS_AUTOMATIC_DISCOVERY_RANGE) as a node
that publishes and subscribes nothing, and for up to S seconds of DDS discovery looks for nodes
of those names in namespace NS and for publishers of those topics there (relative names,
resolved in NS). What it finds is printed as one JSON line, ``{"nodes": [...], "publishers":
[...]}``, as soon as it finds anything (exit status 3); nothing found in S seconds is status 0,
a domain it cannot join status 1 (one line on stderr). monet_ros/bringup/domain.py runs it, as
a process of its own, so that ``up`` itself stays free of ROS.
"""
import argparse
import json
import sys
import time

FOUND, NOTHING, FAILED = 3, 0, 1
# The check's own node: a name no node of the stack has, so it never finds itself.
CHECK_NODE = 'monet_ros_up_domain_check'


def _names(text):
    return [s.strip() for s in text.split(',') if s.strip()]


def full_name(namespace, name):
    """``name`` in ``namespace`` ('/' is the root): '/car1' + 'monet/command' is absolute."""
    return '/' + '/'.join(part for part in (namespace.strip('/'), name.strip('/')) if part)


def look(node, namespace, nodes, topics):
    """Return what of the stack ``node`` sees now: (['/ns/name', ...], ['/ns/topic', ...])."""
    namespace = full_name(namespace, '')
    seen = sorted({full_name(ns, name) for name, ns in node.get_node_names_and_namespaces()
                   if name in nodes and full_name(ns, '') == namespace})
    published = [topic for topic in (full_name(namespace, t) for t in topics)
                 if node.count_publishers(topic) > 0]
    return seen, published


def join_domain(node_name):
    """Return (context, node) of a node of its own context on this domain, or (context, None).

    Any rcl failure is one stderr line (``cannot join the ROS domain: ...``) and no node; the
    helper processes of ``up`` (this one, nodes/stack_summary.py) then exit FAILED.
    """
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    context = rclpy.Context()
    try:
        rclpy.init(args=[], context=context, signal_handler_options=SignalHandlerOptions.NO)
        return context, rclpy.create_node(node_name, context=context)
    except Exception as exc:  # noqa: BLE001 - any rcl failure: the caller reports it
        print(f'cannot join the ROS domain: {" ".join(str(exc).split())}', file=sys.stderr)
        rclpy.try_shutdown(context=context)
        return context, None


def main(argv=None):
    """Run the check; return its exit status (FOUND, NOTHING or FAILED)."""
    parser = argparse.ArgumentParser(prog='python -m monet_ros.nodes.domain_check',
                                     description=__doc__.splitlines()[0])
    parser.add_argument('--namespace', default='/')
    parser.add_argument('--nodes', default='', help='node names, comma separated')
    parser.add_argument('--topics', default='', help='topic names, comma separated')
    parser.add_argument('--wait', type=float, default=2.0, help='seconds of discovery')
    parser.add_argument('--poll', type=float, default=0.05)
    args = parser.parse_args(argv)
    import rclpy
    nodes, topics = set(_names(args.nodes)), _names(args.topics)
    context, node = join_domain(CHECK_NODE)
    if node is None:
        return FAILED  # the caller says the domain went unchecked
    try:
        deadline = time.monotonic() + args.wait
        while True:
            seen, published = look(node, args.namespace, nodes, topics)
            if seen or published:
                print(json.dumps({'nodes': seen, 'publishers': published}), flush=True)
                return FOUND
            if time.monotonic() >= deadline:
                return NOTHING
            time.sleep(args.poll)
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)


if __name__ == '__main__':
    sys.exit(main())
