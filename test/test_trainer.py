"""The trainer: it learns, resumes exactly, schedules the learning rate, and reads its config."""
import csv
import math

import numpy as np
import pytest
import torch

from monet_ros import cli, configio
from monet_ros.configio import ConfigError
from monet_ros.model.checkpoint import load_checkpoint
from monet_ros.model.losses import compute_losses
from monet_ros.training.config import (load_train_config, resolve_precision, ScheduleConfig,
                                       TrainConfig)
from monet_ros.training.data import SyntheticDataset
from monet_ros.training.shards import ShardWriter
from monet_ros.training.trainer import lr_lambda, Trainer, TrainingError

# A MoNet small enough for a 2-core machine: 64 px images (4 tokens), 8-wide tokens.
TINY = ['model.image_size=64', 'model.cnn_channels=8', 'model.planning_token_dim=8',
        'model.attn_dim=8', 'model.control_pre_hidden=[32, 32]', 'quiet=true', 'threads=1',
        'data.augment.enabled=false']


def tiny_cfg(*extra):
    """Return a TrainConfig for a tiny MoNet, plus ``extra`` overrides."""
    return load_train_config(None, TINY + list(extra))


def read_csv(path):
    """Return metrics.csv rows as dicts of floats."""
    with open(path, newline='') as f:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]


@pytest.mark.slow
def test_overfits_a_tiny_batch(tmp_path):
    """Training on 16 samples drives their L1 error down by far more than 5x."""
    cfg = tiny_cfg('batch_size=16', 'max_steps=150', 'eval_every=150', 'optim.lr=3e-3',
                   'model.attn_dropout=0.0')
    data = SyntheticDataset(16, seed=0, image_size=64)
    trainer = Trainer(cfg, train_set=data, val_set=data, out_dir=tmp_path)
    before = trainer.validate()['val_l1']
    row = trainer.fit()
    assert before > 0.1
    assert row['val_l1'] < before / 5, (before, row)
    assert row['train_l1'] < before / 3


def test_stop_step_keeps_the_long_schedule(tmp_path):
    """stop_step halts early with the learning rate of the max_steps schedule at that step."""
    cfg = tiny_cfg('batch_size=8', 'max_steps=10', 'stop_step=4', 'eval_every=2',
                   'schedule.kind=linear', 'schedule.final_factor=0.0', 'optim.lr=1e-3')
    data = SyntheticDataset(16, seed=0, image_size=64)
    trainer = Trainer(cfg, train_set=data, val_set=data, out_dir=tmp_path)
    trainer.fit()
    assert trainer.step == 4
    assert trainer.optimizer.param_groups[0]['lr'] == pytest.approx(1e-3 * (1 - 4 / 10))


def _run(out_dir, cfg, data, resume=None):
    trainer = Trainer(cfg, train_set=data['train'], val_set=data['val'], out_dir=out_dir)
    trainer.fit(resume=resume)
    return trainer


