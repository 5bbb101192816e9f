"""Data collection: the expert drives random chained routes in the simulator into a rosbag2.

``collect(cfg, out)`` records what the car records (camera, scan, pose, topology map, the
driver's command) plus the sim-only task label and perturbation flag, all stamped with sim time,
and writes the resolved config beside metadata.yaml (collect.yaml) so a recording can be
reproduced. ``monet-ros collect`` (cli_collect.py) is its command line.

Driving: from a random spawn the car follows a route chained through random goal nodes
(GoalChain), re-planned from the car just past each goal with the goals still ahead kept, so it
never stops between goals; the expert adds its command noise and perturbations. A stalled car
gets a fresh route from where it stands; after a collision it respawns ``restart_gap_s`` later
(sim time runs on; the gap shows in the recording).

DAgger (Ross et al. 2011, docs/model.md "DAgger recordings"): with ``driver`` set, a trained
policy drives and the expert only labels. The command topic holds the expert's command at every
frame, computed from the state the driver led the car into; what the car executed is recorded
on ``topics.driven``. ``driver_mix`` is DAgger's beta: the share of route legs the expert drives
itself.

Safety driver (issue 25, docs/flight_recorder.md "The loop in the simulator"): with ``driver``
and ``safety.enabled`` the policy drives and sim/safety_driver.py takes the car when it strays,
as a person with the transmitter would. The recording then looks like the car's: the person's
sticks (the expert's command) on ``topics.command`` (/rc/command), MoNet's on
``topics.monet_command`` and the board's /vehicle/mode (``armed`` or ``rc_override``) every
frame, so build-dataset's ``label.source executed`` and the flight recorder read it as they
read a drive of the car.
"""
from dataclasses import dataclass, field
import pathlib
import sys
import time
from typing import Optional

import numpy as np
import yaml

from monet_ros import configio
from monet_ros import topics as stack_topics
from monet_ros.bags import messages as bagmsg
from monet_ros.bags.writer import BagWriter, WriterConfig
from monet_ros.hashing import file_sha256
from monet_ros.navigation.road_graph import Route
from monet_ros.sim.episode import EpisodeConfig, SimCar
from monet_ros.sim.expert import Expert, ExpertConfig
from monet_ros.sim.safety_driver import (MONET_MODE, OVERRIDE_MODE, SafetyDriver,
                                         SafetyDriverConfig)
from monet_ros.sim.world import (
    COLLECT_ALLOWED_EVALUATION_WORLDS, EVALUATION_WORLDS, load_world, WorldError, WORLDS_DIR)

RECORDING_FILE = 'collect.yaml'
BOOL = 'std_msgs/msg/Bool'
_NS = 1_000_000_000


def _default_episode():
    # The real infrared stream arrives at about 12 Hz (88,326 pairs over 2 h); 120 Hz physics
    # divides both 12 Hz and the 40 Hz LiDAR.
    return EpisodeConfig(control_hz=12.0)


def _default_expert():
    # Human-like imperfection: jittery commands and a perturbation (then a recovery) every
    # 20 s on average.
    return ExpertConfig(steering_noise_std=0.04, throttle_noise_std=0.02, perturb_rate_hz=0.05)


@dataclass
class RecordingTopics:
    """The topics of a recording that build-dataset reads, as a bag stores them (absolute).

    One list for both ends: collect records them (CollectTopics) and build-dataset reads them
    (training/build_dataset.py, TopicsConfig), so a sim recording needs no topic settings. The
    car's names (monet_ros/topics.py); the last two exist only in the sim.
    """

    camera: str = stack_topics.absolute(stack_topics.CAMERA)
    topology_map: str = stack_topics.absolute(stack_topics.MAP)
    command: str = stack_topics.absolute(stack_topics.RC_COMMAND)
    pose: str = stack_topics.absolute(stack_topics.POSE)
    task: str = stack_topics.absolute(stack_topics.SIM_TASK)
    # std_msgs/Bool per frame, true while the sim driver deliberately steers off its path.
    perturbing: str = stack_topics.absolute(stack_topics.SIM_PERTURBING)


@dataclass
class CollectTopics(RecordingTopics):
    """Topic names of the recording: RecordingTopics, the scan, and what a driver drove."""

    scan: str = stack_topics.absolute(stack_topics.SCAN)
    # Only with CollectConfig.driver: the command the car executed (the label is on `command`).
    driven: str = stack_topics.absolute(stack_topics.SIM_DRIVEN)
    # Only with the safety driver: MoNet's command and the board's mode, every frame.
    monet_command: str = stack_topics.absolute(stack_topics.COMMAND)
    vehicle_mode: str = stack_topics.absolute(stack_topics.VEHICLE_MODE)


