"""Shard format round trip and atomicity, the synthetic data set, and the shift augmentation."""
import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from monet_ros.sensors.preprocess import preprocess_image, to_uint8
from monet_ros.training.augment import AugmentConfig, corrected_steering, shift_image, ShiftAugment
from monet_ros.training.data import SyntheticDataset
from monet_ros.training.shards import ShardDataset, ShardError, ShardWriter

S = 32


def _samples(n, seed=0, size=S):
    rng = np.random.default_rng(seed)
    return {
        'images': rng.integers(0, 256, (n, size, size), dtype=np.uint8),
        'maps': rng.integers(0, 256, (n, 64, 64, 3), dtype=np.uint8),
        'actions': rng.uniform(-1, 1, (n, 2)).astype(np.float32),
        'stamps': np.arange(n, dtype=np.int64) * 83_000_000 + 10 ** 18,
        'tasks': rng.integers(-1, 5, n).astype(np.int8),
    }


def _write(path, train, val, **kw):
    with ShardWriter(path, image_size=S, task_names=['ST', 'SI', 'LT', 'RT', 'CA'], **kw) as w:
        # Two appends per split, one batched and one per-sample, exercise both paths.
        w.append_batch('train', **{k: v[:-1] for k, v in train.items()})
        w.append('train', image=train['images'][-1], topology_map=train['maps'][-1],
                 action=train['actions'][-1], stamp=train['stamps'][-1],
                 task=train['tasks'][-1])
        w.append_batch('val', **val)
    return path


def test_round_trip(tmp_path):
    """What the writer stores comes back: scaled images and maps, exact actions, stamps, tasks."""
    train, val = _samples(7, 1), _samples(3, 2)
    out = _write(tmp_path / 'ds', train, val, meta={'source': 'unit test'})
    assert sorted(p.name for p in tmp_path.iterdir()) == ['ds']  # no temp dir left behind
    ds = ShardDataset(out, 'train')
    assert len(ds) == 7 and len(ShardDataset(out, 'val')) == 3
    assert ds.manifest['meta'] == {'source': 'unit test'}
    for i in (0, 6):
        s = ds[i]
        assert s['image'].dtype == torch.float32 and s['image'].shape == (1, S, S)
        assert s['map'].shape == (3, 64, 64)
        np.testing.assert_allclose(s['image'][0].numpy(),
                                   train['images'][i] * (2 / 255) - 1, atol=1e-6)
        np.testing.assert_allclose(s['map'].numpy(),
                                   train['maps'][i].transpose(2, 0, 1) / 255, atol=1e-6)
        np.testing.assert_array_equal(s['action'].numpy(), train['actions'][i])
        assert s['task'] == train['tasks'][i]
    np.testing.assert_array_equal(ds.arrays['stamps'], train['stamps'])
    v = ShardDataset(out, 'val')
    np.testing.assert_array_equal(v.tasks, val['tasks'])
    batch = next(iter(torch.utils.data.DataLoader(ds, batch_size=4)))
    assert batch['image'].shape == (4, 1, S, S) and batch['task'].shape == (4,)


def test_preprocessed_frames_survive_uint8_storage():
    """preprocess_image output is exactly representable as uint8 (the 1/255 grid)."""
    frame = np.random.default_rng(3).integers(0, 256, (480, 640), dtype=np.uint8)
    image = preprocess_image(frame)
    restored = to_uint8(image).astype(np.float32) * (2 / 255) - 1
    np.testing.assert_allclose(restored, image, atol=1e-6)


