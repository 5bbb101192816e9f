"""``monet-ros train``: train a network from a YAML config, on synthetic data or shards.

Under torchrun (``python -m torch.distributed.run --nproc_per_node N -m monet_ros.cli train
...``) each process joins a gloo group on 127.0.0.1 and rank 0 writes the run directory.
"""
import sys


def add_arguments(parser):
    """Register the train subcommand's arguments."""
    parser.add_argument('--config', default=None,
                        help='TrainConfig YAML (e.g. config/train.yaml); defaults when omitted, '
                             'or the train_cfg stored in the --resume checkpoint')
    parser.add_argument('--data', default=None,
                        help="'synthetic' or a shard directory (overrides data.source)")
    parser.add_argument('--out', required=True, help='run directory (created)')
    parser.add_argument('--resume', default=None, metavar='CKPT',
                        help='continue exactly from this checkpoint')
    parser.add_argument('--resume-sha256', default=None, metavar='HEX',
                        help='refuse the resume checkpoint unless its SHA-256 is this')
    parser.add_argument('-o', '--override', action='append', default=[], metavar='KEY=VALUE',
                        help='override a config field, e.g. -o optim.lr=1e-4 (repeatable)')
    parser.add_argument('--quiet', action='store_true', help='no progress bar or eval lines')


def _fail(message, code):
    print(f'monet-ros train: error: {message}', file=sys.stderr)
    return code


def run(args):
    """Train; return 0 on success, 2 for a bad config or data set, 1 for a failed run."""
    import torch.distributed as dist

    from monet_ros.configio import ConfigError
    from monet_ros.model.checkpoint import CheckpointError, load_checkpoint
    from monet_ros.training.config import load_train_config, TrainConfig
    from monet_ros.training.data import build_datasets
    from monet_ros.training.shards import ShardError
    from monet_ros.training.trainer import init_distributed, Trainer, TrainingError

    overrides = list(args.override)
    if args.data is not None:
        overrides.append(f'data.source={args.data}')
    if args.quiet:
        overrides.append('quiet=true')
    try:
        base = None
        if args.resume is not None and args.config is None:
            from monet_ros import configio
            stored = load_checkpoint(args.resume, args.resume_sha256).get('train_cfg')
            if stored is None:
                raise CheckpointError(f'{args.resume}: has no train_cfg; pass --config')
            base = configio.from_dict(TrainConfig, stored)
        cfg = load_train_config(args.config, overrides, base)
    except (ConfigError, ValueError, CheckpointError) as exc:
        return _fail(exc, 2)
    try:
        rank, world = init_distributed()
    except TrainingError as exc:
        return _fail(exc, 2)
    try:
        try:
            train_set, val_set = build_datasets(cfg)
        except (ShardError, ValueError) as exc:
            return _fail(exc, 2)
        try:
            trainer = Trainer(cfg, train_set=train_set, val_set=val_set, out_dir=args.out)
            if args.resume is not None:
                trainer.resume(args.resume, args.resume_sha256)
            row = trainer.fit()
        except (CheckpointError, TrainingError) as exc:
            return _fail(exc, 1)
        if trainer.is_main:
            print(f'trained to step {trainer.step}: val_l1 {row.get("val_l1", float("nan")):.5f}'
                  f', best {trainer.best_val_l1:.5f}; run directory {args.out}')
        return 0
    finally:
        if dist.is_initialized():
            dist.destroy_process_group()