@dataclass
class CollectConfig:
    """A recording: world, seed, sim duration, driving and bag settings."""

    world: str = 'env1'
    # Seeds the routes, the expert's noise and the sensors; also the world's boxes unless
    # world_seed is set.
    seed: int = 0
    world_seed: Optional[int] = None
    minutes: float = 10.0
    storage: str = 'mcap'
    compression: str = 'none'
    fsync: bool = True
    # Goals: each leg of a route at least this long; dead-end nodes are never goals.
    min_leg_m: float = 8.0
    # Routes reach at least horizon_m ahead (the topology map shows 25 m); the car re-plans
    # pass_goal_m after each goal, keeping the goals still ahead.
    horizon_m: float = 40.0
    pass_goal_m: float = 1.0
    # A new route starts when the car has not moved stall_m in stall_s seconds.
    stall_s: float = 5.0
    stall_m: float = 0.05
    # Sim time between a collision and the respawn (the recording shows the gap).
    restart_gap_s: float = 1.0
    # DAgger: a .pt checkpoint, an .onnx export or 'controller' drives; the expert labels.
    driver: Optional[str] = None
    # Share of route legs (and respawns) the expert drives instead (DAgger's beta).
    driver_mix: float = 0.0
    # Inference threads of a network driver (0 = torch's default).
    driver_threads: int = 1
    # Spawns close before boxes (issue 22, docs/model.md "Box spawns"): this share of the
    # spawns puts the car box_spawn_min_m..box_spawn_max_m before a random box, in its
    # corridor, facing it, anywhere across the corridor; the others use the world's named spawns.
    box_spawn_share: float = 0.0
    box_spawn_min_m: float = 0.8
    box_spawn_max_m: float = 3.0
    # Spawns before a turn onto a box (docs/model.md "Box spawns"): this share of the spawns puts
    # the car box_turn_min_m..box_turn_max_m before a junction, in a corridor crossing or
    # meeting a box's corridor 1-4.5 m from the box, facing the junction; drawn before
    # box_spawn_share.
    box_turn_share: float = 0.0
    box_turn_min_m: float = 2.0
    box_turn_max_m: float = 5.0
    # Each drive ends after this much sim time and the car spawns again (0: only after a
    # collision), so that box spawns recur however well the driver drives.
    respawn_every_s: float = 0.0
    # The safety driver (with driver set): takes the car when the driver strays.
    safety: SafetyDriverConfig = field(default_factory=SafetyDriverConfig)
    topics: CollectTopics = field(default_factory=CollectTopics)
    episode: EpisodeConfig = field(default_factory=_default_episode)
    expert: ExpertConfig = field(default_factory=_default_expert)

    def __post_init__(self):
        if not self.minutes > 0:
            raise ValueError(f'minutes must be > 0, got {self.minutes}')
        if self.storage not in ('mcap', 'sqlite3'):
            raise ValueError(f'storage must be mcap or sqlite3, got {self.storage!r}')
        if not 0 <= self.seed < 2 ** 32:
            raise ValueError(f'seed must be in [0, 2**32), got {self.seed}')
        for name in ('min_leg_m', 'stall_s', 'restart_gap_s', 'horizon_m'):
            if not getattr(self, name) > 0:
                raise ValueError(f'{name} must be > 0, got {getattr(self, name)}')
        if not 0.0 <= self.driver_mix <= 1.0:
            raise ValueError(f'driver_mix must be in [0, 1], got {self.driver_mix}')
        if not 0.0 <= self.box_spawn_share <= 1.0:
            raise ValueError(f'box_spawn_share must be in [0, 1], got {self.box_spawn_share}')
        if not 0.0 <= self.box_turn_share <= 1.0:
            raise ValueError(f'box_turn_share must be in [0, 1], got {self.box_turn_share}')
        if not 0.0 < self.box_turn_min_m <= self.box_turn_max_m:
            raise ValueError('box_turn_min_m and box_turn_max_m must satisfy 0 < min <= max, '
                             f'got {self.box_turn_min_m} and {self.box_turn_max_m}')
        if not 0.0 < self.box_spawn_min_m <= self.box_spawn_max_m:
            raise ValueError('box_spawn_min_m and box_spawn_max_m must satisfy 0 < min <= max, '
                             f'got {self.box_spawn_min_m} and {self.box_spawn_max_m}')
        if self.respawn_every_s < 0:
            raise ValueError(f'respawn_every_s must be >= 0, got {self.respawn_every_s}')
        if self.safety.enabled and self.driver is None:
            raise ValueError('safety.enabled needs a driver: the safety driver watches a '
                             'policy drive (the expert would need no watching)')
        if self.driver_threads < 0:
            raise ValueError(f'driver_threads must be >= 0, got {self.driver_threads}')
        if self.driver is not None:
            if self.driver == 'expert':
                raise ValueError("driver: 'expert' is the default driver; leave driver unset")
            if self.expert.perturb_rate_hz > 0:
                # A perturbation lives in the expert's command: with another driver it would
                # label a swerve the car never made.
                raise ValueError('driver is set: the expert only labels, so its perturbations '
                                 'would be false labels; set expert.perturb_rate_hz: 0')


