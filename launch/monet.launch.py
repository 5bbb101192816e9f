"""``ros2 launch monet_ros monet.launch.py mode:=sim|robot|replay [bag:=PATH] [namespace:=NS]``.

The same node set as ``monet-ros up`` (monet_ros.bringup.MODES), one process per node, each with
its config/<name>.yaml from the package share folder. Replay mode has no serial bridge.
pose and topology_map read only map files: sim mode exports the sim's world (its config) into a
temporary folder, as ``monet-ros up sim`` does, and so does replay for a ``monet-ros collect``
bag; the folder is removed when the launch shuts down. map_file:= and graph_file:= are for
robot and replay. namespace:=car1 runs every node in /car1, as ``monet-ros up --namespace car1``
(its config files go in as copies whose sections are under the namespace, in the same folder).
hybrid:=true (sim, robot) adds the controller and the arbiter and remaps the serial bridge's
monet/command to hybrid/command, as ``monet-ros up --hybrid`` (docs/hybrid.md); foxglove:=true
adds the Foxglove WebSocket server, as ``monet-ros up --foxglove``.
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

from monet_ros.bringup import (BRIDGE_NODE, BRIDGE_REMAP, check_robot_maps, in_namespace,
                               mode_nodes, MODE_PARAMS, MODES, namespaced_params_file,
                               replay_setup, ros_namespace, sim_map_params)

_TRUE = ('true', '1', 'yes', 'on')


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
    mode = LaunchConfiguration('mode').perform(context)
    if mode not in MODES:
        raise RuntimeError(f'mode:={mode} is not one of {sorted(MODES)}')
    share = get_package_share_directory('monet_ros')
    bag = LaunchConfiguration('bag').perform(context)
    try:
        namespace = ros_namespace(LaunchConfiguration('namespace').perform(context))
    except ValueError as exc:
        raise RuntimeError(str(exc).replace('--namespace', 'namespace:=', 1)) from None
    # The mode's own safety settings, as `monet-ros up` applies them (bringup.MODE_PARAMS): in
    # sim the bridge drives the sim's virtual Arduino on its pty, never a real port.
    cfg_dir = os.path.join(share, 'config')
    hybrid = LaunchConfiguration('hybrid').perform(context).strip().lower() in _TRUE
    foxglove = LaunchConfiguration('foxglove').perform(context).strip().lower() in _TRUE
    try:
        names = mode_nodes(mode, hybrid=hybrid, foxglove=foxglove)
    except ValueError as exc:
        raise RuntimeError(str(exc).replace('--hybrid', 'hybrid:=true', 1)) from None
    overrides = {node: dict(values) for node, values in MODE_PARAMS[mode].items()}
    bridge = overrides.get('serial_bridge', {})
    if bridge.get('port_topic'):
        # The sim announces its port in its namespace; the bridge looks for it there.
        bridge['port_topic'] = in_namespace(bridge['port_topic'], namespace)
    given = {}
    for node, key in (('pose', 'map_file'), ('topology_map', 'graph_file')):
        value = LaunchConfiguration(key).perform(context)
        if value:
            given.setdefault(node, {})[key] = value
    actions = []
    if mode == 'sim':
        # As `monet-ros up sim`: the car nodes run on the world the sim simulates, never on
        # another map (bringup.LOCKED).
        if given:
            raise RuntimeError('mode:=sim exports the simulated world as the map and road graph '
                               "(the sim's world, seed, obstacle_count); map_file:= and "
                               'graph_file:= are for mode:=robot and mode:=replay')
        try:
            exported = sim_map_params(map_dir, cfg_dir=cfg_dir)
        except ValueError as exc:
            raise RuntimeError(str(exc)) from None
        for node, values in exported.items():
            overrides.setdefault(node, {}).update(values)
    if mode == 'robot':
        for node, values in given.items():
            overrides.setdefault(node, {}).update(values)
        try:
            check_robot_maps(overrides, None, cfg_dir=cfg_dir)
        except ValueError as exc:
            raise RuntimeError(f'{exc} (launch arguments map_file:=, graph_file:=)') from None
    if mode == 'replay':
        if not bag:
            raise RuntimeError('mode:=replay needs bag:=PATH')
        # The same plan as `monet-ros up replay BAG`: the bag's topics, /clock, use_sim_time,
        # and the recorded world's map files for a collect bag.
        try:
            setup = replay_setup(bag, params=given, cfg_dir=cfg_dir, map_dir=map_dir,
                                 namespace=namespace)
        except ValueError as exc:
            raise RuntimeError(f'{exc} (launch arguments map_file:=, graph_file:=)') from None
        for line in setup.notes:
            print(f'monet.launch.py: {line}')
        names = mode_nodes(mode, foxglove=foxglove, nodes=setup.nodes)
        for node, values in setup.params.items():
            overrides.setdefault(node, {}).update(values)
    for name in names:
        config = os.path.join(cfg_dir, f'{name}.yaml')
        if namespace is not None:
            # A params file section names the node in full (/car1/camera): a copy under the
            # namespace. The dicts below are written for the node's full name by launch_ros.
            config = str(namespaced_params_file(config, namespace,
                                                os.path.join(map_dir, 'params')))
        parameters = [config]
        if name in overrides:
            parameters.append(overrides[name])
        # hybrid: the bridge drives the arbiter's output (bringup.BRIDGE_REMAP), and pose takes
        # its motion hint from that command too (docs/control.md).
        remap = BRIDGE_REMAP[1].split(':=')
        remappings = [tuple(remap)] if hybrid and name in (BRIDGE_NODE, 'pose') else []
        actions.append(Node(package='monet_ros', executable=name, name=name, output='screen',
                            namespace=namespace, parameters=parameters,
                            remappings=remappings))
    return actions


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
        DeclareLaunchArgument('map_file', default_value='',
                              description="pose's map: a nav2 map_server YAML (robot, replay)"),
        DeclareLaunchArgument('graph_file', default_value='',
                              description="topology_map's road graph: a nav2_route GeoJSON "
                                          '(robot, replay)'),
        OpaqueFunction(function=_nodes),
    ])
