"""Scripted closed-loop evaluation scenarios (paper Table 1: ST, SI, LT, RT, CA) from YAML.

A scenario file (shipped ones live in ``monet_ros/sim/scenarios``, one per world)::

    world: heldout
    scenarios:
      - name: ca_south_1
        task: CA                       # the task the scenario exercises (tasks.TASKS)
        spawn: start                   # a world spawn name, or
        start: [3.5, 1.2, 0]           # x, y, yaw_deg (exactly one of spawn / start)
        route: [[20, 1.2]]             # road-graph nodes (x, y) to drive through, in order
        goal: [15, 1.2]                # where it ends, on the route (default: its last node)
        obstacles:                     # boxes placed for this scenario only
          - {x: 9, y: 1.35, length: 0.5, width: 0.5, yaw_deg: 10, height: 0.6}
        keep_world_boxes: false        # also keep the world's seeded boxes (default: no)
        time_limit: 30                 # seconds (default: 10 + goal distance / 0.4 m/s)
        goal_radius: 0.6               # success: within this of the goal point ...
        max_route_deviation: 1.2       # ... never farther than this from the route, no collision

The route runs from the start pose along the road graph through the listed nodes and on to the
last one; the policy sees all of it (its topology map shows the route past the goal, as in
ordinary driving), the episode ends at the goal point.
"""
import copy
from dataclasses import dataclass, field
import pathlib
from typing import List, Optional, Tuple

import numpy as np

from monet_ros import configio
from monet_ros.navigation.road_graph import Route
from monet_ros.sim.geometry import Footprint
from monet_ros.sim.tasks import TASKS
from monet_ros.sim.world import Box, load_world, World

SCENARIOS_DIR = pathlib.Path(__file__).resolve().parent / 'scenarios'
# A route node given in a scenario must lie this close to a road-graph node.
_NODE_TOL = 0.3
# The start pose must face along the route within this angle (no U-turns in a corridor).
_MAX_START_HEADING_DEG = 30.0


class ScenarioError(ValueError):
    """A scenario that cannot be built in its world."""


@dataclass
class ObstacleSpec:
    """A box placed for one scenario: centre, footprint (length along its yaw), yaw, height."""

    x: float = 0.0
    y: float = 0.0
    length: float = 0.4
    width: float = 0.4
    yaw_deg: float = 0.0
    height: float = 0.6


@dataclass
class ScenarioSpec:
    """One scenario as written in YAML (schema in the module docstring)."""

    name: str = ''
    task: str = ''
    spawn: str = ''
    start: Optional[Tuple[float, float, float]] = None
    route: List[Tuple[float, float]] = field(default_factory=list)
    goal: Optional[Tuple[float, float]] = None
    obstacles: List[ObstacleSpec] = field(default_factory=list)
    keep_world_boxes: bool = False
    time_limit: Optional[float] = None
    goal_radius: float = 0.6
    max_route_deviation: float = 1.2


@dataclass
class ScenarioFile:
    """A scenario file: the world it is written for and its scenarios."""

    world: str = ''
    description: str = ''
    scenarios: List[ScenarioSpec] = field(default_factory=list)


@dataclass(frozen=True)
class Scenario:
    """A built scenario: its world (with the scenario's boxes), route, start and goal."""

    spec: ScenarioSpec
    world: World
    start_pose: np.ndarray
    route: Route
    goal_point: np.ndarray
    goal_s: float
    time_limit: float

    @property
    def name(self):
        """The scenario's name."""
        return self.spec.name

    @property
    def task(self):
        """The task the scenario exercises."""
        return self.spec.task


def available_scenario_files():
    """Names (world names) of the shipped scenario files."""
    return sorted(p.stem for p in SCENARIOS_DIR.glob('*.yaml'))


def scenario_path(name_or_path):
    """Resolve a shipped scenario-file name ('heldout') or a path to a Path."""
    text = str(name_or_path)
    if text.endswith(('.yaml', '.yml')) or '/' in text:
        return pathlib.Path(text)
    path = SCENARIOS_DIR / f'{text}.yaml'
    if not path.exists():
        raise ScenarioError(f'no shipped scenarios for {text!r}; shipped: '
                            f'{available_scenario_files()}')
    return path


