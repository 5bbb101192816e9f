#!/usr/bin/env python3
"""Print a checkpoint's h_d similarity score on held-out frames, as it is and with its mean moved.

Moving the mean (``network.move_latent_mean``, the trainer's ``init_centre_latent``) leaves every
action unchanged, so the second score says how much task structure the variation of h_d around
its constant already holds before any fine-tune (docs/model.md). The mean is taken over training
frames, the score over the held-out world's frames, as ``monet-ros study`` takes them.

``--write OUT.pt`` also saves the mean-moved network as a checkpoint without optimizer state
(how tools/build_reference.sh ships its last stage): same actions, h_d centred on training frames.

Usage: tools/probe_latent_mean.py CKPT [--data data/study/ds] [--heldout data/study/ds_heldout]
       [--frames 3000] [--mean-frames 2000] [--out probe.json] [--write OUT.pt]
"""
import argparse
import json
import sys

import numpy as np


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('checkpoint')
    parser.add_argument('--data', default='data/study/ds', help='shards whose train split '
                        'gives the mean (default data/study/ds)')
    parser.add_argument('--heldout', default='data/study/ds_heldout',
                        help='held-out shards (default data/study/ds_heldout)')
    parser.add_argument('--frames', type=int, default=3000, help='held-out frames (3000)')
    parser.add_argument('--mean-frames', type=int, default=2000, help='training frames (2000)')
    parser.add_argument('--threads', type=int, default=1)
    parser.add_argument('--out', default=None, help='also write the figures as JSON here')
    parser.add_argument('--write', default=None, metavar='OUT.pt',
                        help='also save the mean-moved network here (no optimizer state)')
    args = parser.parse_args(argv)

    from monet_ros.interpret.features import extract_features
    from monet_ros.model.checkpoint import (load_checkpoint, load_model, save_checkpoint,
                                            strip_training_state)
    from monet_ros.model.network import move_latent_mean
    from monet_ros.model.rsm import task_similarity
    from monet_ros.study.report import lt_rt_gap
    from monet_ros.training.shards import ShardDataset

    model, _ = load_model(args.checkpoint)
    held = ShardDataset(args.heldout, 'train')
    train = ShardDataset(args.data, 'train')
    mean = extract_features(model, train, limit=args.mean_frames,
                            threads=args.threads)['latent_decision'].mean(axis=0)
    before = extract_features(model, held, limit=args.frames, threads=args.threads)
    move_latent_mean(model, mean)
    after = extract_features(model, held, limit=args.frames, threads=args.threads)
    out = {'checkpoint': args.checkpoint, 'mean_norm': float(np.linalg.norm(mean)),
           'max_action_change': float(np.abs(after['action'] - before['action']).max())}
    print(f'{"h_d":<12} {"score":>7} {"LT/RT gap":>10}')
    for name, feats in (('as it is', before), ('mean moved', after)):
        r = task_similarity(feats['latent_decision'], feats['task'], held.task_names)
        entry = {'score': r.score, 'classes': list(r.classes),
                 'similarity': r.similarity.round(4).tolist(), 'rsm': r.rsm.tolist()}
        gap = lt_rt_gap(entry)  # the study report's measure (None without LT or RT frames)
        out[name] = {**entry, 'lt_rt_gap': gap}
        print(f'{name:<12} {r.score:7.4f} {float("nan") if gap is None else gap:10.3f}')
    print(f'mean norm {out["mean_norm"]:.3f}; largest action change '
          f'{out["max_action_change"]:.2e}')
    if args.out:
        with open(args.out, 'w', encoding='utf-8') as f:
            json.dump(out, f, indent=1)
    if args.write:
        ckpt = load_checkpoint(args.checkpoint)
        ckpt['model'] = {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}
        strip_training_state(ckpt)
        # What moved after training (the trainer's own init_centre_latent move is in the weights).
        ckpt['latent_mean_moved'] = {'frames': args.mean_frames, 'data': args.data,
                                     'mean': mean.tolist()}
        save_checkpoint(ckpt, args.write)
        print(f'wrote {args.write}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