@pytest.mark.slow
def test_resume_equals_uninterrupted_training(tmp_path):
    """Stopping at step 4 (mid-epoch) and resuming gives bit-identical weights and metrics.

    Dropout, shift augmentation, warmup + cosine schedule and LGC are all on, so the RNG
    states, the data order, the scheduler and the running train-loss sums must all be restored.
    """
    cfg = tiny_cfg('batch_size=8', 'max_steps=8', 'eval_every=3', 'checkpoint_every=4',
                   'keep_checkpoints=0', 'schedule.kind=cosine', 'schedule.warmup_steps=2',
                   'data.augment.enabled=true', 'data.augment.probability=0.7',
                   'data.augment.min_shift_px=2', 'data.augment.max_shift_px=9',
                   'data.augment.straight_threshold=0.5', 'loss.lambda_lgc=0.1')
    from monet_ros.training.data import build_datasets
    train, val = build_datasets(configio.merge(TrainConfig, cfg, {'data': {
        'synthetic_train_size': 28, 'synthetic_val_size': 6}}))
    data = {'train': train, 'val': val}
    full = _run(tmp_path / 'full', cfg, data)
    # 3 steps per epoch: the checkpoint at step 4 is mid-epoch 1, and 4 -> 8 enters epoch 2.
    assert full.steps_per_epoch == 3 and train.epoch == 2
    ckpt = tmp_path / 'full' / 'checkpoints' / 'step_00000004.pt'
    # Resume into a copy of the run directory, as a user continuing a run would.
    part_dir = tmp_path / 'part'
    part_dir.mkdir()
    rows = (tmp_path / 'full' / 'metrics.csv').read_text().splitlines()
    (part_dir / 'metrics.csv').write_text('\n'.join(rows[:2]) + '\n')  # header + step 3
    torch.manual_seed(12345)  # a different global RNG state: resume must restore its own
    resumed = _run(part_dir, cfg, data, resume=ckpt)
    a, b = full.model.state_dict(), resumed.model.state_dict()
    assert a.keys() == b.keys()
    for name in a:
        assert torch.equal(a[name], b[name]), name
    full_rows, part_rows = read_csv(tmp_path / 'full' / 'metrics.csv'), read_csv(
        part_dir / 'metrics.csv')
    assert [r['step'] for r in part_rows] == [3, 6, 8]
    for x, y in zip(full_rows, part_rows):
        for key in ('train_l1', 'train_lgc', 'val_l1', 'lr', 'grad_norm'):
            assert x[key] == y[key], (key, x, y)
    # And the run moved: the weights are not the initial ones.
    init = load_checkpoint(ckpt)['model']
    assert any(not torch.equal(init[k], a[k]) for k in a)


def test_checkpoint_files_and_hooks(tmp_path):
    """Periodic, last and best checkpoints; keep_checkpoints; eval-hook columns in the CSV."""
    cfg = tiny_cfg('batch_size=8', 'max_steps=6', 'eval_every=2', 'checkpoint_every=2',
                   'keep_checkpoints=2')
    data = SyntheticDataset(16, seed=0, image_size=64)
    calls = []

    def eval_hook(trainer):
        return {'similarity_score': trainer.step / 10}

    trainer = Trainer(cfg, train_set=data, val_set=data, out_dir=tmp_path,
                      eval_hooks=[eval_hook], log_hooks=[lambda t, row: calls.append(row)])
    trainer.fit()
    names = sorted(p.name for p in (tmp_path / 'checkpoints').iterdir())
    assert names == ['best.pt', 'last.pt', 'step_00000004.pt', 'step_00000006.pt']
    rows = read_csv(tmp_path / 'metrics.csv')
    assert [r['step'] for r in rows] == [2, 4, 6]
    assert [r['similarity_score'] for r in rows] == [0.2, 0.4, 0.6]
    assert [r['step'] for r in calls] == [2, 4, 6]
    best = load_checkpoint(tmp_path / 'checkpoints' / 'best.pt')
    assert best['metrics']['best_val_l1'] == min(r['val_l1'] for r in rows)
    assert load_checkpoint(tmp_path / 'checkpoints' / 'last.pt')['step'] == 6
    # The resolved config sits beside the run and reads back to the same TrainConfig.
    assert load_train_config(tmp_path / 'config.yaml') == cfg


def test_non_finite_loss_stops_training(tmp_path):
    """A NaN loss raises TrainingError naming the step; no optimizer step touches weights."""
    cfg = tiny_cfg('batch_size=4', 'max_steps=3')
    data = SyntheticDataset(8, seed=0, image_size=64)

    def bad_loss(output, batch):
        losses = compute_losses(output, batch['action'], cfg.loss, cfg.model.variant)
        return {**losses, 'total': losses['total'] * math.nan}

    trainer = Trainer(cfg, train_set=data, val_set=data, out_dir=tmp_path, loss_fn=bad_loss)
    before = {k: v.detach().clone() for k, v in trainer.model.named_parameters()}
    with pytest.raises(TrainingError, match='step 1: non-finite gradient norm'):
        trainer.fit()
    assert all(torch.equal(before[k], v) for k, v in trainer.model.named_parameters())
    assert trainer.step == 0