def load_collect_config(path=None, overrides=None):
    """Defaults, then the YAML at ``path`` (a collect.yaml written beside a bag also works)."""
    cfg = CollectConfig()
    if path is not None:
        data = configio.load_yaml(path)
        if 'config' in data and 'summary' in data:
            data = data['config']  # a recording's collect.yaml: reproduce it
        cfg = configio.merge(CollectConfig, cfg, data)
    if overrides:
        cfg = configio.merge(CollectConfig, cfg, overrides)
    return cfg


class RouteError(RuntimeError):
    """No route could be planned from a pose (a world without usable goals)."""


class GoalChain:
    """Random goal nodes chained into one route that is cut and extended as the car drives.

    Goals are nodes of degree >= 2 (a dead end would force a U-turn); a leg is at least
    ``min_leg_m`` long and never starts back along the edge the previous leg arrived on; the
    first leg from a pose must leave the way the car faces (within 60 deg). ``advance`` keeps
    the route ahead of the car exactly as it was (what the topology map shows does not jump)
    and appends goals until the route reaches ``horizon_m`` past the next goal.
    """

    def __init__(self, graph, rng, *, min_leg_m, horizon_m):
        self.graph = graph
        self.rng = rng
        self.min_leg_m = float(min_leg_m)
        self.horizon_m = float(horizon_m)
        degree = np.zeros(graph.num_nodes, dtype=int)
        for i, j in graph.edges:
            degree[i] += 1
            degree[j] += 1
        self.candidates = np.flatnonzero(degree >= 2)
        if self.candidates.size == 0:
            raise RouteError('the road graph has no node of degree >= 2 to use as a goal')
        self.goals = []
        self.goal_s = []      # arc length of each goal on the current route
        self._points = None
        self._previous = None  # the node before the last goal (no U-turn there)

    def start(self, pose):
        """Return a new Route from ``pose``; the queue restarts."""
        yaw = float(pose[2])
        heading = np.array([np.cos(yaw), np.sin(yaw)])
        for g in (int(g) for g in self.rng.permutation(self.candidates)):
            try:
                leg = self.graph.route(pose, g)
            except ValueError:
                continue
            probe = leg.point_at(min(0.5, leg.length)) - leg.point_at(0.0)
            if leg.length < self.min_leg_m or probe @ heading < 0.5 * np.hypot(*probe):
                continue
            break
        else:
            raise RouteError(f'no goal at least {self.min_leg_m} m ahead of pose '
                             f'({float(pose[0]):.2f}, {float(pose[1]):.2f}, '
                             f'{np.rad2deg(yaw):.0f} deg)')
        path = list(leg.node_path)
        if len(path) >= 2:
            self._previous = path[-2]
        else:
            edge = self.graph.edges[self.graph.project(pose).edge]
            self._previous = int(edge[0] if edge[1] == path[-1] else edge[1])
        self.goals, self.goal_s = [g], [leg.length]
        self._points = leg.points
        return self._extend()

    def advance(self, route, s):
        """Return ``route`` from arc length ``s`` on (past the first goal), extended."""
        self.goals.pop(0)
        self.goal_s = [g - s for g in self.goal_s[1:]]
        self._points = route.between(s, route.length)
        return self._extend()

    def _extend(self):
        length = float(np.sum(np.hypot(*np.diff(self._points, axis=0).T)))
        points = [self._points]
        # Always horizon_m past the first goal: when the car re-plans there, the route it sees
        # ahead is already planned.
        while length - self.goal_s[0] < self.horizon_m:
            here = self.goals[-1]
            for g in (int(g) for g in self.rng.permutation(self.candidates)):
                if g == here:
                    continue
                p, d = self.graph.shortest_path(here, g)
                if d >= self.min_leg_m and p[1] != self._previous:
                    break
            else:
                break  # nowhere to go on from here: the car stops at the last goal
            points.append(self.graph.nodes[p[1:]])
            self._previous = p[-2]
            length += d
            self.goals.append(g)
            self.goal_s.append(length)
        self._points = np.vstack(points)
        return Route(self._points, goal=self.goals[-1])


