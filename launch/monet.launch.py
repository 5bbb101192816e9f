"""``ros2 launch monet_ros monet.launch.py mode:=sim|robot|replay [bag:=PATH] [map_file:=...]``.

The same node set as ``monet-ros up`` (monet_ros.bringup.MODES), one process per node, each with
its config/<name>.yaml from the package share folder. Replay mode has no serial bridge.
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from monet_ros.bringup import check_robot_maps, MODE_PARAMS, MODES, replay_setup


def _nodes(context):
    mode = LaunchConfiguration('mode').perform(context)
    if mode not in MODES:
        raise RuntimeError(f'mode:={mode} is not one of {sorted(MODES)}')
    share = get_package_share_directory('monet_ros')
    bag = LaunchConfiguration('bag').perform(context)
    # The mode's own safety settings, as `monet-ros up` applies them (bringup.MODE_PARAMS): in
    # sim the bridge drives the sim's virtual Arduino on its pty, never a real port.
    names = MODES[mode]
    overrides = {node: dict(values) for node, values in MODE_PARAMS[mode].items()}
    for node, key in (('pose', 'map_file'), ('topology_map', 'graph_file')):
        value = LaunchConfiguration(key).perform(context)
        if value:
            overrides.setdefault(node, {})[key] = value
    if mode == 'robot':
        try:
            check_robot_maps(overrides, None, cfg_dir=os.path.join(share, 'config'))
        except ValueError as exc:
            raise RuntimeError(f'{exc} (launch arguments map_file:=, graph_file:=)') from None
    if mode == 'replay':
        if not bag:
            raise RuntimeError('mode:=replay needs bag:=PATH')
        # The same plan as `monet-ros up replay BAG`: the bag's topics, /clock, use_sim_time.
        setup = replay_setup(bag)
        for line in setup.notes:
            print(f'monet.launch.py: {line}')
        names = setup.nodes
        for node, values in setup.params.items():
            overrides.setdefault(node, {}).update(values)
    nodes = []
    for name in names:
        parameters = [os.path.join(share, 'config', f'{name}.yaml')]
        if name in overrides:
            parameters.append(overrides[name])
        nodes.append(Node(package='monet_ros', executable=name, name=name, output='screen',
                          parameters=parameters))
    return nodes


def generate_launch_description():
    """Declare the mode and bag arguments and the mode's nodes."""
    return LaunchDescription([
        DeclareLaunchArgument('mode', default_value='sim',
                              description='robot, sim or replay'),
        DeclareLaunchArgument('bag', default_value='', description='bag to play (replay)'),
        DeclareLaunchArgument('map_file', default_value='',
                              description="pose's map: a nav2 map_server YAML (robot)"),
        DeclareLaunchArgument('graph_file', default_value='',
                              description="topology_map's road graph: a nav2_route GeoJSON"),
        OpaqueFunction(function=_nodes),
    ])
