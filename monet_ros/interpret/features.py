"""Run a trained network over a dataset split and collect its latent features with task labels.

The output feeds the post-hoc decoder (``monet-ros fit-decoder``) and the task-specificity
analysis (RSM and similarity score, paper section 4.2): latent_decision (h_d), z_p, z_c, the
predicted and demonstrated actions, and the task labels (used only here, never in training).
"""
import numpy as np

from monet_ros.model.rsm import TASK_CLASSES, TASK_MERGE, task_similarity

FEATURES = ('latent_decision', 'z_p', 'z_c')
DECODER_CLASSES = TASK_CLASSES


def extract_features(model, dataset, *, batch_size=64, limit=0, threads=0):
    """Return a dict of arrays: every feature of FEATURES that the model has, actions, tasks."""
    import torch
    from torch.utils.data import DataLoader, Subset

    if threads:
        torch.set_num_threads(threads)
    if limit and limit < len(dataset):
        # An even spread over the split, not its first minutes.
        dataset = Subset(dataset, np.linspace(0, len(dataset) - 1, limit).astype(int).tolist())
    loader = DataLoader(dataset, batch_size=batch_size, shuffle=False)
    out = {k: [] for k in (*FEATURES, 'action', 'target_action', 'task')}
    model.eval()
    with torch.no_grad():
        for batch in loader:
            result = model(batch['image'], batch['map'])
            for key in FEATURES:
                value = getattr(result, key)
                if value is not None:
                    out[key].append(value.numpy())
            out['action'].append(result.action.numpy())
            out['target_action'].append(batch['action'].numpy())
            out['task'].append(batch['task'].numpy())
    return {k: np.concatenate(v) for k, v in out.items() if v}


def similarity_table(features, task_ids, task_names, *, classes=DECODER_CLASSES,
                     merge=TASK_MERGE):
    """Return {feature: RSMResult} for each feature present (SI merged into ST as in the paper)."""
    return {key: task_similarity(features[key], task_ids, task_names, classes=classes,
                                 merge=merge)
            for key in FEATURES if key in features}


def add_arguments(parser):
    """Register the extract-features options on ``parser``."""
    parser.add_argument('checkpoint', help='model checkpoint (.pt)')
    parser.add_argument('--data', required=True, help='shard directory (build-dataset output)')
    parser.add_argument('--split', default='val', choices=('train', 'val'))
    parser.add_argument('--out', required=True, metavar='FILE.npz')
    parser.add_argument('--limit', type=int, default=0,
                        help='use at most this many samples, evenly spread (0: all)')
    parser.add_argument('--batch-size', type=int, default=64)
    parser.add_argument('--threads', type=int, default=0, help='torch threads (0: default)')


def run(args):
    """Extract features, write them as .npz, print the similarity score of each feature."""
    import sys

    from monet_ros.model.checkpoint import CheckpointError, load_model
    from monet_ros.training.shards import ShardDataset, ShardError

    try:
        model, ckpt = load_model(args.checkpoint)
        dataset = ShardDataset(args.data, args.split)
    except (CheckpointError, ShardError) as exc:
        print(f'extract-features: {exc}', file=sys.stderr)
        return 2
    feats = extract_features(model, dataset, batch_size=args.batch_size, limit=args.limit,
                             threads=args.threads)
    task_names = np.asarray(dataset.task_names, dtype=str)
    np.savez(args.out, task_names=task_names, **feats)
    l1 = np.abs(feats['action'] - feats['target_action']).mean(axis=0)
    print(f'{args.out}: {len(feats["task"])} samples from {args.data} ({args.split}); '
          f'L1 steer {l1[0]:.4f} throttle {l1[1]:.4f}')
    if (feats['task'] >= 0).any():
        for key, res in similarity_table(feats, feats['task'], task_names).items():
            print(f'  similarity score of {key:<15} {res.score:.3f} '
                  f'(uniform 1.0; classes {",".join(res.classes)})')
    return 0
