"""``ros2 launch monet_ros monet.launch.py mode:=sim|robot|replay [bag:=PATH] [namespace:=NS]``.

The same plan as ``monet-ros up`` (monet_ros.bringup.specs.stack_plan, read from the one stack
description in bringup/stack.py): the same nodes, params files, mode settings, locked
parameters, remaps and refusals, one process per node, each with its config/<name>.yaml from
the package share folder. Replay mode has no serial bridge. overlay:=, camera_topic:=,
scan_topic:=, odom_topic:= and goal:= are up's --overlay, --camera-topic, --scan-topic,
--odom-topic and --goal.
pose and topology_map read only map files: sim mode exports the sim's world (its config) into a
temporary folder, as ``monet-ros up sim`` does, and so does replay for a ``monet-ros collect``
bag; the folder is removed when the launch shuts down. map_file:= and graph_file:= are for
robot and replay. namespace:=car1 runs every node in /car1, as ``monet-ros up --namespace car1``
(its config files go in as copies whose sections are under the namespace, in the same folder).
hybrid:=true (sim, robot) adds the controller and the arbiter and remaps the serial bridge's
monet/command to hybrid/command, as ``monet-ros up --hybrid`` (docs/hybrid.md); foxglove:=true
adds the Foxglove WebSocket server, as ``monet-ros up --foxglove``; flight_recorder:=DIR the
flight recorder, as ``monet-ros up --flight-recorder DIR``.
"""
import os
import shutil
import tempfile

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction, RegisterEventHandler
from launch.event_handlers import OnShutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from monet_ros.bringup.params import TOPIC_OPTIONS
from monet_ros.bringup.specs import stack_plan
from monet_ros.bringup.stack import MODES

_TRUE = ('true', '1', 'yes', 'on')
# The launch arguments, each read once (generate_launch_description declares them).
_ARGUMENTS = ('mode', 'bag', 'namespace', 'hybrid', 'foxglove', 'map_file', 'graph_file',
              'overlay', 'camera_topic', 'scan_topic', 'odom_topic', 'goal', 'flight_recorder')


def _nodes(context):
    """Return the mode's node actions; a map folder made for them goes when the launch ends."""
    map_dir = tempfile.mkdtemp(prefix='monet-launch-')
    try:
        actions = _mode_nodes(context, map_dir)
    except BaseException:
        shutil.rmtree(map_dir, ignore_errors=True)
        raise
    return [RegisterEventHandler(OnShutdown(
        on_shutdown=lambda event, context: shutil.rmtree(map_dir, ignore_errors=True))),
        *actions]


def _mode_nodes(context, map_dir):
    """Plan the mode as ``monet-ros up`` does (bringup.stack_plan): one Node action a node."""
    arg = {name: LaunchConfiguration(name).perform(context) for name in _ARGUMENTS}
    mode = arg['mode']
    if mode not in MODES:
        raise RuntimeError(f'mode:={mode} is not one of {sorted(MODES)}')
    cfg_dir = os.path.join(get_package_share_directory('monet_ros'), 'config')
    params = {}
    for node, key in (('pose', 'map_file'), ('topology_map', 'graph_file')):
        if arg[key]:
            params.setdefault(node, {})[key] = arg[key]
    topics = {key: arg[key] or None for key in TOPIC_OPTIONS}
    try:
        plan = stack_plan(mode, params=params, overlay=arg['overlay'].split() or None,
                          bag=arg['bag'] or None, goal=_goal(arg['goal']),
                          namespace=arg['namespace'], map_dir=map_dir,
                          params_dir=os.path.join(map_dir, 'params'),
                          hybrid=arg['hybrid'].strip().lower() in _TRUE,
                          foxglove=arg['foxglove'].strip().lower() in _TRUE,
                          flight_recorder=arg['flight_recorder'].strip() or None,
                          cfg_dir=cfg_dir, **topics)
    except ValueError as exc:
        raise RuntimeError(_launch_words(str(exc))) from None
    for line in plan.notes:
        print(f'monet.launch.py: {line}')
    return [Node(package='monet_ros', executable=node.name, name=node.name, output='screen',
                 namespace=node.namespace, parameters=[*node.params_files, node.values],
                 remappings=list(node.remaps), additional_env=dict(plan.env))
            for node in plan.nodes]


def _goal(text):
    """``goal:=X,Y`` (replay) -> (x, y), or None when empty."""
    if not text.strip():
        return None
    try:
        x, y = (float(v) for v in text.split(','))
    except ValueError:
        raise RuntimeError(f'goal:={text}: expected X,Y in metres') from None
    return x, y


def _launch_words(text):
    """Say a refusal in the launch file's words (name:=value) rather than up's (--name)."""
    for option, argument in (('--hybrid', 'hybrid:=true'), ('--namespace', 'namespace:='),
                             ('--flight-recorder', 'flight_recorder:='),
                             ('--camera-topic', 'camera_topic:='),
                             ('--scan-topic', 'scan_topic:='), ('--odom-topic', 'odom_topic:='),
                             ('--param ', ''), ('--overlay', 'overlay:='), ('--goal', 'goal:='),
                             ('a BAG argument', 'bag:=PATH')):
        text = text.replace(option, argument)
    return text


def generate_launch_description():
    """Declare the mode and bag arguments and the mode's nodes."""
    return LaunchDescription([
        DeclareLaunchArgument('mode', default_value='sim',
                              description='robot, sim or replay'),
        DeclareLaunchArgument('bag', default_value='', description='bag to play (replay)'),
        DeclareLaunchArgument('namespace', default_value='',
                              description='ROS namespace of every node, e.g. car1 (topics '
                                          '/car1/...; /tf, /tf_static, /clock, /diagnostics stay '
                                          'absolute); empty: the root namespace'),
        DeclareLaunchArgument('hybrid', default_value='false',
                              description='true (sim, robot): add the controller and the '
                                          'arbiter; the serial bridge drives /hybrid/command '
                                          '(docs/hybrid.md)'),
        DeclareLaunchArgument('foxglove', default_value='false',
                              description='true: also start the Foxglove WebSocket server'),
        DeclareLaunchArgument('flight_recorder', default_value='',
                              description='a folder: also start the flight recorder, writing '
                                          'its snapshots there (empty: off)'),
        DeclareLaunchArgument('map_file', default_value='',
                              description="pose's map: a nav2 map_server YAML (robot, replay)"),
        DeclareLaunchArgument('graph_file', default_value='',
                              description="topology_map's road graph: a nav2_route GeoJSON "
                                          '(robot, replay)'),
        DeclareLaunchArgument('overlay', default_value='',
                              description='params files over config/<node>.yaml, separated by '
                                          'spaces, a later one winning (e.g. the share '
                                          "folder's config/realsense_d435i.yaml)"),
        DeclareLaunchArgument('camera_topic', default_value='',
                              description="robot: the camera driver's image topic; replay: "
                                          "the bag's camera stream, when it has several"),
        DeclareLaunchArgument('scan_topic', default_value='',
                              description='robot, replay: the LaserScan topic, when not /scan'),
        DeclareLaunchArgument('odom_topic', default_value='',
                              description='robot, replay: wheel odometry for pose (none: '
                                          'play none)'),
        DeclareLaunchArgument('goal', default_value='',
                              description='replay: X,Y route goal in metres'),
        OpaqueFunction(function=_nodes),
    ])
