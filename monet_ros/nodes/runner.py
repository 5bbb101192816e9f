"""The one way every node process starts and stops (ros2/demos style main()).

The executor is chosen by the environment variable ``MONET_ROS_EXECUTOR`` (``EXECUTORS``):
``events`` (the default) is rclpy.experimental.EventsExecutor (Jazzy), which waits in C++
instead of rebuilding a wait set in Python for every callback; ``single`` is rclpy's
SingleThreadedExecutor. monet-ros bench's stack section measured the events executor 1.25x
faster from camera to serial port, at half the bridge's CPU (docs/performance.md). An rclpy
without it falls back to ``single`` with a warning, unless ``events`` was asked for by name.
"""
import contextlib
import os
import re
import signal
import sys
import threading

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future

from monet_ros import stackdump

# How often the spin loop looks whether SIGINT or SIGTERM asked it to stop, s.
STOP_POLL_S = 0.1
# A node still not stopped this long after the request prints its threads' stacks and exits
# with status 1 (stackdump.exit_if_stuck), rather than linger when no supervisor is left to
# kill it. Longer than up's default --sigterm-timeout (10 s), so under up the supervisor asks
# first; a node with a longer orderly stop (the flight recorder writing its snapshots) sets
# its own ``stop_grace_s``.
STOP_GRACE_S = 15.0
EXECUTOR_ENV = 'MONET_ROS_EXECUTOR'
EXECUTORS = ('single', 'events')
DEFAULT_EXECUTOR = 'events'


def executor_name(env=None):
    """Return (executor, whether named) from ``MONET_ROS_EXECUTOR`` (unset: DEFAULT_EXECUTOR).

    Anything but one of EXECUTORS is a ValueError in one line.
    """
    name = (os.environ if env is None else env).get(EXECUTOR_ENV, '').strip().lower()
    if not name:
        return DEFAULT_EXECUTOR, False
    if name not in EXECUTORS:
        raise ValueError(f'{EXECUTOR_ENV}={name!r}: choose one of {", ".join(EXECUTORS)}')
    return name, True


def make_executor(name, named=True):
    """Return (a new executor of kind ``name`` on the default context, the kind it is).

    Without rclpy.experimental.EventsExecutor, ``events`` is a RuntimeError when it was
    ``named``, else the SingleThreadedExecutor with a warning on stderr.
    """
    if name == 'events':
        try:
            from rclpy.experimental import EventsExecutor
        except ImportError:
            if named:
                raise RuntimeError(f'{EXECUTOR_ENV}=events: this rclpy has no '
                                   'rclpy.experimental.EventsExecutor') from None
            print(f'[WARN] this rclpy has no rclpy.experimental.EventsExecutor: running the '
                  f'SingleThreadedExecutor ({EXECUTOR_ENV}=single)', file=sys.stderr,
                  flush=True)
        else:
            return EventsExecutor(), 'events'
    from rclpy.executors import SingleThreadedExecutor
    return SingleThreadedExecutor(), 'single'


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


def _spin_for(executor, kind, period_s):
    """Run callbacks for about ``period_s``; return to let the caller look at its stop flag."""
    if kind == 'events':
        # EventsExecutor.spin_once returns after one callback (the next waits up to period_s
        # again); waiting on a future that never completes runs every callback of the period.
        executor.spin_until_future_complete(Future(), timeout_sec=period_s)
    else:
        executor.spin_once(timeout_sec=period_s)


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
    # KeyboardInterrupt, for a node stuck in a callback. A signal inside a start-up step the
    # node marks ``interruptible`` (a model loading, backend auto timing its exports) ends the
    # start-up at once (test_runner.py).
    stop = _STATE['stop'] = threading.Event()
    _STATE['grace_s'] = STOP_GRACE_S
    building = []
    # `up` asks a node that ignored SIGTERM where it is stuck before it kills it.
    stackdump.enable()

    def request_stop(signum, frame):
        if stop.is_set() or _STATE['cut']:
            stop.set()
            raise KeyboardInterrupt
        stop.set()
        stackdump.exit_if_stuck(_STATE['grace_s'])

    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, request_stop)
    try:
        kind, named = executor_name()
    except ValueError as exc:
        print(f'[FATAL] {_node_name(node_factory)}: cannot start: {exc}', file=sys.stderr,
              flush=True)
        return 1
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except _rclpy.RCLError as exc:
        # A missing or unparsable --params-file, a malformed -p: one line, not a traceback.
        print(f'[FATAL] {_node_name(node_factory)}: cannot start: {rcl_message(exc)}',
              file=sys.stderr, flush=True)
        return 1
    try:
        executor, kind = make_executor(kind, named)
    except RuntimeError as exc:
        print(f'[FATAL] {_node_name(node_factory)}: cannot start: {exc}', file=sys.stderr,
              flush=True)
        rclpy.try_shutdown()
        return 1
    node = None
    try:
        if stop.is_set():   # asked to stop before the node was begun
            raise KeyboardInterrupt
        building.append(True)
        node = node_factory()
        building.clear()
        _STATE['grace_s'] = float(getattr(node, 'stop_grace_s', STOP_GRACE_S))
        executor.add_node(node)
        while not stop.is_set() and rclpy.ok():
            try:
                _spin_for(executor, kind, STOP_POLL_S)
            except _rclpy.RCLError:
                # A node that ends itself (replay at the end of its bag) shuts the context
                # down from its own thread; the EventsExecutor may still run a timer queued
                # before that, whose publish then fails. Only then is it a normal end.
                if rclpy.ok():
                    raise
                break
        # Asked to stop: a node with last things to send (the serial bridge's DISARM) keeps
        # its callbacks running until it is done, before it is destroyed.
        finish = getattr(node, 'finish', None)
        if finish is not None and rclpy.ok():
            finish(executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        if building and node is None:   # a built node is destroyed below, as any other
            _abandon_startup(node_factory)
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


# The stop request of the running spin_node, and how many interruptible steps are open.
_STATE = {'stop': None, 'cut': 0, 'grace_s': STOP_GRACE_S}


@contextlib.contextmanager
def interruptible():
    """Mark a start-up step that a stop request may cut short.

    SIGINT or SIGTERM inside it (or before it) raises KeyboardInterrupt at once, and the node
    process ends. For a long step that holds nothing to undo (a model loading, backend auto
    timing its exports on a starved machine): a supervisor SIGKILLed while the monet node loaded
    would otherwise leave it running for as long as its start-up takes. A step that announces
    or opens something (the sim's port file) stays outside, so the node's destroy_node undoes
    it.
    """
    stop = _STATE['stop']
    if stop is not None and stop.is_set():
        raise KeyboardInterrupt
    _STATE['cut'] += 1
    try:
        yield
    finally:
        _STATE['cut'] -= 1


def _abandon_startup(node_factory):
    """Say that a stop came during start-up; end the process if the half-built node left threads.

    A node interrupted inside its constructor may have started a non-daemon thread (a serial
    link, a writer) that nothing will stop, and the interpreter would wait for it at exit.
    """
    print(f'[INFO] {_node_name(node_factory)}: stopped while starting', file=sys.stderr,
          flush=True)
    left = [t for t in threading.enumerate()
            if t is not threading.main_thread() and not t.daemon and t.is_alive()]
    if left:
        rclpy.try_shutdown()
        sys.stdout.flush()
        os._exit(0)


class StartupError(RuntimeError):
    """A node cannot start (missing or unreadable file, invalid parameter); one line says why."""