def load_scenario_file(name_or_path):
    """Read and validate a scenario file (fields only; building needs the world)."""
    path = scenario_path(name_or_path)
    try:
        data = configio.from_dict(ScenarioFile, configio.load_yaml(path), where=str(path))
    except configio.ConfigError as exc:
        raise ScenarioError(str(exc)) from None
    if not data.world:
        raise ScenarioError(f'{path}: the file must name its world')
    names = [s.name for s in data.scenarios]
    if not names:
        raise ScenarioError(f'{path}: no scenarios')
    if any(not n for n in names) or len(set(names)) != len(names):
        raise ScenarioError(f'{path}: scenario names must be unique and non-empty')
    for spec in data.scenarios:
        _check_spec(spec, where=f'{path}: scenario {spec.name!r}')
    return data


def _check_spec(spec, where):
    if spec.task not in TASKS:
        raise ScenarioError(f'{where}: task {spec.task!r} is not one of {TASKS}')
    if bool(spec.spawn) == (spec.start is not None):
        raise ScenarioError(f'{where}: give exactly one of spawn and start')
    if spec.start is not None and len(spec.start) != 3:
        raise ScenarioError(f'{where}: start must be [x, y, yaw_deg], got {spec.start}')
    if not spec.route:
        raise ScenarioError(f'{where}: route needs at least one road-graph node')
    if any(len(p) != 2 for p in spec.route):
        raise ScenarioError(f'{where}: route nodes must be [x, y] pairs')
    if spec.goal is not None and len(spec.goal) != 2:
        raise ScenarioError(f'{where}: goal must be [x, y], got {spec.goal}')
    if spec.time_limit is not None and not spec.time_limit > 0:
        raise ScenarioError(f'{where}: time_limit must be > 0, got {spec.time_limit}')
    if not spec.goal_radius > 0 or not spec.max_route_deviation > 0:
        raise ScenarioError(f'{where}: goal_radius and max_route_deviation must be > 0')
    for k, ob in enumerate(spec.obstacles):
        if not (ob.length > 0 and ob.width > 0 and ob.height > 0):
            raise ScenarioError(f'{where}: obstacle {k} needs positive length, width, height')


def with_boxes(world, boxes):
    """Return a copy of ``world`` whose box obstacles are exactly ``boxes`` (a list of Box).

    The world module has no public way to place chosen boxes, so this sets the same private
    state its constructor sets (the box tuple, then the segments and box corners derived from
    it) on a shallow copy; the original world is unchanged.
    """
    out = copy.copy(world)
    out._boxes = tuple(boxes)
    out._set_segments()
    return out


def _obstacle_box(ob):
    return Box(float(ob.x), float(ob.y), float(ob.length), float(ob.width),
               float(np.deg2rad(ob.yaw_deg)), float(ob.height))


def _node_index(graph, point, where):
    d = np.hypot(*(graph.nodes - np.asarray(point, dtype=float)).T)
    k = int(np.argmin(d))
    if d[k] > _NODE_TOL:
        raise ScenarioError(f'{where}: route point {tuple(point)} is {d[k]:.2f} m from the '
                            f'nearest road-graph node {tuple(graph.nodes[k])}')
    return k


def plan_route(graph, start_pose, nodes):
    """Route from ``start_pose`` through node indices ``nodes`` in order (shortest legs)."""
    route = graph.route(start_pose, nodes[0])
    points = [route.points]
    node_path = list(route.node_path)
    for a, b in zip(nodes, nodes[1:]):
        leg, _ = graph.shortest_path(a, b)
        points.append(graph.nodes[leg[1:]])
        node_path += leg[1:]
    return Route(np.vstack(points), node_path=node_path, goal=nodes[-1])