@dataclass
class CollectSummary:
    """What a recording holds and how fast it was made."""

    frames: int = 0
    scans: int = 0
    sim_s: float = 0.0
    wall_s: float = 0.0
    frames_per_wall_s: float = 0.0
    distance_m: float = 0.0
    goals: int = 0
    collisions: int = 0
    stalls: int = 0
    # Spawns before a box or a turn onto one (box_spawn_share, box_turn_share) and drives ended
    # by respawn_every_s.
    box_spawns: int = 0
    respawns: int = 0
    perturbed_frames: int = 0
    # Frames the driver drove (DAgger); the rest the expert drove.
    driver_frames: int = 0
    # The safety driver's takeovers, by what set them off, and the frames it drove.
    takeovers: int = 0
    takeover_reasons: dict = field(default_factory=dict)
    takeover_frames: int = 0
    # Collisions while the driver (not the safety driver) had the car.
    driver_collisions: int = 0
    tasks: dict = field(default_factory=dict)
    bag_bytes: int = 0
    complete: bool = False


class _Recording:
    """The bag and the message builders, one call per recorded item."""

    def __init__(self, writer, topics, *, driven=False, safety=False):
        self.w = writer
        self.t = topics
        self.driven = bool(driven)
        self.safety = bool(safety)
        self.bool_type = bagmsg.typestore().types[BOOL]
        # Each recorded with the QoS kind of the car's topic of its role.
        kind = stack_topics.QOS
        specs = [(topics.camera, bagmsg.IMAGE, kind[stack_topics.CAMERA]),
                 (topics.scan, bagmsg.LASER_SCAN, kind[stack_topics.SCAN]),
                 (topics.pose, bagmsg.POSE_STAMPED, kind[stack_topics.POSE]),
                 (topics.topology_map, bagmsg.IMAGE, kind[stack_topics.MAP]),
                 (topics.command, bagmsg.TWIST_STAMPED, kind[stack_topics.RC_COMMAND]),
                 (topics.task, bagmsg.STRING, kind[stack_topics.SIM_TASK]),
                 (topics.perturbing, BOOL, kind[stack_topics.SIM_PERTURBING])]
        if self.driven:
            specs.append((topics.driven, bagmsg.TWIST_STAMPED, kind[stack_topics.SIM_DRIVEN]))
        if self.safety:
            specs += [(topics.monet_command, bagmsg.TWIST_STAMPED, kind[stack_topics.COMMAND]),
                      (topics.vehicle_mode, bagmsg.STRING, kind[stack_topics.VEHICLE_MODE])]
        for name, msgtype, qos in specs:
            writer.add_topic(name, msgtype, qos)

    def frame(self, stamp, obs, steering, throttle, perturbing, driven=None, monet=None,
              mode=None):
        t, w = self.t, self.w
        w.write(t.camera, stamp, bagmsg.numpy_to_image(obs.camera, stamp_ns=stamp,
                                                       frame_id='camera'))
        w.write(t.topology_map, stamp, bagmsg.numpy_to_image(obs.topology_map, stamp_ns=stamp,
                                                             frame_id='base_link'))
        w.write(t.task, stamp, bagmsg.string_to_msg(obs.task))
        w.write(t.perturbing, stamp, self.bool_type(data=bool(perturbing)))
        # Stamped with the frame it was computed from: the command in effect from then on.
        w.write(t.command, stamp, bagmsg.command_to_msg(steering, throttle, stamp_ns=stamp))
        if self.driven:
            w.write(t.driven, stamp, bagmsg.command_to_msg(*driven, stamp_ns=stamp))
        if self.safety:
            w.write(t.monet_command, stamp, bagmsg.command_to_msg(*monet, stamp_ns=stamp))
            w.write(t.vehicle_mode, stamp, bagmsg.string_to_msg(mode))

    def scan(self, stamp, scan, pose):
        t, w = self.t, self.w
        w.write(t.scan, stamp, bagmsg.scan_to_msg(
            scan.ranges, angle_min=scan.angle_min, angle_increment=scan.angle_increment,
            range_min=scan.range_min, range_max=scan.range_max, stamp_ns=stamp,
            frame_id='laser', scan_time=scan.scan_time))
        w.write(t.pose, stamp, bagmsg.pose_to_msg(pose[0], pose[1], pose[2], stamp_ns=stamp,
                                                  frame_id='map'))


