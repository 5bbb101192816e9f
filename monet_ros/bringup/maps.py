"""The car's map files: exported sim worlds, a collect bag's world, up robot's maps.

The car's map files: a simulated world exported as a nav2 map_server map and a nav2_route
graph (``export_world``, ``sim_map_params``), the world a ``monet-ros collect`` bag names
(``recorded_world``), and the check that ``up robot`` has its own map and graph.
"""
import dataclasses
import pathlib

from monet_ros.bringup.params import effective_parameters, one_line


# Metres per cell of an exported map, as `monet-ros export-map` writes it by default.
MAP_RESOLUTION = 0.05


@dataclasses.dataclass
class WorldMaps:
    """A simulator world written as the car nodes' files (``export_world``)."""

    world: object              # the loaded monet_ros.sim.world.World
    map_file: pathlib.Path     # nav2 map_server YAML (+ .pgm beside it): pose's map_file
    graph_file: pathlib.Path   # nav2_route GeoJSON: topology_map's graph_file


def export_world(world, out_dir, *, seed=0, obstacle_count=-1):
    """Write simulator ``world`` (a name or a world YAML) as a map and a road graph.

    The files are those of ``monet-ros export-map`` (monet_ros/sim/cli_export_map.py), in
    ``out_dir``: ``<name>.yaml`` + ``<name>.pgm`` (nav2 map_server) and
    ``<name>_graph.geojson`` (nav2_route). ``obstacle_count`` -1 keeps the world file's box
    count. Returns a WorldMaps; a world that does not load or files that cannot be written are a
    ValueError in one line.
    """
    from monet_ros.sim.cli_export_map import export_world as write_world
    done = write_world(world, out_dir, seed=seed, obstacle_count=obstacle_count,
                       resolution=MAP_RESOLUTION)
    return WorldMaps(done.world, done.map_file, done.graph_file)


def sim_map_params(out_dir, *, params=None, overlay=None, cfg_dir=None):
    """Export the world the sim node runs for pose and topology_map; return their parameters.

    The sim's world, seed and obstacle_count as the sim will get them (config/sim.yaml, then
    ``overlay``, then ``params``: ``effective_parameters``) give the map and the road graph,
    written into ``out_dir`` by ``export_world``. With scenarios (sim.scenarios) the map has
    no random boxes, obstacle_count 0: each scenario places its own, and the sim publishes its
    start on /initialpose, so pose waits for that. Without, pose starts where the sim starts the
    car (spawn_x, spawn_y, spawn_yaw with use_spawn_pose, else the named spawn). Returns
    {'pose': {...}, 'topology_map': {...}}; a ValueError in one line names a bad sim setting.
    """
    sim = effective_parameters('sim', params, overlay, cfg_dir)
    if not str(sim.get('world') or '').strip():
        raise ValueError('sim.world is empty: up sim needs the world the sim runs')
    scenarios = str(sim.get('scenarios') or '').strip()
    count = 0 if scenarios else sim.get('obstacle_count', -1)
    try:
        maps = export_world(sim['world'], out_dir, seed=sim.get('seed', 0), obstacle_count=count)
    except ValueError as exc:
        raise ValueError(f'sim.world: {exc}') from None
    pose = {'map_file': str(maps.map_file), 'use_initial_pose': not scenarios}
    if not scenarios:
        if sim.get('use_spawn_pose'):
            keys = ('spawn_x', 'spawn_y', 'spawn_yaw')
            try:
                start = [float(sim.get(key, 0.0)) for key in keys]
            except (TypeError, ValueError) as exc:
                raise ValueError(f'sim.{"/".join(keys)}: {one_line(exc)}') from None
        else:
            try:
                start = [float(v) for v in maps.world.spawn_pose(str(sim.get('spawn', 'start')))]
            except KeyError as exc:
                raise ValueError(f'sim.spawn: {exc.args[0]}') from None
        pose.update(zip(('initial_x', 'initial_y', 'initial_yaw'), start))
    return {'pose': pose, 'topology_map': {'graph_file': str(maps.graph_file)}}


@dataclasses.dataclass
class RecordedWorld:
    """The simulator world a ``monet-ros collect`` bag was driven in (its collect.yaml)."""

    path: pathlib.Path         # the collect.yaml
    world: str                 # the world file it names, if still there, else the world's name
    seed: int                  # the seed of its boxes
    boxes: object              # how many boxes it had (None when not recorded)
    notes: list                # warnings for the user


def recorded_world(bag_path):
    """Return the RecordedWorld of the bag's collect.yaml, or None when it has none.

    A collect.yaml that does not name a world and a seed is a ValueError in one line.
    """
    import yaml

    from monet_ros.hashing import file_sha256
    from monet_ros.sim.collect import RECORDING_FILE
    bag = pathlib.Path(bag_path)
    path = (bag if bag.is_dir() else bag.parent) / RECORDING_FILE
    if not path.is_file():
        return None
    try:
        world = yaml.safe_load(path.read_text())['world']
        name, seed = str(world['name']), int(world['seed'])
    except (OSError, UnicodeDecodeError, yaml.YAMLError, TypeError, KeyError,
            ValueError) as exc:
        raise ValueError(f'{path}: no recorded world and seed ({one_line(exc)})') from None
    notes = []
    source = str(world.get('file') or '')
    if source and pathlib.Path(source).is_file():
        if world.get('sha256') and file_sha256(source) != world['sha256']:
            notes.append(f'warning: {source} changed since the bag was recorded ({path}): the '
                         'map may differ from the world it was driven in')
    else:
        source = name
    boxes = world.get('boxes')
    return RecordedWorld(path, source, seed, boxes if isinstance(boxes, int) else None, notes)


# The car localises and routes on its own map and graph: `up robot` has no simulator default.
ROBOT_MAPS = (('pose', 'map_file', 'a nav2 map_server YAML'),
              ('topology_map', 'graph_file', 'a nav2_route GeoJSON graph'))


def check_robot_maps(params, overlay, cfg_dir=None):
    """Refuse (ValueError, one line) an ``up robot`` without the car's map and road graph.

    The values come from config/<node>.yaml, then ``overlay``, then ``params`` (--param), as the
    nodes will see them. A topology_map that follows an external localiser still needs a graph.
    """
    missing = []
    for node, key, what in ROBOT_MAPS:
        value = effective_parameters(node, params, overlay, cfg_dir).get(key, '')
        if not str(value or '').strip():
            missing.append(f'{node}.{key} ({what})')
    if missing:
        raise ValueError(f'robot mode needs the car map and road graph: set '
                         f'{" and ".join(missing)}, e.g. --param '
                         'pose.map_file=$HOME/maps/track.yaml (README: Maps and road graphs on '
                         'the car; monet-ros export-map writes a simulator world as both)')
