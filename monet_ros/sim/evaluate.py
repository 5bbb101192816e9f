"""Closed-loop evaluation without ROS: run a policy over scripted scenarios, success per task.

``evaluate(policy_factory, world, scenarios, seed)`` drives one fresh policy per scenario in a
SimCar and judges each episode: ``success`` (goal region reached in time), ``collision``,
``off_route`` (farther than the scenario's limit from the route), ``timeout``, or
``invalid_action`` (a non-finite command). ``monet-ros evaluate`` is its command line.
A policy factory is ``factory(car, seed) -> policy``; a policy has ``act(observation)``:
the expert, a trained network (NetworkDriver) or the conventional controller, localised from
the scan (ControllerDriver, docs/control.md).
"""
import dataclasses
from dataclasses import asdict, dataclass
import json
import pathlib
import sys
import time
from typing import List

import numpy as np

# The outcome rules live in sim/judge.py (the sim node's scenario mode judges with them too);
# ScenarioResult and OUTCOMES stay importable from here.
from monet_ros.sim.judge import OUTCOMES, ScenarioJudge, ScenarioResult
from monet_ros.sim.tasks import TASKS


@dataclass
class EvaluationResults:
    """Per-scenario outcomes and per-task success counts of one evaluation run."""

    world: str
    seed: int
    policy: str
    scenarios: List[ScenarioResult]
    wall_time_s: float = 0.0
    sim_steps: int = 0
    # The camera noise it ran with (sensor_fields): zeros for the noiseless default.
    sensor: dict = dataclasses.field(default_factory=lambda: sensor_fields(None))

    def per_task(self):
        """{task: {'success': k, 'total': n, 'rate': k / n or None}} in TASKS order + 'all'."""
        out = {}
        for task in (*TASKS, 'all'):
            rows = [r for r in self.scenarios if task in ('all', r.task)]
            k = sum(r.success for r in rows)
            out[task] = {'success': k, 'total': len(rows),
                         'rate': (k / len(rows)) if rows else None}
        return out

    def outcome_counts(self):
        """{outcome: count} over all scenarios."""
        return {o: sum(r.outcome == o for r in self.scenarios) for o in OUTCOMES}

    def to_dict(self):
        """Plain JSON-safe dict (per-scenario rows, per-task table, outcome counts)."""
        return {'world': self.world, 'seed': self.seed, 'policy': self.policy,
                'per_task': self.per_task(), 'outcomes': self.outcome_counts(),
                'wall_time_s': self.wall_time_s, 'sim_steps': self.sim_steps,
                'sensor': dict(self.sensor),
                'scenarios': [asdict(r) for r in self.scenarios]}

    def table(self):
        """Human-readable per-task table followed by the per-scenario rows."""
        lines = [f'world {self.world}, policy {self.policy}, seed {self.seed}'
                 f'{sensor_words(self.sensor)}',
                 f'{"task":<6}{"success":>9}{"total":>7}{"rate":>7}']
        for task, row in self.per_task().items():
            rate = '-' if row['rate'] is None else f'{row["rate"]:.2f}'
            lines.append(f'{task:<6}{row["success"]:>9}{row["total"]:>7}{rate:>7}')
        lines.append('')
        lines.append(f'{"scenario":<28}{"task":<5}{"outcome":<15}{"time s":>8}{"dist m":>8}'
                     f'{"goal m":>8}{"max dev":>8}')
        for r in self.scenarios:
            lines.append(f'{r.name:<28}{r.task:<5}{r.outcome:<15}{r.time_s:>8.1f}'
                         f'{r.distance_m:>8.1f}{r.goal_m:>8.1f}{r.max_deviation_m:>8.2f}')
        return '\n'.join(lines)


# Camera noise for an evaluation whose seed matters (docs/model.md, "Evaluation seeds"):
# the simulated camera is noiseless by default, and MoNet reads no LiDAR, so without these two
# every evaluation seed drives MoNet the same way. They are chosen from the sensor, not from
# results: about 2 grey levels of read noise in the D435i's 8-bit IR stream and 5% frame-to-frame
# gain from its auto exposure.
SENSOR_NOISE = {'noise_std': 2.0, 'brightness_jitter': 0.05}