def collect(cfg, out, *, log=None):
    """Record ``cfg.minutes`` of sim time into a new bag directory ``out``; return a summary.

    Raises BagError if ``out`` exists or cannot be written, WorldError / RouteError for a world
    that cannot be driven. If recording stops early (an error, Ctrl-C) the bag is still closed,
    so it is readable, and its collect.yaml says ``complete: false``.
    """
    log = log or (lambda text: None)
    out = pathlib.Path(out)
    world_seed = cfg.seed if cfg.world_seed is None else cfg.world_seed
    world = load_world(cfg.world, world_seed)
    refuse_evaluation_world(cfg.world, world)
    spawns = [world.spawn_pose(name) for name in sorted(world.spawns)]
    if not spawns:
        raise RouteError(f'world {world.name!r} has no spawn poses')
    summary = CollectSummary()
    writer = BagWriter(out, config=WriterConfig(storage=cfg.storage, fsync=cfg.fsync,
                                                compression=cfg.compression))
    writer.open()  # refuses an existing path before anything is written there
    started = time.monotonic()
    try:
        try:
            rec = _Recording(writer, cfg.topics, driven=cfg.driver is not None,
                             safety=cfg.safety.enabled)
            _record(cfg, world, spawns, rec, summary, log, started)
        finally:
            # What was written is a valid recording even when the loop stopped early.
            writer.close()
        summary.complete = True
    finally:
        summary.distance_m = round(summary.distance_m, 3)
        summary.wall_s = round(time.monotonic() - started, 3)
        summary.frames_per_wall_s = round(summary.frames / max(summary.wall_s, 1e-9), 2)
        summary.bag_bytes = sum(p.stat().st_size for p in out.iterdir() if p.is_file())
        write_recording_file(out, cfg, world, world_seed, summary)
    return summary


