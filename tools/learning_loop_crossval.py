"""The loop's rounds on each other's held-back frames: L1 of each model on each data set's val.

    .venv/bin/python tools/learning_loop_crossval.py WORK > WORK/crossval.json

Models: the shipped checkpoint and the two rounds' last.pt (tools/learning_loop.sh); data: the
val split of ds_interventions (the person's frames) and ds_uniform (frames drawn uniformly from
the drives). val_l1 is the trainer's (steering L1 + lambda_tau x throttle L1, Eq. 6), on every
val frame, unaugmented.
"""
import json
import pathlib
import sys

from monet_ros import configio
from monet_ros.training.config import TrainConfig
from monet_ros.training.data import build_datasets
from monet_ros.training.trainer import Trainer

CONFIG = 'study/levers/boxspawn_dagger_train_config.yaml'
SHIPPED = 'monet_ros/reference/monet_ref.pt'


def main(work):
    """Return {model: {data set: validate() row}}."""
    work = pathlib.Path(work)
    models = {'shipped': SHIPPED,
              'interventions round': str(work / 'rounds/interventions/checkpoints/last.pt'),
              'uniform round': str(work / 'rounds/uniform/checkpoints/last.pt')}
    base = configio.load_yaml(CONFIG)
    out = {}
    for name, ckpt in models.items():
        out[name] = {}
        for data in ('interventions', 'uniform'):
            cfg = configio.merge(TrainConfig, configio.from_dict(TrainConfig, base), {
                'init_checkpoint': ckpt, 'init_centre_latent': 0, 'max_val_batches': 0,
                'data': {'source': str(work / f'ds_{data}')}, 'threads': 1})
            train, val = build_datasets(cfg)
            trainer = Trainer(cfg, train_set=train, val_set=val, out_dir=work / 'crossval_tmp')
            row = trainer.validate()
            out[name][data] = {k: round(float(v), 5) for k, v in row.items()}
            out[name][data]['frames'] = len(val)
    return out


if __name__ == '__main__':
    if len(sys.argv) != 2:
        sys.exit('usage: tools/learning_loop_crossval.py WORK')
    json.dump(main(sys.argv[1]), sys.stdout, indent=1)
    print()