def episode_config_for(camera_noise=0.0, brightness_jitter=0.0):
    """Return the EpisodeConfig of an evaluation with this camera noise (None: the default)."""
    if camera_noise < 0 or brightness_jitter < 0:
        raise ValueError(f'camera noise {camera_noise} and brightness jitter '
                         f'{brightness_jitter} must be >= 0')
    if not camera_noise and not brightness_jitter:
        return None
    from monet_ros.sim.camera import CameraConfig
    from monet_ros.sim.episode import EpisodeConfig
    return EpisodeConfig(camera=CameraConfig(noise_std=float(camera_noise),
                                             brightness_jitter=float(brightness_jitter)))


def sensor_fields(cfg):
    """Return the camera noise of an EpisodeConfig (None: the default) as a dict."""
    camera = getattr(cfg, 'camera', None)
    return {'noise_std': float(getattr(camera, 'noise_std', 0.0)),
            'brightness_jitter': float(getattr(camera, 'brightness_jitter', 0.0))}


def sensor_words(sensor):
    """Return ', camera noise 2, brightness jitter 0.05' for a noisy camera, '' for none."""
    if not sensor or not any(sensor.values()):
        return ''
    return (f', camera noise {sensor["noise_std"]:g}, brightness jitter '
            f'{sensor["brightness_jitter"]:g}')


def add_sensor_arguments(parser):
    """Register --sensor-noise, --camera-noise and --brightness-jitter on ``parser``."""
    parser.add_argument('--sensor-noise', action='store_true',
                        help=f"camera noise as the car's camera has it: grey-level noise "
                             f'{SENSOR_NOISE["noise_std"]:g} and brightness jitter '
                             f'{SENSOR_NOISE["brightness_jitter"]:g}, so each seed sees other '
                             f'frames (default: a noiseless camera, every seed the same drive)')
    parser.add_argument('--camera-noise', type=float, default=None, metavar='STD',
                        help='Gaussian camera noise in grey levels (overrides --sensor-noise)')
    parser.add_argument('--brightness-jitter', type=float, default=None, metavar='SIGMA',
                        help='per-frame log-gain jitter (overrides --sensor-noise)')


def sensor_config_from(args):
    """Return the EpisodeConfig the sensor arguments ask for (None: the default); ValueError."""
    base = SENSOR_NOISE if getattr(args, 'sensor_noise', False) else {}
    noise = args.camera_noise if args.camera_noise is not None else base.get('noise_std', 0.0)
    jitter = (args.brightness_jitter if args.brightness_jitter is not None
              else base.get('brightness_jitter', 0.0))
    return episode_config_for(noise, jitter)


def scenario_seed(seed, index):
    """Return the seed of scenario ``index`` in a run seeded ``seed`` (independent streams)."""
    return int(np.random.SeedSequence([int(seed), int(index)]).generate_state(1)[0])


def run_scenario(policy_factory, scenario, seed=0, *, cfg=None, record_labels=True):
    """Drive one scenario to its end with a fresh policy; return its ScenarioResult."""
    from monet_ros.sim.episode import SimCar
    car = SimCar(scenario.world, scenario.route, start_pose=scenario.start_pose, cfg=cfg,
                 seed=seed)
    policy = policy_factory(car, seed)
    judge = ScenarioJudge.for_episode(scenario, car.cfg,
                                      labeler=car.labeler if record_labels else None)
    while not judge.done:
        judge.observe()
        steering, throttle = policy.act(car.observe())
        if judge.command(steering, throttle):
            break
        collided = car.step(steering, throttle)
        # SimCar tracks the route anchor with the judge's window: its projection is reused.
        judge.update(car.pose, collided=collided, time_s=car.time_s, progress=car.progress)
    return judge.result(pose=car.pose, time_s=car.time_s, distance_m=car.distance)


def evaluate(policy_factory, world, scenarios, seed=0, *, cfg=None, policy_name='policy',
             progress=None):
    """Run ``policy_factory`` over ``scenarios`` and collect the results.

    ``scenarios`` is a list of built Scenario objects (each carries its own copy of the world
    with the scenario's boxes), or a scenario file name or path, built here in ``world`` (a
    World or a world name) with ``seed``. ``progress(result)`` is called after each scenario.
    """
    if isinstance(scenarios, (str, pathlib.Path)):
        from monet_ros.sim.scenarios import load_scenarios
        from monet_ros.sim.world import load_world
        if not hasattr(world, 'name'):
            world = load_world(world, seed)
        scenarios = load_scenarios(scenarios, world, seed)
    world_name = getattr(world, 'name', str(world))
    for sc in scenarios:
        if sc.world.name != world_name:
            raise ValueError(f'scenario {sc.name!r} is built in world {sc.world.name!r}, '
                             f'not {world_name!r}')
    rows = []
    total_steps = 0
    t0 = time.perf_counter()
    for k, sc in enumerate(scenarios):
        result = run_scenario(policy_factory, sc, scenario_seed(seed, k), cfg=cfg)
        rows.append(result)
        total_steps += result.steps
        if progress is not None:
            progress(result)
    return EvaluationResults(world=world_name, seed=int(seed), policy=policy_name,
                             scenarios=rows, wall_time_s=time.perf_counter() - t0,
                             sim_steps=total_steps, sensor=sensor_fields(cfg))