def _record(cfg, world, spawns, rec, summary, log, started):
    """Drive and record for ``collect``: routes, cars, re-plans, respawns."""
    graph = world.road_graph()
    # Independent streams for routes, the expert and the sensors, all from one seed.
    route_rng = np.random.default_rng([cfg.seed, 1])
    chain = GoalChain(graph, route_rng, min_leg_m=cfg.min_leg_m, horizon_m=cfg.horizon_m)
    hz = cfg.episode.control_hz
    total_frames = int(round(cfg.minutes * 60.0 * hz))
    log_every = max(1, int(round(60 * hz)))

    def tick():
        if summary.frames % log_every == 0:
            log(f'{summary.frames}/{total_frames} frames, '
                f'{time.monotonic() - started:.0f} s wall')

    driver_factory = _driver_factory(cfg)
    safety = None
    if cfg.safety.enabled:
        safety = SafetyDriver(cfg.safety, world, cfg.episode.vehicle)
        summary.takeover_reasons = dict(safety.reasons)
    # Its own stream: who drives each leg does not change the routes of the same seed.
    mix_rng = np.random.default_rng([cfg.seed, 4])
    offset = 0
    # Box spawns draw from a stream of their own: without them the routes are as they were.
    spawn_rng = np.random.default_rng([cfg.seed, 6])

    def spawn():
        if cfg.box_turn_share > 0 and spawn_rng.random() < cfg.box_turn_share:
            pose = turn_box_spawn(world, spawn_rng, cfg.box_turn_min_m, cfg.box_turn_max_m)
            if pose is not None:
                summary.box_spawns += 1
                return pose
        if cfg.box_spawn_share > 0 and spawn_rng.random() < cfg.box_spawn_share:
            pose = box_spawn(world, spawn_rng, cfg.box_spawn_min_m, cfg.box_spawn_max_m)
            if pose is not None:
                summary.box_spawns += 1
                return pose
        return spawns[int(route_rng.integers(len(spawns)))]
    every = int(round(cfg.respawn_every_s * hz))
    pose = spawn()
    respawn_frame = summary.frames + every if every else None
    route = expert = state = None  # state: (speed, steering) kept across a re-plan
    plans = 0
    while summary.frames < total_frames:
        if route is None:
            try:
                route = chain.start(pose)
            except RouteError:
                # Nowhere to go from here (stalled facing a wall): start over at a spawn.
                pose = spawns[int(route_rng.integers(len(spawns)))]
                route = chain.start(pose)
                respawn_frame = summary.frames + every if every else None
        car = SimCar(world, route, start_pose=pose, cfg=cfg.episode,
                     seed=int(np.random.SeedSequence([cfg.seed, 2, plans]).generate_state(1)[0]))
        plans += 1
        if expert is None:
            expert = Expert(world, cfg=cfg.expert, vehicle_cfg=car.vehicle.cfg,
                            seed=[cfg.seed, 3, summary.collisions])
        if state is not None:
            # Re-planning is not a stop: the car keeps its speed and steering.
            car.vehicle.speed, car.vehicle.steering_angle = state
        driver = None
        if driver_factory is not None and not mix_rng.random() < cfg.driver_mix:
            driver = driver_factory(car, int(np.random.SeedSequence(
                [cfg.seed, 5, plans]).generate_state(1)[0]))
        outcome = _drive(car, expert, rec, offset, total_frames, summary, cfg, tick,
                         switch_s=chain.goal_s[0] + cfg.pass_goal_m, driver=driver,
                         respawn_frame=respawn_frame, safety=safety)
        offset += car.stamp_ns
        summary.sim_s = offset / _NS
        summary.distance_m += float(car.distance)
        state = None
        if outcome in ('collision', 'respawn'):
            summary.collisions += int(outcome == 'collision')
            summary.respawns += int(outcome == 'respawn')
            offset += int(round(cfg.restart_gap_s * _NS))
            pose = spawn()
            respawn_frame = summary.frames + every if every else None
            route = expert = None
            if safety is not None:
                safety.reset()
            if outcome == 'collision':
                log(f'collision at t={summary.sim_s:.1f} s; respawning')
        elif outcome == 'switch':
            summary.goals += 1
            route = chain.advance(route, car.progress.s)
            pose = car.pose
            state = (float(car.vehicle.speed), float(car.vehicle.steering_angle))
        elif outcome == 'stall':
            summary.stalls += 1
            route = None
            pose = car.pose


def _centre_line(corridor):
    """Return (start, unit, length) of a corridor's centre line, or None for a zero length."""
    a, b = np.asarray(corridor.start, dtype=float), np.asarray(corridor.end, dtype=float)
    length = float(np.hypot(*(b - a)))
    return None if length <= 0 else (a, (b - a) / length, length)


def _box_corridor(box, corridors):
    """Return (start, unit, along, width, length, corridor) of the box's nearest centre line."""
    centre = np.array([box.x, box.y])
    best = None
    for c in corridors:
        line = _centre_line(c)
        if line is None:
            continue
        a, u, length = line
        rel = centre - a
        along = float(rel @ u)
        across = float(u[0] * rel[1] - u[1] * rel[0])
        if -0.5 <= along <= length + 0.5 and abs(across) <= c.width / 2:
            if best is None or abs(across) < best[0]:
                best = (abs(across), a, u, along, float(c.width), length, c)
    return None if best is None else best[1:]


def _pose_on_line(world, rng, origin, unit, at, sign, lateral):
    """Return the pose ``at`` m along a centre line and ``lateral`` m across, facing ``sign``.

    Its yaw is the line's (``sign`` -1: the other way) within about 6 deg; None where the pose
    is not free or collides.
    """
    normal = np.array([-unit[1], unit[0]])
    xy = origin + unit * at + normal * lateral
    yaw = float(np.arctan2(sign * unit[1], sign * unit[0]) + rng.normal(0.0, 0.05))
    pose = np.array([xy[0], xy[1], yaw])
    if world.is_free(xy[None, :])[0] and not world.collides(pose):
        return pose
    return None


# A box "just after a turn": 1-4.5 m from the junction along its corridor (val1's and
# heldout2's turn-then-box scenarios put it 2.2-2.5 m past the corner).
TURN_BOX_M = (1.0, 4.5)


