"""``monet-ros collect``: drive the expert in the simulator and record a rosbag2 (sim time).

The work is in collect.py; this file only parses options (imports stay light).
"""
import sys


def add_arguments(parser):
    """Register the collect subcommand's arguments."""
    parser.add_argument('--out', required=True, help='bag directory to create (never overwritten)')
    parser.add_argument('--world', default=None, help='world name or YAML (default env1)')
    parser.add_argument('--minutes', type=float, default=None,
                        help='minutes of sim time to record (default 10)')
    parser.add_argument('--seed', type=int, default=None,
                        help='seeds routes, driver noise, sensors and the world boxes (0)')
    parser.add_argument('--storage', choices=('mcap', 'sqlite3'), default=None,
                        help='rosbag2 storage (default mcap)')
    parser.add_argument('--config', default=None,
                        help='CollectConfig YAML (config/collect.yaml, or the collect.yaml '
                             'of a recording, to reproduce it)')
    parser.add_argument('-o', '--override', action='append', default=[], metavar='KEY=VALUE',
                        help='override a config field, e.g. -o expert.perturb_rate_hz=0.1')
    parser.add_argument('--quiet', action='store_true', help='print only the summary')


def run(args):
    """Record; return 0 on success, 2 for bad settings or an existing/unwritable --out."""
    from monet_ros import configio
    from monet_ros.bags.messages import BagError
    from monet_ros.sim.collect import collect, load_collect_config, RouteError
    from monet_ros.sim.world import WorldError

    def fail(message):
        print(f'monet-ros collect: error: {message}', file=sys.stderr)
        return 2
    overrides = {}
    try:
        for text in args.override:
            overrides = _deep_merge(overrides, configio.parse_override(text))
        for key in ('world', 'minutes', 'seed', 'storage'):
            if getattr(args, key) is not None:
                overrides[key] = getattr(args, key)
        cfg = load_collect_config(args.config, overrides)
    except ValueError as exc:  # ConfigError is a ValueError
        return fail(exc)
    log = None if args.quiet else (lambda text: print(text, file=sys.stderr))
    try:
        summary = collect(cfg, args.out, log=log)
    except (BagError, WorldError, RouteError) as exc:
        return fail(exc)
    print(f'{args.out}: {summary.frames} frames ({summary.sim_s:.1f} s sim, '
          f'{summary.distance_m:.0f} m, {summary.collisions} collisions) in '
          f'{summary.wall_s:.1f} s wall = {summary.frames_per_wall_s:.1f} frames/s; '
          f'{summary.bag_bytes / 1e6:.0f} MB')
    return 0


def _deep_merge(dst, src):
    out = dict(dst)
    for k, v in src.items():
        base = out.get(k) if isinstance(out.get(k), dict) else {}
        out[k] = _deep_merge(base, v) if isinstance(v, dict) else v
    return out