def test_exception_inside_writer_leaves_nothing(tmp_path):
    """An exception while writing removes the temporary directory; no output appears."""
    with pytest.raises(RuntimeError):
        with ShardWriter(tmp_path / 'ds', image_size=S) as w:
            w.append_batch('train', **_samples(2))
            raise RuntimeError('disk full')
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
def test_killed_writer_leaves_no_complete_looking_dir(tmp_path):
    """A writer killed mid-way leaves only a partial sibling that readers refuse."""
    code = (
        'import os, signal, numpy as np\n'
        'from monet_ros.training.shards import ShardWriter\n'
        f'w = ShardWriter({str(tmp_path / "ds")!r}, image_size={S})\n'
        f'w.append_batch("train", images=np.zeros((3, {S}, {S}), np.uint8),\n'
        '                maps=np.zeros((3, 64, 64, 3), np.uint8),\n'
        '                actions=np.zeros((3, 2), np.float32), stamps=np.arange(3))\n'
        'os.kill(os.getpid(), signal.SIGKILL)\n')
    proc = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == -9, proc.stderr
    assert not (tmp_path / 'ds').exists()
    leftovers = list(tmp_path.iterdir())
    assert len(leftovers) == 1 and leftovers[0].name.startswith('.ds.partial-')
    with pytest.raises(ShardError, match='manifest.json: missing'):
        ShardDataset(leftovers[0], 'train')


def test_existing_output_is_refused_or_replaced(tmp_path):
    """An existing data set is not overwritten unless asked; when asked it is replaced whole."""
    out = _write(tmp_path / 'ds', _samples(3), _samples(2))
    with pytest.raises(ShardError, match='already exists'):
        ShardWriter(out, image_size=S)
    _write(out, _samples(5), _samples(1), overwrite=True)
    assert len(ShardDataset(out, 'train')) == 5
    assert sorted(p.name for p in tmp_path.iterdir()) == ['ds']


def test_reader_errors_are_clear(tmp_path):
    """Missing dir, foreign manifest, wrong version, missing split, truncated array."""
    with pytest.raises(ShardError, match='not a directory'):
        ShardDataset(tmp_path / 'nope')
    out = _write(tmp_path / 'ds', _samples(4), _samples(2))
    with pytest.raises(ShardError, match="no split 'test'"):
        ShardDataset(out, 'test')
    manifest = json.loads((out / 'manifest.json').read_text())
    (out / 'manifest.json').write_text(json.dumps({**manifest, 'version': 99}))
    with pytest.raises(ShardError, match='unsupported version 99'):
        ShardDataset(out)
    (out / 'manifest.json').write_text(json.dumps({**manifest, 'format': 'other'}))
    with pytest.raises(ShardError, match='not a monet_ros.shards manifest'):
        ShardDataset(out)
    (out / 'manifest.json').write_text(json.dumps({**manifest, 'splits': {
        'train': {'count': 5}, 'val': {'count': 2}}}))
    with pytest.raises(ShardError, match=r'images.npy: expected uint8 \(5, 32, 32\)'):
        ShardDataset(out)
    (out / 'manifest.json').write_text(json.dumps(manifest))
    (out / 'train' / 'actions.npy').unlink()
    with pytest.raises(ShardError, match='actions.npy: missing'):
        ShardDataset(out)


def test_writer_rejects_bad_samples(tmp_path):
    """Wrong dtype, wrong shape, out-of-range actions and unknown splits are refused."""
    with ShardWriter(tmp_path / 'ds', image_size=S) as w:
        good = _samples(2)
        with pytest.raises(ShardError, match='images: expected uint8'):
            w.append_batch('train', **{**good, 'images': good['images'].astype(np.float32)})
        with pytest.raises(ShardError, match='maps: expected shape'):
            w.append_batch('train', **{**good, 'maps': good['maps'][:, :32]})
        with pytest.raises(ShardError, match=r'within \[-1, 1\]'):
            w.append_batch('train', **{**good, 'actions': good['actions'] * 3})
        with pytest.raises(ShardError, match='split must be one of'):
            w.append_batch('test', **good)
    assert len(ShardDataset(tmp_path / 'ds', 'train')) == 0


def test_shift_moves_content_right_and_replicates_edge():
    """A positive shift moves column x to x + dx; vacated columns copy the edge."""
    image = np.arange(12, dtype=np.float32).reshape(1, 2, 6)
    out = shift_image(image, 2)
    np.testing.assert_array_equal(out[0, 0], [0, 0, 0, 1, 2, 3])
    np.testing.assert_array_equal(shift_image(image, -2)[0, 1], [8, 9, 10, 11, 11, 11])
    with pytest.raises(ValueError, match='does not fit'):
        shift_image(image, 6)