def turn_box_spawn(world, rng, min_m, max_m, *, tries=30):
    """Return a pose min_m..max_m before a junction onto a box's corridor, facing it; or None.

    The junction is where another corridor's centre line crosses or meets the box's corridor's
    (within 0.5 m of both segments' ends), 1-4.5 m from the box along its corridor (TURN_BOX_M).
    The car stands on that other corridor, on either side of the junction that it reaches,
    at a random offset across it (up to half of the room to its walls), facing the junction (yaw
    within about 6 deg), clear of walls and boxes: through the junction the route may turn
    towards the box or away from it.
    """
    boxes = world.boxes
    corridors = world.description.corridors
    if not boxes or not corridors:
        return None
    for _ in range(tries):
        box = boxes[int(rng.integers(len(boxes)))]
        found = _box_corridor(box, corridors)
        if found is None:
            continue
        a, u, along, _, home_length, home = found
        options = []
        for k in corridors:
            line = None if k is home else _centre_line(k)
            if line is None:
                continue
            p, v, length = line
            cross = float(u[0] * v[1] - u[1] * v[0])
            if abs(cross) < 0.5:          # (nearly) parallel: no junction
                continue
            rel = p - a
            t = float((rel[0] * v[1] - rel[1] * v[0]) / cross)   # along the box's corridor
            s = float((rel[0] * u[1] - rel[1] * u[0]) / cross)   # along k
            near = TURN_BOX_M[0] <= abs(along - t) <= TURN_BOX_M[1]
            on_both = -0.5 <= t <= home_length + 0.5 and -0.5 <= s <= length + 0.5
            if not (near and on_both):
                continue
            options.append((p, v, s, length, float(k.width)))
        if not options:
            continue
        p, v, s, length, width = options[int(rng.integers(len(options)))]
        sides = [sign for sign in (1.0, -1.0) if 0.0 <= s - sign * min_m <= length]
        if not sides:
            continue
        sign = sides[int(rng.integers(len(sides)))]
        room = (s if sign > 0 else length - s)
        d = float(rng.uniform(min_m, min(max_m, room)))
        lateral = float(rng.uniform(-0.5, 0.5)) * max(0.0, width / 2 - 0.3)
        pose = _pose_on_line(world, rng, p, v, s - sign * d, sign, lateral)
        if pose is not None:
            return pose
    return None


def box_spawn(world, rng, min_m, max_m, *, tries=30):
    """Return a pose min_m..max_m before a random box of ``world``, facing it; None if none fits.

    The box's corridor is the one whose centre line it stands nearest; the car stands on that
    line's direction, at a random distance before the box and a random offset across the
    corridor (0.3 m from each wall), facing along the corridor towards it (yaw within about
    6 deg), clear of walls and boxes.
    """
    boxes = world.boxes
    corridors = world.description.corridors
    if not boxes or not corridors:
        return None
    for _ in range(tries):
        found = _box_corridor(boxes[int(rng.integers(len(boxes)))], corridors)
        if found is None:
            continue
        a, u, along, width, _, _ = found
        sign = 1.0 if rng.random() < 0.5 else -1.0
        d = float(rng.uniform(min_m, max_m))
        lateral = float(rng.uniform(-1.0, 1.0)) * max(0.0, width / 2 - 0.3)
        pose = _pose_on_line(world, rng, a, u, along - sign * d, sign, lateral)
        if pose is not None:
            return pose
    return None


def _driver_factory(cfg):
    """Return ``factory(car, seed) -> policy`` of ``cfg.driver``, or None for the expert."""
    if cfg.driver is None:
        return None
    from monet_ros.sim.evaluate import policy_factory_for
    return policy_factory_for(cfg.driver, num_threads=cfg.driver_threads)[0]