def test_too_little_data_and_model_mismatch_are_refused(tmp_path):
    """Fewer samples than a batch, and resuming into another model config, fail clearly."""
    cfg = tiny_cfg('batch_size=16')
    with pytest.raises(TrainingError, match='make no full global batch of 16'):
        Trainer(cfg, train_set=SyntheticDataset(8, image_size=64),
                val_set=SyntheticDataset(8, image_size=64), out_dir=tmp_path)
    data = SyntheticDataset(8, image_size=64)
    small = tiny_cfg('batch_size=4', 'max_steps=1')
    Trainer(small, train_set=data, val_set=data, out_dir=tmp_path / 'a').fit()
    other = tiny_cfg('batch_size=4', 'max_steps=2', 'model.latent_dim=8')
    trainer = Trainer(other, train_set=data, val_set=data, out_dir=tmp_path / 'b')
    with pytest.raises(TrainingError, match=r"differs from this run in \['latent_dim'\]"):
        trainer.fit(resume=tmp_path / 'a' / 'checkpoints' / 'last.pt')


def test_lr_schedules():
    """Warmup, then constant / linear / cosine multipliers at known steps."""
    const = lr_lambda(ScheduleConfig(kind='constant', warmup_steps=4), 100)
    assert [const(s) for s in (0, 1, 3, 4, 99)] == [0.25, 0.5, 1.0, 1.0, 1.0]
    linear = lr_lambda(ScheduleConfig(kind='linear', final_factor=0.1), 100)
    assert linear(0) == 1.0 and linear(50) == pytest.approx(0.55)
    assert linear(100) == pytest.approx(0.1) and linear(500) == pytest.approx(0.1)
    cosine = lr_lambda(ScheduleConfig(kind='cosine', warmup_steps=10), 110)
    assert cosine(10) == 1.0 and cosine(60) == pytest.approx(0.5)
    assert cosine(110) == pytest.approx(0.0)
    with pytest.raises(ValueError, match="schedule.kind 'step'"):
        ScheduleConfig(kind='step')


def test_config_defaults_yaml_and_overrides(tmp_path):
    """Paper defaults; config/train.yaml equals them; overrides apply; typos are errors."""
    cfg = TrainConfig()
    assert (cfg.optim.lr, cfg.batch_size, cfg.optim.grad_clip, cfg.max_steps) == (
        3e-4, 512, 50.0, 650_000)
    assert (cfg.loss.lambda_tau, cfg.loss.lambda_lgc, cfg.loss.kappa) == (0.1, 5e-4, 0.5)
    import pathlib
    repo_yaml = pathlib.Path(__file__).resolve().parents[1] / 'config' / 'train.yaml'
    assert load_train_config(repo_yaml) == cfg
    over = load_train_config(repo_yaml, ['optim.lr=1e-3', 'model.variant=vitnet',
                                         'data.augment.min_shift_px=10', 'schedule.kind=linear'])
    assert over.optim.lr == 1e-3 and isinstance(over.optim.lr, float)
    assert over.model.variant == 'vitnet' and over.data.augment.min_shift_px == 10
    assert over.schedule.kind == 'linear' and over.batch_size == 512
    with pytest.raises(ConfigError, match=r"unknown key\(s\) \['lrr'\]"):
        load_train_config(None, ['optim.lrr=1'])
    with pytest.raises(ConfigError, match='TrainConfig.optim.lr: expected float'):
        load_train_config(None, ['optim.lr=fast'])
    with pytest.raises(ConfigError, match='expected int'):
        load_train_config(None, ['batch_size=big'])
    with pytest.raises(ValueError, match='model.variant'):
        load_train_config(None, ['model.variant=resnet'])
    bad = tmp_path / 'bad.yaml'
    bad.write_text('optim:\n  lr: 1.0e-3\n  momentum: 0.9\n')
    with pytest.raises(ConfigError, match="unknown key.*'momentum'"):
        load_train_config(bad)