# ----- learnt policies -------------------------------------------------------------------------
class NetworkDriver:
    """A trained network as a closed-loop policy, through the car's own inference path.

    Wraps a ``model.inference.Policy`` (the class the monet node drives with: same
    preprocessing, same torch or ONNX Runtime runner), so the offline evaluator and the car
    run one code path. ``act(obs)`` returns (steering, throttle). With ``keep_trace`` every
    step's latent decision and action are kept in ``trace`` (for timelines and the study).
    """

    def __init__(self, policy, *, keep_trace=False):
        self.policy = policy
        self.keep_trace = bool(keep_trace)
        self.trace = []

    def act(self, obs):
        """Run the network on the observation's raw camera frame and topology map."""
        out = self.policy(obs.camera, obs.topology_map)
        if self.keep_trace:
            self.trace.append({'time_s': float(obs.stamp_ns) * 1e-9,
                               'task': obs.task, 'action': out.action.copy(),
                               'latent_decision': None if out.latent_decision is None
                               else out.latent_decision.copy()})
        return out.steering, out.throttle


# ----- the conventional controller --------------------------------------------------------
class ControllerDriver:
    """The conventional controller as a closed-loop policy, with what the car itself has.

    The pose comes from the project's localiser (navigation.localisation.ScanLocaliser, the
    pose node's core) matching ``obs.scan`` against ``occupancy_map`` (the world's walls, no
    boxes, as ``up sim`` exports it for scenarios), started at ``start_pose`` as ``up sim``
    starts pose; the speed is the forward speed between the last two localised poses (what
    the pose node's /localization/odometry carries: the car has no wheel odometry) and the
    route ``obs.route``, the one the topology_map node plans on the road graph. It never reads
    ``obs.pose`` or the world.

    ``motion`` is the localiser's motion hint:

    - ``'command'`` (default): dead reckoning from the car's own last commands
      (navigation.localisation.CommandMotion: the commanded speed through the drive's lag, on
      the commanded steering's arc), what the pose node does with ``motion_command_topic``;
    - ``'none'``: constant-velocity prediction, the pose node without that topic. Along a
      corridor with no feature in range that velocity is never corrected (docs/control.md);
    - ``'wheel'``: a car with wheel encoders, which this car is not: the speed is
      ``obs.speed`` and the hint the wheel speed (mean of the last two) over the step on the
      arc of the last command's curvature.

    In the hybrid, the command that drove the car may be MoNet's: ``driven(steering,
    throttle)`` after ``act`` replaces the controller's own command as the one that drives the
    car until the next step. With ``keep_trace`` every step's localised and true pose, the
    speed given to the controller and the controller's status are kept in ``trace`` (for
    tests and docs/control.md's figures).
    """

    MOTIONS = ('command', 'none', 'wheel')

    def __init__(self, occupancy_map, start_pose, *, config=None, localisation=None,
                 motion='command', command_motion=None, keep_trace=False):
        from monet_ros.control.controller import Controller
        from monet_ros.navigation.localisation import CommandMotion, ScanLocaliser
        if motion not in self.MOTIONS:
            raise ValueError(f'motion must be one of {self.MOTIONS}, got {motion!r}')
        self.localiser = ScanLocaliser(occupancy_map, config=localisation,
                                       initial_pose=start_pose)
        self.controller = Controller(config)
        self.motion = motion
        self.command_motion = CommandMotion(command_motion) if motion == 'command' else None
        self.keep_trace = bool(keep_trace)
        self.trace = []
        self._last = None   # (stamp_ns, speed, commanded curvature) of the previous step
        self._last_pose = None  # (stamp_ns, localised pose) of the previous step
        self._stamp_ns = None   # stamp of the step whose command drives the car now

    def _motion(self, obs):
        if self.command_motion is not None:
            return self.command_motion.advance(obs.stamp_ns * 1e-9)
        if self.motion != 'wheel' or self._last is None:
            return None
        stamp_ns, speed, curvature = self._last
        ds = 0.5 * (speed + float(obs.speed)) * (obs.stamp_ns - stamp_ns) * 1e-9
        turn = ds * curvature
        if abs(turn) < 1e-9:
            return (ds, 0.0, 0.0)
        radius = 1.0 / curvature
        return (radius * np.sin(turn), radius * (1.0 - np.cos(turn)), turn)

    def act(self, obs):
        """Localise on the observation's scan, then run the controller on it."""
        scan = obs.scan
        located = self.localiser.update(scan.ranges, scan.angle_min, scan.angle_increment,
                                        range_min=scan.range_min, range_max=scan.range_max,
                                        motion=self._motion(obs), stamp=obs.stamp_ns * 1e-9)
        if self.motion == 'wheel':
            speed = float(obs.speed)
        else:
            speed = self._pose_speed(obs.stamp_ns, located.pose)
        command = self.controller.act(located.pose, speed, obs.route, scan.ranges,
                                      scan.angles)
        self._last = (obs.stamp_ns, speed, self.controller.status.curvature)
        self._stamp_ns = obs.stamp_ns
        if self.command_motion is not None:
            self.command_motion.command(obs.stamp_ns * 1e-9, *command)
        if self.keep_trace:
            self.trace.append({'time_s': obs.stamp_ns * 1e-9, 'pose': located.pose.copy(),
                               'true_pose': obs.pose.copy(), 'speed': speed,
                               'status': self.controller.status})
        return command

    def driven(self, steering, throttle):
        """Take (steering, throttle) as the command that drives the car from the last step on.

        For a caller that drove another command than ``act`` returned (the hybrid's arbiter).
        """
        if self._stamp_ns is None:
            raise RuntimeError('driven() before the first act()')
        if self.command_motion is not None:
            self.command_motion.command(self._stamp_ns * 1e-9, steering, throttle)
        if self._last is not None:
            from monet_ros.control.pure_pursuit import steering_to_curvature
            cfg = self.controller.config
            self._last = (self._last[0], self._last[1], steering_to_curvature(
                float(steering), wheelbase_m=cfg.wheelbase_m,
                max_steering_rad=cfg.max_steering_rad))

    def _pose_speed(self, stamp_ns, pose):
        """Return the forward speed (m/s) since the previous localised pose, as pose's twist."""
        last, self._last_pose = self._last_pose, (stamp_ns, np.array(pose, dtype=float))
        if last is None or stamp_ns <= last[0]:
            return 0.0
        dx, dy = np.asarray(pose[:2], dtype=float) - last[1][:2]
        yaw = float(pose[2])
        return float((dx * np.cos(yaw) + dy * np.sin(yaw)) / ((stamp_ns - last[0]) * 1e-9))


