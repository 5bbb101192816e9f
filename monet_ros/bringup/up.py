"""``monet-ros up``: start the stack's nodes, one process each, and stop them all together.

Each node runs as ``python -m monet_ros.nodes.<name> --ros-args --params-file config/<name>.yaml``
(plus the ``--overlay`` files, a later one winning, and ``--param node.key=value`` overrides).
The supervisor prefixes every output line with the node's name, stops all nodes on Ctrl-C, and
when one node exits it says which and why (exit code, signal, its last lines) and stops the
rest.

Parameter names (``--param`` and the overlay) are checked against config/<node>.yaml before
anything starts, and each mode sets what keeps it safe (``MODE_PARAMS``, ``LOCKED``): ``up sim``
wires the bridge to the simulator's virtual Arduino and to pseudo-terminals only, ``up robot``
opens only the configured port, ``up replay`` runs no bridge at all.
DDS stays on loopback unless the caller chose otherwise, on a domain id printed at start.

``--namespace car1`` starts every node in namespace /car1 (``--ros-args -r __ns:=/car1``): the
nodes' topic names are relative, so the stack's topics become /car1/camera/image_raw, ...,
and two cars share one network; /tf, /tf_static, /clock and /diagnostics stay absolute. A
params file section names a node by its full name, so the config files and the overlay are
passed as copies whose sections are under the namespace (``namespaced_params_file``).

The car's nodes (pose, topology_map) read only map files. ``up sim`` exports the world the sim
node runs (its world, seed, obstacle_count; no random boxes when it runs scenarios, which place
their own) as a nav2 map_server map and a nav2_route graph, and starts pose at the sim's spawn
(``sim_map_params``); ``up replay`` does the same for a ``monet-ros collect`` bag, whose
collect.yaml names its world. The files go into ``--map-dir`` (kept), else into a temporary
folder that ``up`` removes when it ends.

``--hybrid`` (sim and robot; docs/hybrid.md) inserts the conventional ``controller`` and the
``arbiter`` before the serial bridge and remaps the bridge's input alone,
``-r monet/command:=hybrid/command``: every other node keeps its topics (monet still publishes
monet/command, which the arbiter reads), and the bridge's override, arming and stale-command
rules stay above the arbiter. ``up replay --hybrid`` is refused: replay runs no bridge, so there
is nothing for the arbiter to drive. ``--foxglove`` (every mode) adds the ``foxglove_server``
node, ``--flight-recorder DIR`` the ``flight_recorder`` (docs/flight_recorder.md).

However ``up`` ends, its nodes end with it: each gets SIGTERM from the kernel when ``up`` dies
(Linux PR_SET_PDEATHSIG, ``spawn``), SIGKILL and a crash included, and takes its normal stop path
(nodes/runner.py; the serial bridge sends DISARM). SIGTERM (timeout, systemd, docker stop) and
SIGHUP (a closed terminal or SSH session) stop ``up`` as Ctrl-C does; its temporary folder is
removed by a small reaper process even after a SIGKILL (``folder_reaper``).

One stack per ROS domain and namespace: before it starts a node, ``up`` takes this host's lock
of its domain and namespace (``take_domain``) and looks on the domain, for ``DOMAIN_CHECK_S``,
for nodes of the stack's names or publishers of its command topics in its namespace
(nodes/domain_check.py, ``look_for_stack``); either finding stops it in one line. Stacks in
different namespaces (``--namespace``) share a domain as before.

Topics are found, not assumed. ``up replay`` reads the bag's metadata before anything starts
(``bag_inputs``): its one camera stream (a sensor_msgs/Image or CompressedImage topic, whatever
its name: realsense-ros's /camera/camera/infra1/image_rect_raw, image_transport's
``<base>/compressed``, a CompressedImage recorded under /camera/image_raw), the CameraInfo
beside it, its LaserScan and wheel odometry (nav_msgs/Odometry), remapped onto the stack's
topics with monet's image_transport set by the stream's type; /tf_static and /tf play for pose
without the car's map -> odom and odom -> base_link, which pose publishes itself. Several
streams of a kind stop it in one line listing them and naming ``--camera-topic``,
``--scan-topic`` or ``--odom-topic``. ``up robot`` takes the drivers' topics from the same
options, or from an overlay's ``up`` section (config/realsense_d435i.yaml,
config/hokuyo_ust20lx.yaml): the camera node is then not started and every node's camera topics
are remapped onto the driver's (``robot_setup``).

No silent failure: a listener of the nodes' /diagnostics runs beside them
(nodes/stack_summary.py, ``start_summary``), and ``up`` ends with one line per node (messages in,
out and refused by reason, its last level). A replay in which the monet node made no command,
or in which a node reported ERROR all its life, ends with status 3 (NO_DECISION_STATUS) and the
line saying why (``finish_run``).
"""
import math
import os
import shutil
import sys
import tempfile

