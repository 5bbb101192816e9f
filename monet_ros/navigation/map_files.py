"""Map files for the pose and topology-map nodes: an occupancy grid (.npy + YAML), a road graph.

Occupancy map YAML (like map_server's, with a numpy array instead of an image)::

    grid: env1.npy          # relative to this file: (rows, cols) bool, 0/1 or nav_msgs -1..100
    resolution: 0.05        # metres per cell
    origin: [-0.5, -0.5]    # map-frame (x, y) of cell (0, 0)'s corner; row 0 is the lowest y

Road graph YAML::

    nodes: [[1.0, 1.0], [70.0, 1.0]]   # metres, map frame
    edges: [[0, 1]]                    # node index pairs, undirected

Every problem is a MapFileError whose text names the file.
"""
import math
import pathlib

import numpy as np
import yaml

from monet_ros.navigation.localisation import OccupancyMap
from monet_ros.navigation.road_graph import RoadGraph


class MapFileError(ValueError):
    """A map or graph file that is missing, unreadable or malformed; the text names the file."""


def _read_yaml(path, what):
    path = pathlib.Path(path)
    if not path.is_file():
        raise MapFileError(f'{what} file {path} does not exist')
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise MapFileError(f'{what} file {path} is unreadable: {exc}') from None
    if not isinstance(data, dict):
        raise MapFileError(f'{what} file {path} must hold a mapping, got {type(data).__name__}')
    return path, data


def load_occupancy_map(path):
    """Load the map YAML at ``path`` and its grid into an OccupancyMap."""
    path, data = _read_yaml(path, 'map')
    missing = [k for k in ('grid', 'resolution', 'origin') if k not in data]
    if missing:
        raise MapFileError(f'map file {path} lacks {missing}')
    grid_path = path.parent / str(data['grid'])
    if not grid_path.is_file():
        raise MapFileError(f'map file {path}: grid file {grid_path} does not exist')
    try:
        grid = np.load(grid_path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise MapFileError(f'map grid {grid_path} is unreadable: {exc}') from None
    origin = data['origin']
    if not isinstance(origin, (list, tuple)) or len(origin) not in (2, 3):
        raise MapFileError(f'map file {path}: origin must be [x, y] (or [x, y, 0]), '
                           f'got {origin!r}')
    if len(origin) == 3 and origin[2] not in (0, 0.0):
        raise MapFileError(f'map file {path}: a rotated origin (yaw {origin[2]}) is not '
                           'supported')
    try:
        return OccupancyMap(grid, origin[:2], data['resolution'])
    except (TypeError, ValueError) as exc:
        raise MapFileError(f'map file {path}: {exc}') from None


def save_occupancy_map(path, grid, *, resolution, origin):
    """Write ``grid`` as ``<stem>.npy`` beside the YAML ``path``; return the YAML path."""
    path = pathlib.Path(path)
    grid = np.asarray(grid)
    if grid.ndim != 2:
        raise MapFileError(f'{path}: grid must be 2D, got shape {grid.shape}')
    if not (math.isfinite(float(resolution)) and float(resolution) > 0):
        raise MapFileError(f'{path}: resolution must be > 0, got {resolution}')
    grid_path = path.with_suffix('.npy')
    np.save(grid_path, grid, allow_pickle=False)
    text = yaml.safe_dump({'grid': grid_path.name, 'resolution': float(resolution),
                           'origin': [float(origin[0]), float(origin[1])]}, sort_keys=False)
    path.write_text(text)
    return path


def load_road_graph(path):
    """Load the road-graph YAML at ``path`` into a RoadGraph."""
    path, data = _read_yaml(path, 'road graph')
    if 'nodes' not in data or 'edges' not in data:
        raise MapFileError(f'road graph file {path} needs nodes and edges')
    try:
        nodes = np.asarray(data['nodes'], dtype=np.float64)
        return RoadGraph(nodes=nodes, edges=list(data['edges'] or []))
    except (TypeError, ValueError) as exc:
        raise MapFileError(f'road graph file {path}: {exc}') from None


def save_road_graph(path, graph):
    """Write ``graph`` (a RoadGraph) to the YAML ``path``; return the path."""
    path = pathlib.Path(path)
    text = yaml.safe_dump({'nodes': graph.nodes.tolist(), 'edges': graph.edges.tolist()},
                          default_flow_style=None, sort_keys=False)
    path.write_text(text)
    return path
