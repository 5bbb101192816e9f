"""End to end: monet-ros collect -> build-dataset -> train (augmented), val L1 falls."""
import csv
import json

import numpy as np
import pytest
import yaml

from monet_ros import cli
from monet_ros.bags import messages as m
from monet_ros.bags.reader import open_bag
from monet_ros.sensors.preprocess import preprocess_image, PreprocessConfig, to_uint8
from monet_ros.training.data import TASK_NAMES
from monet_ros.training.shards import ShardDataset

# 96 px model inputs (a 2x2 token grid) and narrow layers keep training to seconds on a CPU;
# the shift augmentation is scaled from the authors' 50-100 px of 224 to this size.
IMAGE = 96
TINY = ['-o', f'model.image_size={IMAGE}', '-o', 'model.cnn_channels=8', '-o', 'model.attn_dim=8',
        '-o', 'model.map_feature_dim=8', '-o', 'model.planning_token_dim=8',
        '-o', 'model.latent_dim=4', '-o', 'model.control_pre_hidden=[32, 32]',
        '-o', 'model.attn_dropout=0.0', '-o', 'batch_size=32', '-o', 'val_batch_size=128',
        '-o', 'max_steps=60', '-o', 'eval_every=5', '-o', 'checkpoint_every=60',
        '-o', 'optim.lr=1e-3', '-o', 'threads=1',
        '-o', 'data.augment.min_shift_px=20', '-o', 'data.augment.max_shift_px=40',
        '-o', 'data.augment.steer_per_px=0.009']


@pytest.fixture(scope='module')
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp('e2e')
    bag, ds = root / 'bag', root / 'ds'
    assert cli.main(['collect', '--out', str(bag), '--minutes', '0.5', '--seed', '1',
                     '-o', 'fsync=false', '--quiet']) == 0
    assert cli.main(['build-dataset', str(bag), '--out', str(ds), '--image-size', str(IMAGE),
                     '--block-s', '3', '--quiet']) == 0
    return bag, ds


@pytest.mark.slow
def test_dataset_matches_the_bag(dataset):
    """Frames in = out + dropped; tasks, commands and images are the bag's, frame by frame."""
    bag, ds = dataset
    manifest = json.loads((ds / 'manifest.json').read_text())
    meta = manifest['meta']
    frames, commands, labels = {}, {}, {}
    with open_bag(bag) as b:
        n_camera = b.topics['/camera/image_raw'].count
        for msg in b.messages(['/camera/image_raw', '/rc/command', '/sim/task']):
            if msg.topic == '/camera/image_raw':
                frames[msg.stamp_ns] = msg
            elif msg.topic == '/rc/command':
                commands[msg.stamp_ns] = m.msg_to_command(msg.decode())[:2]
            else:
                labels[msg.stamp_ns] = msg.decode().data
    out = {s: manifest['splits'][s]['count'] for s in ('train', 'val')}
    assert meta['frames_in'] == n_camera
    assert n_camera == out['train'] + out['val'] + sum(meta['dropped'].values())
    # Perturbed frames are the only drops a clean sim recording has.
    assert set(k for k, v in meta['dropped'].items() if v) <= {'perturbation'}
    pre = PreprocessConfig(output_size=IMAGE)
    seen = {name: 0 for name in TASK_NAMES}
    for split in ('train', 'val'):
        ds_split = ShardDataset(ds, split)
        stamps = np.asarray(ds_split.arrays['stamps'])
        for row, stamp in enumerate(stamps.tolist()):
            # The sim stamps each command with the frame it was computed from.
            np.testing.assert_allclose(ds_split.arrays['actions'][row], commands[stamp],
                                       atol=1e-6)
            assert TASK_NAMES[ds_split.arrays['tasks'][row]] == labels[stamp]
            seen[labels[stamp]] += 1
        for row in (0, len(stamps) - 1):
            raw = m.image_to_numpy(frames[int(stamps[row])].decode())
            np.testing.assert_array_equal(ds_split.arrays['images'][row],
                                          to_uint8(preprocess_image(raw, pre)))
    totals = {name: sum(meta['counts'][s]['tasks'][name] for s in ('train', 'val'))
              for name in TASK_NAMES}
    assert totals == seen
    assert 0.1 <= out['val'] / (out['train'] + out['val']) <= 0.3


def _all_maps(ds):
    stamps, maps = [], []
    for split in ('train', 'val'):
        part = ShardDataset(ds, split)
        stamps.append(np.asarray(part.arrays['stamps']))
        maps.append(np.asarray(part.arrays['maps']))
    return np.concatenate(stamps), np.concatenate(maps).astype(int)


@pytest.mark.slow
def test_maps_rendered_from_poses_match_the_recorded_ones(dataset, tmp_path):
    """The car-bag path (maps from poses + road graph) reproduces the sim's planned-route maps."""
    bag, ds = dataset
    rendered = tmp_path / 'rendered'
    assert cli.main(['build-dataset', str(bag), '--out', str(rendered), '--image-size',
                     str(IMAGE), '--map-source', 'render', '--world', 'env1', '--hash', 'stat',
                     '--quiet']) == 0
    meta = json.loads((rendered / 'manifest.json').read_text())['meta']
    assert meta['dropped']['route_ends'] > 0  # the last 12 m of the drive
    stamps_a, maps_a = _all_maps(ds)
    stamps_b, maps_b = _all_maps(rendered)
    row = {int(s): i for i, s in enumerate(stamps_a)}
    maps_a = maps_a[[row[int(s)] for s in stamps_b]]
    diff = np.abs(maps_a - maps_b).mean(axis=(1, 2, 3))
    assert np.percentile(diff, 99) < 2.0, np.percentile(diff, [50, 99])

    def red(x):
        return (x[..., 0] > 150) & (x[..., 1] < 100)
    iou = (red(maps_a) & red(maps_b)).sum((1, 2)) / np.maximum(
        (red(maps_a) | red(maps_b)).sum((1, 2)), 1)
    assert np.percentile(iou, 5) > 0.9


@pytest.mark.slow
def test_train_on_the_dataset_val_l1_falls(dataset, tmp_path, capsys):
    """`monet-ros train --data DIR` runs from the shards with augmentation; val L1 falls."""
    _, ds = dataset
    run = tmp_path / 'run'
    assert cli.main(['train', '--data', str(ds), '--out', str(run), '--quiet', *TINY]) == 0
    assert 'trained to step 60' in capsys.readouterr().out
    resolved = yaml.safe_load((run / 'config.yaml').read_text())
    assert resolved['data']['source'] == str(ds) and resolved['data']['augment']['enabled']
    with open(run / 'metrics.csv', newline='') as f:
        val = [float(r['val_l1']) for r in csv.DictReader(f)]
    assert len(val) == 12 and all(np.isfinite(val))
    print('val_l1 per 5 steps:', ' '.join(f'{v:.3f}' for v in val))
    assert min(val[1:]) < 0.85 * val[0], val
    assert (run / 'checkpoints' / 'best.pt').is_file()


def test_train_refuses_shards_of_another_size(dataset, tmp_path, capsys):
    """Shards made for 96 px inputs and a 224 px model: one clear line, exit 2."""
    _, ds = dataset
    code = cli.main(['train', '--data', str(ds), '--out', str(tmp_path / 'run'), '--quiet',
                     '-o', 'max_steps=1', '-o', 'batch_size=8'])
    assert code == 2
    assert f'images are {IMAGE} px' in capsys.readouterr().err