from monet_ros.bringup.domain import look_for_stack, stack_found, take_domain
from monet_ros.bringup.namespaces import ros_namespace
from monet_ros.bringup.params import parse_param, TOPIC_OPTIONS
from monet_ros.bringup.processes import (folder_reaper, release_reaper, ros_environment,
                                         stop_on_signals, stop_reason, stop_requested, StopSignal,
                                         Supervisor)
from monet_ros.bringup.specs import NodeSpec, stack_plan
from monet_ros.bringup.stack import mode_nodes, MODES
from monet_ros.bringup.summary import finish_run, start_summary


def add_arguments(parser):
    """Arguments of ``monet-ros up``."""
    parser.add_argument('mode', choices=sorted(MODES), help='robot, sim or replay')
    parser.add_argument('bag', nargs='?', help='the rosbag2 to play (replay mode only)')
    parser.add_argument('--param', action='append', default=[], metavar='NODE.KEY=VALUE',
                        help='override one node parameter (repeatable)')
    parser.add_argument('--overlay', action='append', metavar='FILE',
                        help='an extra ROS params file applied after config/*.yaml (repeatable, '
                             'a later one wins; e.g. config/realsense_d435i.yaml, '
                             "config/hokuyo_ust20lx.yaml); its 'up' section names the drivers' "
                             'topics as --camera-topic, --scan-topic and --odom-topic do')
    parser.add_argument('--goal', type=_goal, metavar='X,Y',
                        help='replay: route to this map point (instead of a recorded goal)')
    parser.add_argument('--duration', type=float, default=None,
                        help='stop after this many seconds (default: run until Ctrl-C)')
    parser.add_argument('--sigterm-timeout', type=_positive_seconds, default=10.0,
                        metavar='S',
                        help='on Ctrl-C, seconds a node has to end after SIGTERM before it is '
                             "killed (ros2 launch's sigterm_timeout; default 10)")
    parser.add_argument('--print', dest='print_only', action='store_true',
                        help='print the node command lines and exit')
    parser.add_argument('--namespace', metavar='NS',
                        help='run every node in ROS namespace /NS (topics /NS/camera/image_raw, '
                             '...; /tf, /tf_static, /clock, /diagnostics stay absolute), so two '
                             'cars can share one network')
    parser.add_argument('--hybrid', action='store_true',
                        help='sim, robot: add the conventional controller and the arbiter '
                             '(docs/hybrid.md); the serial bridge drives /hybrid/command, '
                             "the arbiter's choice between MoNet and the controller")
    parser.add_argument('--foxglove', action='store_true',
                        help='also start the Foxglove WebSocket server (foxglove_server)')
    parser.add_argument('--flight-recorder', metavar='DIR',
                        help='also start the flight recorder (flight_recorder): the last '
                             'seconds of the stack in memory, a snapshot bag into DIR around '
                             'each trigger (docs/flight_recorder.md; monet-ros snapshots DIR)')
    parser.add_argument('--camera-topic', metavar='TOPIC',
                        help="replay: the bag's camera stream (an Image or CompressedImage "
                             "topic) where it has several; robot: the camera driver's image "
                             'topic (e.g. /camera/camera/infra1/image_rect_raw; the camera node '
                             "is not started). Remapped onto the stack's camera/image_raw, "
                             'with the CameraInfo beside it')
    parser.add_argument('--scan-topic', metavar='TOPIC',
                        help="replay: the bag's LaserScan where it has several; robot: the "
                             "LiDAR driver's scan topic. Remapped onto the stack's scan")
    parser.add_argument('--odom-topic', metavar='TOPIC',
                        help='replay: the wheel odometry (nav_msgs/Odometry) where the bag has '
                             "several, none for none; robot: the odometry driver's topic. "
                             "pose's odom_topic (its motion prior)")
    parser.add_argument('--map-dir', metavar='DIR',
                        help="sim, replay of a collect bag: write the simulated world's map and "
                             'road graph for pose and topology_map into DIR and keep them '
                             '(default: a temporary folder, removed when up ends)')


def _positive_seconds(text):
    import argparse
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (value > 0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f'{text!r}: expected seconds > 0')
    return value


def _goal(text):
    import argparse
    try:
        x, y = (float(v) for v in text.split(','))
    except ValueError:
        raise argparse.ArgumentTypeError(f'{text!r}: expected X,Y in metres') from None
    return x, y