def test_cli_trains_on_shards_and_resumes(tmp_path, capsys):
    """`monet-ros train --data DIR` runs end to end; --resume continues to a later max_steps."""
    rng = np.random.default_rng(0)
    with ShardWriter(tmp_path / 'ds', image_size=64) as w:
        for split, n in (('train', 12), ('val', 4)):
            w.append_batch(split, images=rng.integers(0, 256, (n, 64, 64), dtype=np.uint8),
                           maps=rng.integers(0, 256, (n, 64, 64, 3), dtype=np.uint8),
                           actions=rng.uniform(-1, 1, (n, 2)), stamps=np.arange(n))
    args = ['train', '--data', str(tmp_path / 'ds'), '--out', str(tmp_path / 'run')]
    overrides = [x for o in TINY + ['batch_size=4', 'max_steps=2', 'eval_every=1']
                 for x in ('-o', o)]
    assert cli.main(args + overrides) == 0
    assert 'trained to step 2' in capsys.readouterr().out
    last = tmp_path / 'run' / 'checkpoints' / 'last.pt'
    # Resume without --config: the checkpoint's own train_cfg, with max_steps raised.
    assert cli.main(['train', '--out', str(tmp_path / 'run'), '--resume', str(last),
                     '-o', 'max_steps=4']) == 0
    assert [r['step'] for r in read_csv(tmp_path / 'run' / 'metrics.csv')] == [1, 2, 3, 4]
    assert load_checkpoint(last)['step'] == 4
    # Bad input: one clear line, exit code 2.
    assert cli.main(args + ['-o', 'optim.lrr=1']) == 2
    assert "unknown key(s) ['lrr']" in capsys.readouterr().err
    assert cli.main(['train', '--data', str(tmp_path / 'nope'), '--out',
                     str(tmp_path / 'r2')] + overrides) == 2
    assert 'nope: not a directory' in capsys.readouterr().err
    assert cli.main(args + overrides + ['-o', 'model.image_size=96']) == 2
    assert 'model expects model.image_size=96' in capsys.readouterr().err
    assert cli.main(args + overrides + ['-o', 'data.augment.enabled=true']) == 2
    assert 'max_shift_px=100 does not fit model.image_size=64' in capsys.readouterr().err


def test_metrics_say_whether_h_d_collapsed(tmp_path):
    """Every evaluation logs the LGC positive-pair fraction and h_d's mean-vector energy."""
    cfg = tiny_cfg('batch_size=8', 'max_steps=4', 'eval_every=2', 'loss.pair_features=centred')
    data = SyntheticDataset(16, seed=0, image_size=64)
    Trainer(cfg, train_set=data, val_set=data, out_dir=tmp_path).fit()
    rows = read_csv(tmp_path / 'metrics.csv')
    assert len(rows) == 2
    for row in rows:
        assert 0.0 <= row['lgc_positive_fraction'] <= 1.0
        assert 0.0 < row['val_hd_mean_energy'] <= 1.0 + 1e-9
        # The synthetic set has ST, LT and RT frames: a score between 1 and 3e/(e+2).
        assert 1.0 - 1e-9 <= row['val_hd_score'] <= 3 * math.e / (math.e + 2) + 1e-9


