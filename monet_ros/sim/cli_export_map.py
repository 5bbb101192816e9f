"""``monet-ros export-map WORLD --out DIR``: a simulator world as ROS map and graph files.

Writes ``DIR/<world>.yaml`` + ``DIR/<world>.pgm`` (nav2 map_server, as map_saver writes them)
and ``DIR/<world>_graph.geojson`` (a nav2_route graph); the writers are in
navigation/map_files.py. The pose node's ``map_file`` and the topology_map node's ``graph_file``
take these files, as do nav2's map_server and route server.
"""
import pathlib
import sys
import typing


def add_arguments(parser):
    """Register the export-map subcommand's arguments."""
    parser.add_argument('world', help='world name (env1, env2, heldout) or world YAML')
    parser.add_argument('--out', required=True, help='directory to write the files into')
    parser.add_argument('--seed', type=int, default=0,
                        help="world seed (box obstacles); as the sim node's seed (0)")
    parser.add_argument('--obstacle-count', type=int, default=-1,
                        help='boxes in the world (-1: as the world file says)')
    parser.add_argument('--resolution', type=float, default=0.05,
                        help='metres per pixel (0.05, as up sim writes its maps)')


class ExportedWorld(typing.NamedTuple):
    """A world written as map and graph files, with what was written."""

    world: object           # the loaded World
    grid: object            # its OccupancyGrid at the chosen resolution
    graph: object           # its RoadGraph
    map_file: pathlib.Path  # nav2 map_server YAML (+ .pgm beside it)
    graph_file: pathlib.Path  # nav2_route GeoJSON


def _one_line(exc):
    return ' '.join(str(exc).split()) or type(exc).__name__


def export_world(world, out_dir, *, seed=0, obstacle_count=-1, resolution=0.05):
    """Write simulator ``world`` (a name or a world YAML) into ``out_dir``; the one exporter.

    ``<name>.yaml`` + ``<name>.pgm`` (nav2 map_server) and ``<name>_graph.geojson``
    (nav2_route); ``obstacle_count`` -1 keeps the world file's box count. A world that does not
    load or files that cannot be written are a ValueError in one line.
    """
    from monet_ros.navigation.map_files import (MapFileError, save_map_server_map,
                                                save_nav2_route_graph)
    from monet_ros.sim.world import load_world
    try:
        count = int(obstacle_count)
        overrides = {'obstacles': {'total': count}} if count >= 0 else None
        loaded = load_world(world, seed=int(seed), overrides=overrides)
        grid = loaded.occupancy_grid(resolution)
        graph = loaded.road_graph()
    except (OSError, ValueError, TypeError) as exc:  # WorldError is a ValueError
        raise ValueError(f'world {world!r} (seed {seed}): {_one_line(exc)}') from None
    out = pathlib.Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
        map_file = save_map_server_map(out / f'{loaded.name}.yaml', grid.data,
                                       resolution=grid.resolution,
                                       origin=(grid.origin_x, grid.origin_y))
        graph_file = save_nav2_route_graph(out / f'{loaded.name}_graph.geojson', graph,
                                           name=f'{loaded.name}_graph')
    except (OSError, MapFileError) as exc:
        raise ValueError(f'map files of world {world!r} in {out}: {_one_line(exc)}') from None
    return ExportedWorld(loaded, grid, graph, map_file, graph_file)


def run(args):
    """Write the map and graph files; return 0, or 2 for a bad world or an unwritable --out."""
    def fail(message):
        print(f'monet-ros export-map: error: {message}', file=sys.stderr)
        return 2
    if not args.resolution > 0:
        return fail(f'--resolution must be > 0, got {args.resolution}')
    try:
        done = export_world(args.world, args.out, seed=args.seed,
                            obstacle_count=args.obstacle_count, resolution=args.resolution)
    except ValueError as exc:
        return fail(exc)
    grid, graph, map_yaml = done.grid, done.graph, done.map_file
    rows, cols = grid.data.shape
    print(f'{map_yaml} (+ {map_yaml.with_suffix(".pgm").name}): {cols} x {rows} px at '
          f'{grid.resolution:g} m; {done.graph_file}: {graph.num_nodes} nodes, '
          f'{graph.num_edges} roads ({2 * graph.num_edges} directed edges)')
    return 0