def run(args):
    """Start the chosen mode and supervise it; return the exit status.

    The map files ``up`` writes (sim mode, a replayed collect bag) go into ``--map-dir`` and
    stay there; without it into a temporary folder removed when the run ends (kept with
    ``--print``, whose command lines name the files), by ``folder_reaper`` if ``up`` itself
    cannot (SIGKILL). So do the namespaced params files of a ``--namespace`` run. SIGTERM and
    SIGHUP stop it as Ctrl-C does (``stop_on_signals``).
    """
    with stop_on_signals():
        return _run_with_folder(args)


def _run_with_folder(args):
    map_dir = getattr(args, 'map_dir', None)
    temporary = params_dir = reaper = None
    wants_maps = map_dir is None and args.mode in ('sim', 'replay')
    status = 2
    try:
        if wants_maps or getattr(args, 'namespace', None):
            temporary = tempfile.mkdtemp(prefix=f'monet-ros-up-{args.mode}-')
            reaper = folder_reaper(temporary)
            map_dir = temporary if wants_maps else map_dir
            params_dir = os.path.join(temporary, 'params')
        status = _run(args, map_dir, temporary, params_dir)
        return status
    except KeyboardInterrupt as exc:    # before any node started (the supervisor handles it after)
        print(f'monet-ros up: {stop_reason(exc)}, stopping', file=sys.stderr)
        status = 0
        return status
    finally:
        keep = (temporary is not None and args.print_only and status == 0
                and any(os.scandir(temporary)))
        if temporary is not None and not keep:
            shutil.rmtree(temporary, ignore_errors=True)
        if reaper is not None:
            release_reaper(reaper, keep=keep)


def _run(args, map_dir, temporary, params_dir):
    env = ros_environment()
    held = {}       # this host's lock of the domain, the look for another stack on it
    try:
        return _checked_run(args, map_dir, temporary, params_dir, env, held)
    finally:
        check = held.get('check')
        if check is not None and check.poll() is None:     # refused or interrupted meanwhile
            check.kill()
            check.wait()
        if held.get('lock') is not None:
            os.close(held['lock'])


def _checked_run(args, map_dir, temporary, params_dir, env, held):
    params = {}
    try:
        namespace = ros_namespace(getattr(args, 'namespace', None))
        for text in args.param:
            node, key, value = parse_param(text)
            params.setdefault(node, {})[key] = value
        hybrid, foxglove = getattr(args, 'hybrid', False), getattr(args, 'foxglove', False)
        mode_nodes(args.mode, hybrid=hybrid, foxglove=foxglove)   # refuses replay --hybrid
        if not args.print_only:
            # Before any node starts: another `up` on this host is refused at once, and the
            # domain is searched for any other stack while the map files are written.
            held['lock'] = take_domain(env, namespace)
            held['check'] = look_for_stack(env, namespace)
        topics = {key: getattr(args, key, None) for key in TOPIC_OPTIONS}
        plan = stack_plan(args.mode, params=params, overlay=args.overlay, bag=args.bag,
                          goal=args.goal, namespace=namespace, map_dir=map_dir,
                          params_dir=params_dir, hybrid=hybrid, foxglove=foxglove,
                          flight_recorder=getattr(args, 'flight_recorder', None), **topics)
        env.update(plan.env)
        for line in plan.notes:
            print(f'monet-ros up: {line}', file=sys.stderr if line.startswith('warning')
                  else sys.stdout, flush=True)
        specs = [NodeSpec(name=p.name, cmd=p.command(), finite=p.finite) for p in plan.nodes]
        if held.get('check') is not None:
            stack_found(held['check'], env, namespace)
        if stop_requested():
            raise StopSignal(stop_requested())
    except (ValueError, FileNotFoundError) as exc:
        print(f'monet-ros up: {exc}', file=sys.stderr)
        return 2
    if namespace is not None:
        print(f'monet-ros up: namespace {namespace}: topics {namespace}/camera/image_raw, ...; '
              '/tf, /tf_static, /clock and /diagnostics stay absolute', flush=True)
    if args.print_only:
        for s in specs:
            print(f'{s.name}: {" ".join(s.cmd)}')
        if temporary is not None and any(os.scandir(temporary)):
            what = 'map files' if params_dir is None else 'files'
            print(f'monet-ros up: the {what} named above are kept in {temporary} (remove it '
                  'when done; --map-dir DIR chooses the folder)', file=sys.stderr)
        return 0
    # The listener starts with the nodes (their first statuses count) and stops after them.
    names = [s.name for s in specs]
    listener = start_summary(env, namespace, names)
    try:
        supervisor = Supervisor(specs, env=env, stop_timeout_s=args.sigterm_timeout)
        status = supervisor.run(timeout_s=args.duration)
        return finish_run(args.mode, names, status, listener, supervisor)
    finally:
        if listener.poll() is None:
            listener.kill()
            listener.wait()