def test_hd_score_is_the_rsm_score_of_the_validation_latents(tmp_path):
    """val_hd_score equals the similarity score computed by hand from the same h_d."""
    from monet_ros.model.rsm import class_similarity
    from monet_ros.training.data import TASK_NAMES
    cfg = tiny_cfg('batch_size=8', 'max_steps=2', 'eval_every=2', 'val_batch_size=16')
    data = SyntheticDataset(16, seed=0, image_size=64)
    trainer = Trainer(cfg, train_set=data, val_set=data, out_dir=tmp_path)
    row = trainer.fit()
    model = trainer.model.eval()
    samples = [data[i] for i in range(len(data))]
    with torch.no_grad():
        h = model(torch.stack([torch.as_tensor(s['image']) for s in samples]),
                  torch.stack([torch.as_tensor(s['map']) for s in samples])).latent_decision
    labels = [TASK_NAMES[s['task']] for s in samples]
    expected = class_similarity(h.numpy(), labels, classes=[c for c in ('ST', 'LT', 'RT')
                                                            if c in labels]).score
    assert row['val_hd_score'] == pytest.approx(expected, abs=1e-6)


def test_bf16_autocast_trains_and_keeps_fp32_weights(tmp_path):
    """precision=bf16 runs the forward in bfloat16; weights, losses and metrics stay fp32."""
    cfg = tiny_cfg('batch_size=8', 'max_steps=3', 'eval_every=3', 'precision=bf16')
    data = SyntheticDataset(16, seed=0, image_size=64)
    trainer = Trainer(cfg, train_set=data, val_set=data, out_dir=tmp_path)
    seen = []
    loss_fn = trainer.loss_fn
    trainer.loss_fn = lambda out, batch: seen.append(out.action.dtype) or loss_fn(out, batch)
    row = trainer.fit()
    assert seen == [torch.float32] * 3  # losses see fp32 copies of the bf16 outputs
    assert all(p.dtype == torch.float32 for p in trainer.model.parameters())
    assert math.isfinite(row['val_l1'])
    with pytest.raises(ValueError, match='precision'):
        tiny_cfg('precision=fp8')


def test_channels_last_trains_as_contiguous_does_and_saves_contiguous_weights(tmp_path):
    """memory_format=channels_last: the convolutions' weights and batches NHWC, the same losses
    and weights as contiguous (NCHW) to float rounding, and checkpoints contiguous."""
    runs = {}
    for fmt in ('contiguous', 'channels_last'):
        cfg = tiny_cfg('batch_size=8', 'max_steps=4', 'eval_every=4', f'memory_format={fmt}',
                       'model.attn_dropout=0.0')
        data = SyntheticDataset(16, seed=0, image_size=64)
        trainer = Trainer(cfg, train_set=data, val_set=data, out_dir=tmp_path / fmt)
        conv = trainer.model.perception.image_cnn[4].weight     # 8 channels in and out
        assert conv.is_contiguous(memory_format=_FORMATS[fmt])
        assert conv.is_contiguous() == (fmt == 'contiguous')
        losses = [trainer.train_step(batch)['total'] for batch, _ in
                  zip(trainer._epoch_batches(0, 0), range(4))]
        path = trainer.save('last.pt')
        runs[fmt] = losses, {k: v.clone() for k, v in trainer.model.state_dict().items()}, path
    (a, wa, _), (b, wb, pb) = runs['contiguous'], runs['channels_last']
    assert np.allclose(a, b, rtol=1e-5, atol=1e-6), (a, b)
    for key in wa:
        assert torch.allclose(wa[key].float(), wb[key].float(), rtol=1e-4, atol=1e-5), key
    # The checkpoint holds contiguous tensors with the channels_last model's values.
    stored = load_checkpoint(pb)['model']
    for key, value in stored.items():
        assert value.is_contiguous(), key
        assert torch.equal(value, wb[key]), key
    with pytest.raises(ValueError, match='memory_format'):
        tiny_cfg('memory_format=nhwc')


_FORMATS = {'contiguous': torch.contiguous_format, 'channels_last': torch.channels_last}