def controller_config_for(vehicle_cfg, config=None):
    """Return ``config`` (default ControllerConfig()) with the car's geometry and scaling."""
    from monet_ros.control.controller import ControllerConfig
    fp = vehicle_cfg.footprint
    return dataclasses.replace(
        config or ControllerConfig(), wheelbase_m=vehicle_cfg.wheelbase,
        max_steering_deg=vehicle_cfg.max_steering_deg, max_speed_mps=vehicle_cfg.max_speed,
        half_width_m=0.5 * fp.width, front_m=fp.length - fp.rear_overhang,
        rear_m=fp.rear_overhang)


def command_motion_for(vehicle_cfg, config=None):
    """Return ``config`` (default CommandMotionConfig()) with the car's command calibration.

    That is what the car knows of itself (its calibration), not the simulator's state.
    """
    from monet_ros.navigation.localisation import CommandMotionConfig
    return dataclasses.replace(
        config or CommandMotionConfig(), command_max_speed_mps=vehicle_cfg.max_speed,
        command_max_steering_deg=vehicle_cfg.max_steering_deg,
        command_wheelbase_m=vehicle_cfg.wheelbase,
        command_speed_time_constant_s=vehicle_cfg.speed_time_constant)


def controller_factory(config=None, *, localisation=None, resolution=0.05, motion='command',
                       command_motion=None, keep_trace=False):
    """Return ``factory(car, seed) -> ControllerDriver`` for the evaluator.

    The localiser's map is the car's world without its boxes, rasterised at ``resolution`` as
    ``export_world`` writes it (built once per world and reused across its scenarios).
    """
    from monet_ros.navigation.localisation import OccupancyMap
    from monet_ros.sim.scenarios import with_boxes
    maps = {}

    def factory(car, seed):
        world = car.world
        key = (world.name, world.corridor_rects.tobytes(), float(resolution))
        if key not in maps:
            grid = with_boxes(world, ()).occupancy_grid(resolution)
            maps[key] = OccupancyMap.from_occupancy_grid(grid)
        return ControllerDriver(maps[key], car.pose,
                                config=controller_config_for(car.vehicle.cfg, config),
                                localisation=localisation, motion=motion,
                                command_motion=command_motion_for(car.vehicle.cfg,
                                                                  command_motion),
                                keep_trace=keep_trace)
    return factory