def test_steering_sign_convention():
    """Road shifted right in the view (car left of its line) -> correction steers right (-)."""
    road = np.full((1, 8, 40), -1.0, dtype=np.float32)
    road[..., 18:22] = 1.0  # road straight ahead
    shifted = shift_image(road, 10)
    assert shifted[0, 0].argmax() == 28  # the road now appears to the right
    assert corrected_steering(0.0, 10, 0.01) == pytest.approx(-0.1)  # steer right
    assert corrected_steering(0.0, -10, 0.01) == pytest.approx(0.1)  # steer left
    assert corrected_steering(0.95, -10, 0.01) == 1.0  # clipped to the normalised range


def test_augmentation_keeps_synthetic_labels_consistent():
    """Shifted synthetic samples, corrected with its gain, still obey steer = -offset/(S/2)."""
    size = 64
    cfg = AugmentConfig(probability=1.0, min_shift_px=4, max_shift_px=12,
                        steer_per_px=2.0 / size, straight_threshold=0.2)
    ds = SyntheticDataset(40, seed=5, image_size=size, augment=ShiftAugment(cfg), noise=0.0)
    shifted = 0
    for i in range(len(ds)):
        s = ds[i]
        steer = float(s['action'][0])
        raw_steer = float(ds.raw(i)[2][0])
        if abs(raw_steer) > 0.2:
            assert steer == raw_steer  # far from straight: left alone
            continue
        shifted += steer != raw_steer
        profile = s['image'][0].mean(0).numpy()
        cols = np.arange(size)
        weights = np.clip(profile + 1, 0, None) ** 4
        centre = float((weights * cols).sum() / weights.sum())
        assert steer == pytest.approx(-(centre - (size - 1) / 2) / (size / 2), abs=0.03)
    assert shifted >= 5


def test_augmentation_is_seeded_per_epoch_and_index():
    """Same (seed, epoch, index) -> same sample; another epoch draws another shift."""
    cfg = AugmentConfig(probability=1.0, min_shift_px=2, max_shift_px=20,
                        straight_threshold=1.0)
    a = SyntheticDataset(8, seed=1, image_size=S, augment=ShiftAugment(cfg))
    b = SyntheticDataset(8, seed=1, image_size=S, augment=ShiftAugment(cfg))
    assert all(torch.equal(a[i]['image'], b[i]['image']) for i in range(8))
    before = [a[i]['action'][0].item() for i in range(8)]
    a.set_epoch(1)
    assert [a[i]['action'][0].item() for i in range(8)] != before
    with pytest.raises(ValueError, match='min_shift_px <= max_shift_px'):
        AugmentConfig(min_shift_px=5, max_shift_px=2)
    too_wide = ShiftAugment(AugmentConfig(probability=1.0, straight_threshold=1.0))
    with pytest.raises(ValueError, match='does not fit an image 32 px wide'):
        SyntheticDataset(2, image_size=S, augment=too_wide)[0]


def test_synthetic_dataset_contract():
    """Sample dict keys, dtypes, ranges, determinism, and the documented answer."""
    ds = SyntheticDataset(5, seed=2, image_size=S)
    s = ds[3]
    assert set(s) == {'image', 'map', 'action', 'task'}
    assert s['image'].shape == (1, S, S) and s['map'].shape == (3, 64, 64)
    assert s['image'].min() >= -1 and s['image'].max() <= 1
    assert s['map'].min() >= 0 and s['map'].max() <= 1
    assert torch.equal(s['image'], SyntheticDataset(5, seed=2, image_size=S)[3]['image'])
    assert not torch.equal(s['image'], SyntheticDataset(5, seed=3, image_size=S)[3]['image'])
    with pytest.raises(IndexError):
        ds[5]