def fitted_tiny_run(out_dir):
    """Return (data, trainer, last.pt path) of a 2-step tiny run on synthetic data."""
    data = SyntheticDataset(16, seed=0, image_size=64)
    trainer = Trainer(tiny_cfg('batch_size=8', 'max_steps=2', 'eval_every=2'), train_set=data,
                      val_set=data, out_dir=out_dir)
    trainer.fit()
    return data, trainer, out_dir / 'checkpoints' / 'last.pt'


def test_init_checkpoint_starts_from_weights_with_a_fresh_optimizer(tmp_path):
    """init_checkpoint copies the weights only: step 0, fresh Adam; a foreign config is refused."""
    data, first, path = fitted_tiny_run(tmp_path / 'a')
    tuned = Trainer(tiny_cfg('batch_size=8', 'max_steps=2', f'init_checkpoint={path}'),
                    train_set=data, val_set=data, out_dir=tmp_path / 'b')
    assert tuned.step == 0 and not tuned.optimizer.state
    for a, b in zip(first.model.state_dict().values(), tuned.model.state_dict().values()):
        torch.testing.assert_close(a, b)
    with pytest.raises(TrainingError, match='model_cfg differs'):
        Trainer(tiny_cfg('batch_size=8', 'max_steps=2', f'init_checkpoint={path}',
                         'model.latent_dim=8'), train_set=data, val_set=data,
                out_dir=tmp_path / 'c')


def test_init_centre_latent_moves_the_h_d_mean_and_keeps_the_policy(tmp_path):
    """init_centre_latent: the fine-tune starts from the same actions with h_d's mean moved."""
    data, first, path = fitted_tiny_run(tmp_path / 'a')
    tuned = Trainer(tiny_cfg('batch_size=8', 'max_steps=2', f'init_checkpoint={path}',
                             'init_centre_latent=16'),
                    train_set=data, val_set=data, out_dir=tmp_path / 'b')
    batch = next(iter(torch.utils.data.DataLoader(data, batch_size=16)))
    with torch.no_grad():
        old = first.model.eval()(batch['image'], batch['map'])
        new = tuned.model.eval()(batch['image'], batch['map'])
    torch.testing.assert_close(new.action, old.action, rtol=0, atol=1e-5)
    torch.testing.assert_close(new.latent_decision.mean(dim=0),
                               torch.zeros(new.latent_decision.shape[1]), rtol=0, atol=1e-5)
    torch.testing.assert_close(torch.tensor(tuned.latent_mean_moved),
                               old.latent_decision.mean(dim=0), rtol=0, atol=1e-5)
    with pytest.raises(ValueError, match='init_checkpoint'):
        tiny_cfg('init_centre_latent=16')