def build_scenario(spec, base_world, *, where=None):
    """Build one ScenarioSpec in ``base_world`` (a World); raise ScenarioError if impossible."""
    where = where or f'scenario {spec.name!r}'
    _check_spec(spec, where)
    if spec.spawn:
        try:
            start = base_world.spawn_pose(spec.spawn)
        except KeyError as exc:
            raise ScenarioError(f'{where}: {exc.args[0]}') from None
    else:
        x, y, yaw_deg = spec.start
        start = np.array([x, y, np.deg2rad(yaw_deg)], dtype=float)
    boxes = [_obstacle_box(ob) for ob in spec.obstacles]
    # A scenario's boxes must lie in the corridors; the world's seeded boxes are in the way only
    # where the scenario keeps them (otherwise a seed whose random box stands where a scenario
    # places its own made that scenario unbuildable: 9 of heldout's seeds 0-39).
    walls = base_world if spec.keep_world_boxes else with_boxes(base_world, [])
    for k, box in enumerate(boxes):
        if not np.all(walls.is_free(box.corners())):
            raise ScenarioError(f'{where}: obstacle {k} at ({box.x}, {box.y}) is not wholly '
                                f'inside the corridors')
    world = with_boxes(base_world, (list(base_world.boxes) if spec.keep_world_boxes else [])
                       + boxes)
    if world.collides(start, Footprint()):
        raise ScenarioError(f'{where}: the start pose {tuple(np.round(start, 2))} collides')
    graph = world.road_graph()
    nodes = [_node_index(graph, p, where) for p in spec.route]
    try:
        route = plan_route(graph, start, nodes)
    except ValueError as exc:
        raise ScenarioError(f'{where}: {exc}') from None
    if route.length < 1e-6:
        raise ScenarioError(f'{where}: the route has no length')
    # The route must leave in the direction the car faces.
    s_probe = min(0.5, route.length)
    direction = route.point_at(s_probe) - route.point_at(0.0)
    heading = np.arctan2(direction[1], direction[0])
    off = abs((heading - start[2] + np.pi) % (2 * np.pi) - np.pi)
    if np.rad2deg(off) > _MAX_START_HEADING_DEG:
        raise ScenarioError(f'{where}: the route leaves at {np.rad2deg(heading):.0f} deg but '
                            f'the car faces {np.rad2deg(start[2]):.0f} deg')
    if spec.goal is None:
        goal_s = route.length
    else:
        proj = route.nearest(spec.goal)
        if proj.distance > _NODE_TOL:
            raise ScenarioError(f'{where}: goal {tuple(spec.goal)} is {proj.distance:.2f} m off '
                                f'the route')
        goal_s = proj.s
    if goal_s <= spec.goal_radius:
        raise ScenarioError(f'{where}: the goal lies within goal_radius of the start')
    time_limit = spec.time_limit if spec.time_limit is not None else 10.0 + goal_s / 0.4
    return Scenario(spec=spec, world=world, start_pose=start, route=route,
                    goal_point=route.point_at(goal_s), goal_s=float(goal_s),
                    time_limit=float(time_limit))


def load_scenarios(name_or_path, world=None, seed=0, *, tasks=None):
    """Build every scenario of a file; ``world`` is a World, a world name, or None (the file's).

    ``seed`` draws the world's boxes when a world is loaded by name (they matter only to
    scenarios with ``keep_world_boxes``). ``tasks`` optionally keeps only those tasks.
    """
    data = load_scenario_file(name_or_path)
    if world is None or isinstance(world, (str, pathlib.Path)):
        world = load_world(world or data.world, seed)
    if world.name != data.world:
        raise ScenarioError(f'scenario file {scenario_path(name_or_path)} is written for world '
                            f'{data.world!r}, not {world.name!r}')
    if tasks is not None:
        unknown = sorted(set(tasks) - set(TASKS))
        if unknown:
            raise ScenarioError(f'unknown task(s) {unknown}; tasks are {TASKS}')
    specs = [s for s in data.scenarios if tasks is None or s.task in tasks]
    path = scenario_path(name_or_path)
    return [build_scenario(s, world, where=f'{path}: scenario {s.name!r}') for s in specs]
