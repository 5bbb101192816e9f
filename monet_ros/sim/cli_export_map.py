"""``monet-ros export-map WORLD --out DIR``: a simulator world as ROS map and graph files.

Writes ``DIR/<world>.yaml`` + ``DIR/<world>.pgm`` (nav2 map_server, as map_saver writes them)
and ``DIR/<world>_graph.geojson`` (a nav2_route graph); the writers are in
navigation/map_files.py. The pose node's ``map_file`` and the topology_map node's ``graph_file``
take these files, as do nav2's map_server and route server.
"""
import pathlib
import sys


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


def run(args):
    """Write the map and graph files; return 0, or 2 for a bad world or an unwritable --out."""
    from monet_ros.navigation.map_files import (MapFileError, save_map_server_map,
                                                save_nav2_route_graph)
    from monet_ros.sim.world import load_world

    def fail(message):
        print(f'monet-ros export-map: error: {message}', file=sys.stderr)
        return 2
    if not args.resolution > 0:
        return fail(f'--resolution must be > 0, got {args.resolution}')
    overrides = ({'obstacles': {'total': args.obstacle_count}}
                 if args.obstacle_count >= 0 else None)
    try:
        world = load_world(args.world, seed=args.seed, overrides=overrides)
        grid = world.occupancy_grid(args.resolution)
        graph = world.road_graph()
    except (OSError, ValueError) as exc:  # WorldError and ConfigError are ValueErrors
        return fail(f'world {args.world!r}: {exc}')
    out = pathlib.Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
        map_yaml = save_map_server_map(out / f'{world.name}.yaml', grid.data,
                                       resolution=grid.resolution,
                                       origin=(grid.origin_x, grid.origin_y))
        graph_file = save_nav2_route_graph(out / f'{world.name}_graph.geojson', graph,
                                           name=f'{world.name}_graph')
    except (OSError, MapFileError) as exc:
        return fail(exc)
    rows, cols = grid.data.shape
    print(f'{map_yaml} (+ {map_yaml.with_suffix(".pgm").name}): {cols} x {rows} px at '
          f'{grid.resolution:g} m; {graph_file}: {graph.num_nodes} nodes, '
          f'{graph.num_edges} roads ({2 * graph.num_edges} directed edges)')
    return 0
