"""A caller of the flight recorder's ~/snapshot service, driven line by line on stdin.

``python -m monet_ros.nodes.snapshot_caller SERVICE TIMEOUT_S``: each line on stdin ('wait':
find the service; 'call': find it and call it, std_srvs/Trigger) gets one JSON line on stdout,
{'t_ns', 'reply_ns', 'service', 'success', 'message'}. The bench imports no ROS (bench/stack.py,
the flight recorder's cost in docs/performance.md), so it asks for snapshots through this
process, as it talks to the nodes through theirs.
"""
import json
import sys
import time


def main(argv=None):
    """Answer stdin's lines until it closes; return the exit status."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions
    from std_srvs.srv import Trigger

    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 2:
        print('usage: python -m monet_ros.nodes.snapshot_caller SERVICE TIMEOUT_S',
              file=sys.stderr)
        return 2
    service, timeout = argv[0], float(argv[1])
    context = rclpy.Context()
    rclpy.init(args=[], context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node('monet_ros_snapshot_caller', context=context)
    client = node.create_client(Trigger, service)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        for line in sys.stdin:
            t0 = time.monotonic_ns()
            found, reply = client.wait_for_service(timeout_sec=timeout), None
            if found and line.strip() == 'call':
                future = client.call_async(Trigger.Request())
                executor.spin_until_future_complete(future, timeout_sec=timeout)
                reply = future.result()
            print(json.dumps({'t_ns': t0, 'reply_ns': time.monotonic_ns() - t0,
                              'service': found,
                              'success': None if reply is None else bool(reply.success),
                              'message': '' if reply is None else reply.message}), flush=True)
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    return 0


if __name__ == '__main__':
    sys.exit(main())
