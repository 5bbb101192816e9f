"""Closed-loop evaluation without ROS: run a policy over scripted scenarios, success per task.

``evaluate(policy_factory, world, scenarios, seed)`` drives one fresh policy per scenario in a
SimCar and judges each episode: ``success`` (goal region reached in time), ``collision``,
``off_route`` (farther than the scenario's limit from the route), ``timeout``, or
``invalid_action`` (a non-finite command). ``monet-ros evaluate`` is its command line.
A policy factory is ``factory(car, seed) -> policy``; a policy has ``act(observation)``.
"""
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
                'scenarios': [asdict(r) for r in self.scenarios]}

    def table(self):
        """Human-readable per-task table followed by the per-scenario rows."""
        lines = [f'world {self.world}, policy {self.policy}, seed {self.seed}',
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
                             sim_steps=total_steps)


# ----- learnt policies -------------------------------------------------------------------------
class ModelPolicy:
    """A trained network as a policy: raw frame + topology map -> (steering, throttle).

    Loads a checkpoint (monet_ros.training.checkpoint.load_model: weights only, no pickle),
    preprocesses with the shared preprocess_image and to_model_input, and runs the model in
    eval mode under torch.no_grad.
    """

    def __init__(self, path, *, expected_sha256=None):
        import torch
        from monet_ros.training.checkpoint import load_model
        self._torch = torch
        self.model, self.checkpoint = load_model(path, expected_sha256)
        self.model.eval()
        self.path = str(path)
        self._check_sizes(self.model.cfg.image_size, self.model.cfg.map_size)

    @staticmethod
    def _check_sizes(image_size, map_size):
        from monet_ros.navigation.topology_map import TopologyMapConfig
        from monet_ros.sensors.preprocess import PreprocessConfig
        if int(image_size) != PreprocessConfig().output_size:
            raise ValueError(f'model image size {image_size} differs from the preprocessing '
                             f'output size {PreprocessConfig().output_size}')
        if int(map_size) != TopologyMapConfig().output_size:
            raise ValueError(f'model map size {map_size} differs from the topology map size '
                             f'{TopologyMapConfig().output_size}')

    @staticmethod
    def inputs(obs):
        """Model inputs of an observation: image (1, 1, S, S) and map (1, 3, 64, 64), float32."""
        from monet_ros.navigation.topology_map import to_model_input
        from monet_ros.sensors.preprocess import preprocess_image
        image = preprocess_image(obs.camera)[None, None]  # (S, S) -> (1, 1, S, S)
        topology_map = to_model_input(obs.topology_map)[None]  # (3, 64, 64) -> (1, 3, 64, 64)
        return image, topology_map

    def act(self, obs):
        """Run the network on the observation's camera frame and topology map."""
        torch = self._torch
        image, topology_map = self.inputs(obs)
        with torch.no_grad():
            out = self.model(torch.from_numpy(image), torch.from_numpy(topology_map))
        steering, throttle = (float(v) for v in out.action[0])
        return steering, throttle


class OnnxPolicy:
    """An exported ONNX graph (training/export_onnx) as a policy, run with onnxruntime."""

    def __init__(self, path):
        import onnxruntime
        self.path = str(path)
        if not pathlib.Path(path).is_file():
            raise FileNotFoundError(f'{path}: ONNX file not found')
        self.session = onnxruntime.InferenceSession(self.path,
                                                    providers=['CPUExecutionProvider'])
        names = [i.name for i in self.session.get_inputs()]
        if names[:2] != ['image', 'topology_map']:
            raise ValueError(f'{path}: expected inputs (image, topology_map), got {names}')
        shape = self.session.get_inputs()[0].shape
        ModelPolicy._check_sizes(shape[-1], self.session.get_inputs()[1].shape[-1])

    def act(self, obs):
        """Run the graph on the observation; its first output is the action."""
        image, topology_map = ModelPolicy.inputs(obs)
        action = self.session.run(None, {'image': image, 'topology_map': topology_map})[0]
        return float(action[0, 0]), float(action[0, 1])


def policy_factory_for(spec):
    """Return (factory, name) for 'expert', a checkpoint path (.pt) or an ONNX path (.onnx)."""
    if spec == 'expert':
        from monet_ros.sim.expert import expert_factory
        return expert_factory(), 'expert'
    path = pathlib.Path(spec)
    if path.suffix == '.onnx':
        policy = OnnxPolicy(path)
    elif path.suffix in ('.pt', '.pth', '.ckpt'):
        policy = ModelPolicy(path)
    else:
        raise ValueError(f'--policy must be expert, a .pt checkpoint or an .onnx file, '
                         f'got {spec!r}')
    # The network is stateless across steps: one loaded copy serves every scenario.
    return (lambda car, seed: policy), str(path)


# ----- command line ----------------------------------------------------------------------------
def add_arguments(parser):
    """Register the evaluate options on ``parser``."""
    parser.add_argument('--world', default='heldout',
                        help='world name or YAML path (default: %(default)s)')
    parser.add_argument('--policy', default='expert', metavar='expert|PATH.pt|PATH.onnx',
                        help='the policy to evaluate (default: %(default)s)')
    parser.add_argument('--scenarios', default=None, metavar='FILE',
                        help='scenario file (default: the shipped one for the world)')
    parser.add_argument('--tasks', default=None, metavar='ST,SI,...',
                        help='only scenarios of these tasks (comma-separated)')
    parser.add_argument('--seed', type=int, default=0, help='run seed (default: %(default)s)')
    parser.add_argument('--out', default=None, metavar='results.json',
                        help='write the results as JSON here')
    parser.add_argument('--quiet', action='store_true', help='no per-scenario progress lines')


def run(args):
    """Evaluate and print the table; exit 0, or 2 on bad input."""
    from monet_ros.sim.scenarios import ScenarioError, load_scenarios
    from monet_ros.sim.world import WorldError, load_world
    try:
        world = load_world(args.world, args.seed)
        tasks = None
        if args.tasks:
            tasks = [t.strip().upper() for t in args.tasks.split(',') if t.strip()]
        scenarios = load_scenarios(args.scenarios or world.name, world, args.seed, tasks=tasks)
        factory, name = policy_factory_for(args.policy)
    except (ScenarioError, WorldError, ValueError, OSError) as exc:
        print(f'monet-ros evaluate: {exc}', file=sys.stderr)
        return 2
    except RuntimeError as exc:  # CheckpointError: one line naming the file
        print(f'monet-ros evaluate: {exc}', file=sys.stderr)
        return 2

    def report(r):
        if not args.quiet:
            print(f'  {r.name:<28}{r.task:<5}{r.outcome:<15}{r.time_s:6.1f} s', flush=True)
    results = evaluate(factory, world, scenarios, args.seed, policy_name=name, progress=report)
    print(results.table())
    print(f'{results.sim_steps} control steps in {results.wall_time_s:.1f} s '
          f'({results.sim_steps / max(results.wall_time_s, 1e-9):.0f} steps/s)')
    if args.out:
        out = pathlib.Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(results.to_dict(), indent=2) + '\n', encoding='utf-8')
    return 0