def test_balanced_sampling_draws_every_task_equally_and_reproducibly(tmp_path):
    """data.balance_tasks: a 90/10 split of two tasks is drawn about 50/50, the same per seed."""
    from monet_ros.training.shards import ShardDataset
    rng = np.random.default_rng(0)
    n = 200
    tasks = np.where(np.arange(n) < 180, 0, 4).astype(np.int8)  # 180 ST, 20 CA
    with ShardWriter(tmp_path / 'ds', image_size=64) as w:
        w.append_batch('train', images=rng.integers(0, 256, (n, 64, 64), dtype=np.uint8),
                       maps=rng.integers(0, 256, (n, 64, 64, 3), dtype=np.uint8),
                       actions=rng.uniform(-1, 1, (n, 2)), stamps=np.arange(n), tasks=tasks)
    data = ShardDataset(tmp_path / 'ds', 'train')

    def epoch_indices(balance, seed=0, epoch=0):
        cfg = tiny_cfg('batch_size=10', 'max_steps=2', f'seed={seed}',
                       f'data.balance_tasks={str(balance).lower()}')
        trainer = Trainer(cfg, train_set=data, val_set=data, out_dir=tmp_path / 'run')
        return trainer._balanced(epoch) if balance else list(trainer.sampler)
    drawn = epoch_indices(True)
    assert len(drawn) == n
    share_ca = float(np.mean(tasks[drawn] == 4))
    assert 0.4 < share_ca < 0.6  # 0.1 without balancing
    assert drawn == epoch_indices(True)  # same seed and epoch: the same draw (exact resume)
    assert drawn != epoch_indices(True, epoch=1)
    assert float(np.mean(tasks[epoch_indices(False)] == 4)) == pytest.approx(0.1)
    weighted = Trainer(tiny_cfg('batch_size=10', 'max_steps=2', 'data.balance_tasks=true',
                                'data.task_weights.CA=3'),
                       train_set=data, val_set=data, out_dir=tmp_path / 'w')._balanced(0)
    assert 0.65 < float(np.mean(tasks[weighted] == 4)) < 0.85  # 3:1, i.e. 0.75 of the draw
    with pytest.raises(ValueError, match='needs data.balance_tasks'):
        tiny_cfg('data.task_weights.CA=2')
    with pytest.raises(ValueError, match='unknown task'):
        tiny_cfg('data.balance_tasks=true', 'data.task_weights.XX=2')
    cfg = tiny_cfg('batch_size=8', 'max_steps=1', 'data.balance_tasks=true')
    with pytest.raises(TrainingError, match='task labels'):
        synthetic = SyntheticDataset(16, seed=0, image_size=64)
        Trainer(cfg, train_set=synthetic, val_set=synthetic, out_dir=tmp_path / 's').fit()


@pytest.mark.slow
def test_checkpoint_from_before_a_new_switch_still_initialises_and_resumes(tmp_path):
    """A model_cfg without a later field (e.g. planning_norm) means that field's default."""
    data = SyntheticDataset(16, seed=0, image_size=64)
    first = Trainer(tiny_cfg('batch_size=8', 'max_steps=4', 'stop_step=2', 'eval_every=2'),
                    train_set=data, val_set=data, out_dir=tmp_path / 'a')
    first.fit()
    path = tmp_path / 'a' / 'checkpoints' / 'last.pt'
    ckpt = load_checkpoint(path)
    del ckpt['model_cfg']['planning_norm']
    from monet_ros.model.checkpoint import save_checkpoint
    old = tmp_path / 'old.pt'
    save_checkpoint(ckpt, old)
    Trainer(tiny_cfg('batch_size=8', 'max_steps=2', f'init_checkpoint={old}'), train_set=data,
            val_set=data, out_dir=tmp_path / 'b')
    resumed = Trainer(tiny_cfg('batch_size=8', 'max_steps=4', 'eval_every=2'), train_set=data,
                      val_set=data, out_dir=tmp_path / 'a')
    assert resumed.resume(old)['step'] == 2
    with pytest.raises(TrainingError, match='planning_norm'):
        Trainer(tiny_cfg('batch_size=8', 'max_steps=2', f'init_checkpoint={old}',
                         'model.planning_norm=matrix'), train_set=data, val_set=data,
                out_dir=tmp_path / 'c')


def test_precision_auto_is_bf16_only_where_the_cpu_has_native_bf16(tmp_path):
    """'auto' resolves by the CPU's flags and the config keeps the resolved value."""
    amd, xeon = tmp_path / 'amd', tmp_path / 'xeon'
    amd.write_text('processor\t: 0\nflags\t\t: fpu sse2 avx2 fma\n')
    xeon.write_text('processor\t: 0\nflags\t\t: fpu avx2 avx512f avx512_bf16 amx_tile\n')
    assert resolve_precision('auto', str(amd)) == 'fp32'
    assert resolve_precision('auto', str(xeon)) == 'bf16'
    assert resolve_precision('auto', str(tmp_path / 'missing')) == 'fp32'
    assert resolve_precision('bf16', str(amd)) == 'bf16'  # named: kept
    assert TrainConfig(precision='auto').precision in ('fp32', 'bf16')
    with pytest.raises(ValueError, match='precision'):
        TrainConfig(precision='fp16')
