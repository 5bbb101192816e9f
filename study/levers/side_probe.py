"""Move one CA scenario's box across its corridor and drive each position (issue 22).

    .venv/bin/python study/levers/side_probe.py --policy P [--pass-left-within M] --out F.json

Two of val1's CA scenarios, the ones every stage-5 model fails (study/levers/README.md):
``ca_back_head_on_wide`` (a 0.5 m box 5 m ahead in the 3 m corridor, west-bound) and
``ca_rib14_after_right_turn`` (a 0.35 m box 2.2 m past a right turn, south-bound), with the box
moved sideways. For each position: the outcome, and the car's signed offset from the route's
centre line where it is beside the box (+ = left as the car drives; none on a collision
before it). The policy is ``expert`` (``--pass-left-within``: the expert's
``pass_left_within_m``; ``--pass-side-from-car``: its ``pass_side_from_car``) or a network.
Noiseless camera: one drive per position. val1 is the validation world, so these drives may
guide choices.

    .venv/bin/python study/levers/side_probe.py --pass-left-within M --worlds W,... --out F.json

drives the expert with that rule over the shipped scenario files of the worlds W instead (it
must still pass them all).
"""
import argparse
import json
import pathlib
import tempfile

import numpy as np
import yaml

from monet_ros.machine import cpu_model
from monet_ros.sim.evaluate import policy_factory_for, run_scenario, scenario_seed
from monet_ros.sim.expert import expert_factory, ExpertConfig
from monet_ros.sim.scenarios import load_scenarios
from monet_ros.sim.world import load_world

# name: (base spec, box axis along which "left" is measured, the moved coordinate, the box's
# offsets to the left, the sign turning a coordinate step into a step to the left)
PROBES = {
    'ca_back_head_on_wide': (
        {'task': 'CA', 'spawn': 'back_east', 'route': [[20, 24]], 'goal': [22.5, 24],
         'obstacles': [{'x': 25, 'y': 24, 'length': 0.5, 'width': 0.5, 'yaw_deg': 0,
                        'height': 0.6}]},
        'y', (-0.45, -0.3, -0.2, -0.1, -0.05, 0.0, 0.05, 0.1, 0.2, 0.3, 0.45), -1.0),
    'ca_rib14_after_right_turn': (
        {'task': 'CA', 'start': [9.5, 12, 0], 'route': [[14, 12], [14, 2]], 'goal': [14, 5],
         'obstacles': [{'x': 14, 'y': 9.8, 'length': 0.35, 'width': 0.35, 'yaw_deg': 0,
                        'height': 0.5}]},
        'x', (-0.35, -0.2, -0.1, 0.0, 0.1, 0.15, 0.25, 0.35), +1.0),
}


def specs():
    """Yield (probe name, box offset to the left, scenario spec)."""
    for name, (base, coord, offsets, sign) in PROBES.items():
        for left in offsets:
            spec = json.loads(json.dumps(base))
            spec['obstacles'][0][coord] += sign * left
            spec['name'] = f'{name}@{left:+.2f}'
            yield name, left, spec


def expert_config(args):
    """Return the expert's config with the side rule the arguments name."""
    return ExpertConfig(pass_left_within_m=args.pass_left_within,
                        pass_side_from_car=args.pass_side_from_car)


def check_worlds(args):
    """Drive the expert with ``--pass-left-within`` over each world's scenario file."""
    from monet_ros.sim.evaluate import evaluate
    cfg = expert_config(args)
    worlds = {}
    for world in args.worlds.split(','):
        r = evaluate(expert_factory(cfg), world, world, args.seed, policy_name='expert')
        worlds[world] = {'per_task': r.per_task(),
                         'failures': [s.name for s in r.scenarios if s.outcome != 'success']}
        print(world, {k: f"{v['success']}/{v['total']}" for k, v in r.per_task().items()},
              worlds[world]['failures'], flush=True)
    doc = {'policy': 'expert', 'pass_left_within_m': args.pass_left_within,
           'pass_side_from_car': args.pass_side_from_car, 'seed': args.seed,
           'sensor': 'noiseless camera', 'cpu': cpu_model(),
           'command': 'study/levers/side_probe.py --worlds', 'worlds': worlds}
    pathlib.Path(args.out).write_text(json.dumps(doc, indent=1) + '\n')


def main(argv=None):
    """Drive every box position with the policy and write the JSON."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--policy', default='expert')
    ap.add_argument('--pass-left-within', type=float, default=0.0)
    ap.add_argument('--pass-side-from-car', action='store_true',
                    help="the expert's pass_side_from_car rule")
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--worlds', default='',
                    help='comma-separated worlds: the expert over their scenario files')
    ap.add_argument('--out', required=True)
    args = ap.parse_args(argv)
    if args.worlds:
        return check_worlds(args)
    rows = list(specs())
    with tempfile.NamedTemporaryFile('w', suffix='.yaml') as f:
        yaml.safe_dump({'world': 'val1', 'description': 'side probe',
                        'scenarios': [spec for _, _, spec in rows]}, f)
        f.flush()
        scenarios = load_scenarios(f.name, load_world('val1', args.seed), args.seed)
    if args.policy == 'expert':
        inner = expert_factory(expert_config(args))
    else:
        inner, _ = policy_factory_for(args.policy)
    out = []
    for k, ((name, left, spec), sc) in enumerate(zip(rows, scenarios)):
        box = spec['obstacles'][0]
        poses = []

        def factory(car, seed, poses=poses):
            policy = inner(car, seed)

            class Traced:
                def act(self, obs):
                    poses.append(np.array(obs.pose, dtype=float))
                    return policy.act(obs)
            return Traced()
        result = run_scenario(factory, sc, scenario_seed(args.seed, k))
        # Beside the box: the pose nearest the box along the corridor the box stands in.
        coord, sign = PROBES[name][1], PROBES[name][3]
        along, across = (0, 1) if coord == 'y' else (1, 0)
        p = np.array(poses)
        near = np.abs(p[:, along] - box['xy'[along]])
        beside = None
        if near.min() < 0.1:
            centre = PROBES[name][0]['obstacles'][0][coord]
            beside = round(float(sign * (p[int(near.argmin()), across] - centre)), 3)
        out.append({'scenario': name, 'box_left_m': left, 'outcome': result.outcome,
                    'car_left_beside_box_m': beside, 'time_s': round(result.time_s, 2)})
        print(f'{name:28s} box {left:+.2f} m left  {result.outcome:10s} '
              f'car beside it {beside if beside is not None else "-"}', flush=True)
    doc = {'policy': args.policy, 'pass_left_within_m': args.pass_left_within,
           'pass_side_from_car': args.pass_side_from_car,
           'seed': args.seed, 'sensor': 'noiseless camera', 'cpu': cpu_model(),
           'command': 'study/levers/side_probe.py', 'rows': out}
    pathlib.Path(args.out).write_text(json.dumps(doc, indent=1) + '\n')


if __name__ == '__main__':
    main()
