"""The one way every node process starts and stops (ros2/demos style main())."""
import sys

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException


def spin_node(node_factory, args=None):
    """Init rclpy, build the node, spin until Ctrl-C or shutdown, then clean up.

    A start-up error (bad parameter, missing model file) is printed as one clear line and the
    process exits with status 1 instead of a traceback.
    """
    rclpy.init(args=args)
    node = None
    try:
        node = node_factory()
        rclpy.spin(node)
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
