"""The one way every node process starts and stops (ros2/demos style main())."""
import re
import signal
import sys
import threading

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.signals import SignalHandlerOptions

# How often the spin loop looks whether SIGINT or SIGTERM asked it to stop, s.
STOP_POLL_S = 0.1
# rcl appends the C source location of each error (", at /project/src/parser.c:271").
_C_LOCATION = re.compile(r',? at [^,]*\.c(pp)?:\d+')


def _node_name(node_factory):
    """Return the node's name for a start-up message: its module's NODE_NAME or module name."""
    module = sys.modules.get(getattr(node_factory, '__module__', ''), None)
    name = getattr(module, 'NODE_NAME', None)
    if name:
        return name
    spec = getattr(module, '__spec__', None)
    return (spec.name if spec is not None else getattr(module, '__name__', 'node')).rsplit(
        '.', 1)[-1]


def rcl_message(exc):
    """Return an rcl error without its C source locations, on one line."""
    text = _C_LOCATION.sub('', str(exc))
    text = text.replace('failed to initialize rcl: ', '')
    return ' '.join(text.split())


def spin_node(node_factory, args=None):
    """Init rclpy, build the node, spin until Ctrl-C or shutdown, then clean up.

    A start-up error (bad parameter, missing model file) is printed as one clear line and the
    process exits with status 1 instead of a traceback.
    """
    # rclpy's own handlers shut the context down the moment SIGINT arrives, while the node's
    # threads (the sim's physics, the monet worker) still publish: each then dies with a
    # traceback. A KeyboardInterrupt raised at an arbitrary point is no better (it can cut a
    # serial write in half). Here SIGINT and SIGTERM only ask the spin loop to stop; the node
    # then stops its threads (destroy_node) before the context goes. A second signal raises
    # KeyboardInterrupt, for a node stuck in a callback.
    stop = threading.Event()

    def request_stop(signum, frame):
        if stop.is_set():
            raise KeyboardInterrupt
        stop.set()

    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, request_stop)
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except _rclpy.RCLError as exc:
        # A missing or unparsable --params-file, a malformed -p: one line, not a traceback.
        print(f'[FATAL] {_node_name(node_factory)}: cannot start: {rcl_message(exc)}',
              file=sys.stderr, flush=True)
        return 1
    node = None
    try:
        node = node_factory()
        executor = rclpy.get_global_executor()
        executor.add_node(node)
        while not stop.is_set() and rclpy.ok():
            executor.spin_once(timeout_sec=STOP_POLL_S)
        # Asked to stop: a node with last things to send (the serial bridge's DISARM) keeps
        # its callbacks running until it is done, before it is destroyed.
        finish = getattr(node, 'finish', None)
        if finish is not None and rclpy.ok():
            finish(executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except StartupError as exc:
        print(f'[FATAL] {exc}', file=sys.stderr, flush=True)
        return 1
    except ParameterException as exc:
        # An out-of-range or wrongly typed parameter: one line, not a traceback.
        print(f'[FATAL] invalid parameter: {exc}', file=sys.stderr, flush=True)
        return 1
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


class StartupError(RuntimeError):
    """A node cannot start (missing or unreadable file, invalid parameter); one line says why."""