def _drive(car, expert, rec, offset, total_frames, summary, cfg, tick, *, switch_s,
           driver=None, respawn_frame=None, safety=None):
    """Drive one route until the first goal is passed, a stall or collision, or time is up.

    With ``driver`` (DAgger) the expert's command is recorded as the label and the driver's
    is executed; with ``safety`` too, the expert's is executed while the safety driver has the
    car. At frame ``respawn_frame`` the drive ends ('respawn': respawn_every_s).
    """
    hz = cfg.episode.control_hz
    stall_frames = max(1, int(round(cfg.stall_s * hz)))
    history = []

    def on_scan(stamp, scan):
        rec.scan(offset + stamp, scan, car.vehicle.pose)
        summary.scans += 1

    while summary.frames < total_frames:
        obs = car.observe()
        steering, throttle = expert.act(obs)
        executed = (steering, throttle) if driver is None else driver.act(obs)
        monet, mode, taken = executed, None, False
        if safety is not None and driver is not None:
            taken = safety.update((offset + obs.stamp_ns) / _NS, obs.pose, obs.speed,
                                  car.vehicle.steering_angle, float(car.distance),
                                  expert.geometry(obs.route), obs.route_s,
                                  abs(executed[0] - steering))
            if taken:
                executed = (steering, throttle)
            mode = OVERRIDE_MODE if taken else MONET_MODE
        rec.frame(offset + obs.stamp_ns, obs, steering, throttle, expert.perturbing,
                  driven=executed, monet=monet, mode=mode)
        steering, throttle = executed
        summary.driver_frames += int(driver is not None and not taken)
        summary.takeover_frames += int(taken)
        if taken:   # the counts change only on a takeover's first frame
            summary.takeovers = safety.takeovers
            summary.takeover_reasons = dict(safety.reasons)
        summary.frames += 1
        summary.perturbed_frames += int(expert.perturbing)
        summary.tasks[obs.task] = summary.tasks.get(obs.task, 0) + 1
        tick()
        if car.step(steering, throttle, on_scan=on_scan):
            summary.driver_collisions += int(driver is not None and not taken)
            return 'collision'
        if respawn_frame is not None and summary.frames >= respawn_frame:
            return 'respawn'
        # Only a goal with another after it: at the last one the car stops (then stalls).
        if car.progress.s > switch_s and car.route.length - car.progress.s > 1.0:
            return 'switch'
        history.append(car.distance)
        if len(history) > stall_frames:
            history.pop(0)
            if history[-1] - history[0] < cfg.stall_m:
                return 'stall'
    return 'time'


def _world_path(name_or_path):
    # As load_world resolves it: the recording names the exact description it was driven in.
    text = str(name_or_path)
    path = pathlib.Path(text)
    if not (text.endswith(('.yaml', '.yml')) or '/' in text):
        path = WORLDS_DIR / f'{text}.yaml'
    return path


def _world_file(name_or_path):
    path = _world_path(name_or_path)
    return {'file': str(path.resolve()),
            'sha256': file_sha256(path)}


def _layout(world):
    """Return the corridors of a world as a set of (start, end, width), whatever their names."""
    return {(tuple(round(float(v), 6) for v in c.start), tuple(round(float(v), 6) for v in c.end),
             round(float(c.width), 6)) for c in world.description.corridors}


def refuse_evaluation_world(name_or_path, world):
    """Raise WorldError (one line) if ``world`` is an evaluation world collect must not record.

    The evaluation worlds are world.EVALUATION_WORLDS less COLLECT_ALLOWED_EVALUATION_WORLDS
    (heldout: held-out frames for the study's analysis, no run trains on them). A world is one
    of them by name, by file, or by layout: a copy with another name or other boxes (as
    tools/reference_worlds copies env1 and env2) is refused too.
    """
    path = _world_path(name_or_path).resolve()
    layout = None
    for name in EVALUATION_WORLDS:
        if name in COLLECT_ALLOWED_EVALUATION_WORLDS:
            continue
        shipped = WORLDS_DIR / f'{name}.yaml'
        same = world.name == name or path == shipped.resolve()
        copy = False
        if not same and shipped.exists():
            layout = _layout(world) if layout is None else layout
            copy = _layout(load_world(shipped)) == layout
        if same or copy:
            what = ('an evaluation world' if str(name_or_path) == name
                    else f'{"a copy of " if copy else ""}the evaluation world {name!r}')
            raise WorldError(f'world {str(name_or_path)!r} is {what} (EVALUATION_WORLDS in '
                             f'monet_ros/sim/world.py), never recorded for training; collect '
                             f'in env1, env2 or another training world')


def write_recording_file(out, cfg, world, world_seed, summary):
    """Write collect.yaml (resolved config, world, summary) beside the bag's metadata.yaml."""
    data = {
        'note': 'written by monet-ros collect; reproduce with: monet-ros collect --config '
                'THIS_FILE --out NEW_BAG',
        'world': {'name': world.name, 'seed': int(world_seed), 'boxes': len(world.boxes),
                  **_world_file(cfg.world)},
        'config': configio.to_dict(cfg),
        'summary': configio.to_dict(summary),
        'python': sys.version.split()[0],
    }
    path = pathlib.Path(out) / RECORDING_FILE
    with open(path, 'w', encoding='utf-8') as f:
        yaml.safe_dump(data, f, sort_keys=False)
    return path
