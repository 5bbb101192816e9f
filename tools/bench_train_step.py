"""Time one training step of the paper-size MoNet, fp32 against bf16 autocast, in one run.

    .venv/bin/python tools/bench_train_step.py [--batch 32] [--threads 1] [--steps 8]
        [--out bench_train_step.json]

Prints a table (median and spread of the step time over ``--steps`` steps after two warm-up
steps, and bf16's speed-up over fp32 measured alternately in the same process) and writes it
as JSON with the machine and versions.
"""
import argparse
import json
import platform
import statistics
import tempfile
import time

import torch

from monet_ros.training.config import TrainConfig
from monet_ros.training.data import build_datasets
from monet_ros.training.trainer import Trainer


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--batch', type=int, default=32)
    parser.add_argument('--threads', type=int, default=1)
    parser.add_argument('--steps', type=int, default=8)
    parser.add_argument('--out', default='bench_train_step.json')
    args = parser.parse_args()
    trainers = {}
    for precision in ('fp32', 'bf16'):
        cfg = TrainConfig(batch_size=args.batch, max_steps=1000, threads=args.threads,
                          precision=precision, quiet=True)
        cfg.data.synthetic_train_size = args.batch * (args.steps + 2)
        cfg.data.synthetic_val_size = args.batch
        train, val = build_datasets(cfg)
        trainer = Trainer(cfg, train_set=train, val_set=val, out_dir=tempfile.mkdtemp())
        trainers[precision] = (trainer, list(trainer._epoch_batches(0, 0)))
    times = {p: [] for p in trainers}
    for k in range(args.steps + 2):  # alternate, so both see the same machine load
        for precision, (trainer, batches) in trainers.items():
            t0 = time.perf_counter()
            trainer.train_step(batches[k])
            if k >= 2:
                times[precision].append(time.perf_counter() - t0)
    rows = {p: {'median_s': statistics.median(v), 'min_s': min(v), 'max_s': max(v)}
            for p, v in times.items()}
    speedup = rows['fp32']['median_s'] / rows['bf16']['median_s']
    print(f'training step, paper-size MoNet, batch {args.batch}, {args.threads} thread(s)')
    print(f'{"precision":<10}{"median s":>10}{"min s":>9}{"max s":>9}')
    for p, r in rows.items():
        print(f'{p:<10}{r["median_s"]:>10.3f}{r["min_s"]:>9.3f}{r["max_s"]:>9.3f}')
    print(f'bf16 speed-up over fp32: {speedup:.2f}x')
    result = {'batch': args.batch, 'threads': args.threads, 'steps': args.steps, 'rows': rows,
              'bf16_speedup': speedup, 'torch': torch.__version__,
              'cpu': platform.processor(), 'python': platform.python_version()}
    with open(args.out, 'w', encoding='utf-8') as f:
        json.dump(result, f, indent=1)
    print(f'wrote {args.out}')


if __name__ == '__main__':
    main()
