"""``monet-ros build-dataset``: rosbag2 recordings -> a training shard directory.

The work is in build_dataset.py; this file only parses options (imports stay light).
"""
import sys

from monet_ros import topics

# --ROLE-topic: the TopicsConfig key it sets and its default (TopicsConfig's, RecordingTopics in
# sim/collect.py; test_topics.py checks they agree), named here to keep the imports light.
TOPIC_OPTIONS = {'camera': ('camera', topics.CAMERA), 'map': ('topology_map', topics.MAP),
                 'command': ('command', topics.RC_COMMAND), 'pose': ('pose', topics.POSE),
                 'task': ('task', topics.SIM_TASK)}


def add_arguments(parser):
    """Register the build-dataset subcommand's arguments."""
    parser.add_argument('bags', nargs='+', metavar='BAG',
                        help='rosbag2 directories or files, or folders of them (a folder of '
                             'flight-recorder snapshots: every bag in it)')
    parser.add_argument('--out', required=True, help='shard directory to create')
    parser.add_argument('--config', default=None,
                        help='DatasetConfig YAML (e.g. config/dataset.yaml); defaults if omitted')
    parser.add_argument('--val-fraction', type=float, default=None,
                        help='share of frames in validation (split.val_fraction, 0.2)')
    parser.add_argument('--block-s', type=float, default=None,
                        help='length of the time blocks that go to train or val whole (10 s)')
    parser.add_argument('--split-seed', type=int, default=None,
                        help='seed of the rule choosing the val blocks (split.seed)')
    for role, (_, name) in TOPIC_OPTIONS.items():
        parser.add_argument(f'--{role}-topic', default=None, metavar='TOPIC',
                            help=f'{role} topic (default {topics.absolute(name)})')
    parser.add_argument('--label', choices=('command', 'executed'), default=None,
                        help='label frames with --command-topic (default), or with the command '
                             "the car executed: the RC during an override, else MoNet's "
                             '(label.source)')
    parser.add_argument('--label-handover', choices=('monet', 'controller', 'drop'),
                        default=None,
                        help='with --label executed, frames the hybrid controller drove: '
                             "MoNet's own command (default), the controller's, or dropped")
    parser.add_argument('--interventions-only', action='store_true',
                        help='with --label executed, keep only the interventions: frames whose '
                             "label is MoNet's own command are dropped (not_intervention; "
                             'label.keep interventions)')
    parser.add_argument('--sample', type=int, default=None, metavar='N',
                        help='keep N of the frames that pass, drawn uniformly at random over '
                             'all bags (sample_frames; the rest are dropped as sampled_out)')
    parser.add_argument('--sample-seed', type=int, default=None, metavar='SEED',
                        help='the seed of --sample (sample_seed, default 0)')
    parser.add_argument('--map-source', choices=('auto', 'topic', 'render'), default=None,
                        help='maps from the map topic, or rendered from the poses (auto: the '
                             'topic when the bag has it)')
    parser.add_argument('--world', default=None,
                        help='world (name or YAML), or road-graph file (nav2_route GeoJSON or '
                             'graph YAML), whose road graph renders maps from poses')
    parser.add_argument('--image-size', type=int, default=None,
                        help='preprocessing output size (preprocess.output_size, 224)')
    parser.add_argument('--hash', choices=('sha256', 'stat'), default=None,
                        help='identify sources by SHA-256 (default) or size + mtime')
    parser.add_argument('--overwrite', action='store_true',
                        help='replace --out if it exists (atomically, once complete)')
    parser.add_argument('-o', '--override', action='append', default=[], metavar='KEY=VALUE',
                        help='override a config field, e.g. -o match.command_tolerance_s=0.2')
    parser.add_argument('--quiet', action='store_true', help='print only the summary')


def _overrides(args):
    """Nested overrides from ``-o`` and the named options (named options win)."""
    from monet_ros import configio
    extra = {}

    def put(path, value):
        if value is None:
            return
        node = extra
        for key in path[:-1]:
            node = node.setdefault(key, {})
        node[path[-1]] = value
    for text in args.override:
        flat = configio.parse_override(text)
        path = []
        while isinstance(flat, dict):
            key, flat = next(iter(flat.items()))
            path.append(key)
        put(tuple(path), flat)
    put(('split', 'val_fraction'), args.val_fraction)
    put(('split', 'block_s'), args.block_s)
    put(('split', 'seed'), args.split_seed)
    for role, (key, _) in TOPIC_OPTIONS.items():
        put(('topics', key), getattr(args, f'{role}_topic'))
    put(('label', 'source'), args.label)
    put(('label', 'handover'), args.label_handover)
    put(('label', 'keep'), 'interventions' if args.interventions_only else None)
    put(('sample_frames',), args.sample)
    put(('sample_seed',), args.sample_seed)
    put(('map_source',), args.map_source)
    put(('world',), args.world)
    put(('preprocess', 'output_size'), args.image_size)
    put(('source_hash',), args.hash)
    return extra


def _size_on_disk(path):
    import pathlib
    return sum(p.stat().st_size for p in pathlib.Path(path).rglob('*') if p.is_file())


def run(args):
    """Build the data set; return 0 on success, 2 for bad bags, settings or output."""
    from monet_ros.bags.reader import BagError
    from monet_ros.training.build_dataset import build_dataset, DatasetError, load_dataset_config
    from monet_ros.training.shards import ShardError

    def fail(message):
        print(f'monet-ros build-dataset: error: {message}', file=sys.stderr)
        return 2
    try:
        cfg = load_dataset_config(args.config, _overrides(args))
    except ValueError as exc:  # ConfigError is a ValueError
        return fail(exc)
    log = None if args.quiet else (lambda text: print(text, file=sys.stderr))
    try:
        meta = build_dataset(args.bags, args.out, cfg, overwrite=args.overwrite, log=log)
    except (BagError, DatasetError, ShardError) as exc:
        return fail(exc)
    except OSError as exc:
        return fail(f'{exc.filename or args.out}: {exc.strerror or exc}')
    dropped = ', '.join(f'{k} {v}' for k, v in meta['dropped'].items() if v) or 'none'
    train, val = meta['counts']['train']['total'], meta['counts']['val']['total']
    interventions = sum(meta['counts'][s]['interventions'] for s in ('train', 'val'))
    print(f'{args.out}: {meta["frames_in"]} frames in, {train} train + {val} val out '
          f'(val {val / max(1, train + val):.3f}, {interventions} interventions), dropped: '
          f'{dropped}; {_size_on_disk(args.out) / 1e6:.1f} MB, {meta["build_s"]:.1f} s')
    return 0