def load_policy(spec, *, num_threads=0):
    """Return the ``model.inference.Policy`` of a .pt checkpoint or an .onnx export."""
    from monet_ros.model.inference import Policy
    path = pathlib.Path(spec)
    if path.suffix not in ('.onnx', '.pt', '.pth', '.ckpt'):
        raise ValueError(f'--policy must be expert, controller, a .pt checkpoint or an .onnx '
                         f'file, got {spec!r}')
    return Policy.load(path, num_threads=num_threads)


def policy_factory_for(spec, *, num_threads=0):
    """Return (factory, name) for 'expert', 'controller', a .pt checkpoint or an .onnx path.

    ``num_threads`` sets a network's inference threads (0: the runner's default).
    """
    if spec == 'expert':
        from monet_ros.sim.expert import expert_factory
        return expert_factory(), 'expert'
    if spec == 'controller':
        return controller_factory(), 'controller'
    driver = NetworkDriver(load_policy(spec, num_threads=num_threads))
    # The network is stateless across steps: one loaded copy serves every scenario.
    return (lambda car, seed: driver), str(spec)


# ----- command line ----------------------------------------------------------------------------
def add_arguments(parser):
    """Register the evaluate options on ``parser``."""
    parser.add_argument('--world', default='heldout',
                        help='world name or YAML path (default: %(default)s)')
    parser.add_argument('--policy', default='expert',
                        metavar='expert|controller|PATH.pt|PATH.onnx',
                        help='the policy to evaluate (default: %(default)s)')
    parser.add_argument('--scenarios', default=None, metavar='FILE',
                        help='scenario file (default: the shipped one for the world)')
    parser.add_argument('--tasks', default=None, metavar='ST,SI,...',
                        help='only scenarios of these tasks (comma-separated)')
    parser.add_argument('--seed', type=int, default=0, help='run seed (default: %(default)s)')
    add_sensor_arguments(parser)
    parser.add_argument('--out', default=None, metavar='results.json',
                        help='write the results as JSON here')
    parser.add_argument('--quiet', action='store_true', help='no per-scenario progress lines')


def run(args):
    """Evaluate and print the table; exit 0, or 2 on bad input."""
    from monet_ros.sim.scenarios import load_scenarios, ScenarioError
    from monet_ros.sim.world import load_world, WorldError
    try:
        world = load_world(args.world, args.seed)
        tasks = None
        if args.tasks:
            tasks = [t.strip().upper() for t in args.tasks.split(',') if t.strip()]
        scenarios = load_scenarios(args.scenarios or world.name, world, args.seed, tasks=tasks)
        factory, name = policy_factory_for(args.policy)
        cfg = sensor_config_from(args)
    except (ScenarioError, WorldError, ValueError, OSError) as exc:
        print(f'monet-ros evaluate: {exc}', file=sys.stderr)
        return 2
    except RuntimeError as exc:  # PolicyError: one line naming the file
        print(f'monet-ros evaluate: {exc}', file=sys.stderr)
        return 2

    def report(r):
        if not args.quiet:
            print(f'  {r.name:<28}{r.task:<5}{r.outcome:<15}{r.time_s:6.1f} s', flush=True)
    results = evaluate(factory, world, scenarios, args.seed, cfg=cfg, policy_name=name,
                       progress=report)
    print(results.table())
    print(f'{results.sim_steps} control steps in {results.wall_time_s:.1f} s '
          f'({results.sim_steps / max(results.wall_time_s, 1e-9):.0f} steps/s)')
    if args.out:
        out = pathlib.Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(results.to_dict(), indent=2) + '\n', encoding='utf-8')
    return 0
