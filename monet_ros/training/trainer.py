"""The one trainer: Adam + LambdaLR + gradient clipping, evaluation, checkpoints, exact resume.

Model-agnostic: any module whose ``forward(image, topology_map)`` returns an object with an
``action`` (B, 2) and a loss function ``loss_fn(output, batch) -> {'total', 'imitation', ...}``.
Runs in one process or under torchrun (DistributedDataParallel, gloo, loopback only); rank 0
writes every file. Evaluation and logging are extended through hooks.
"""
import csv
import math
import os
import pathlib
import sys
import time

import torch
import torch.distributed as dist
from torch.utils.data import DataLoader, DistributedSampler

from monet_ros import configio
from monet_ros.model.checkpoint import load_checkpoint, make_checkpoint, save_checkpoint
from monet_ros.training.data import TASK_NAMES as DEFAULT_TASK_NAMES
from monet_ros.training.seed import get_rng_state, seed_everything, set_rng_state

CORE_COLUMNS = ('step', 'epoch', 'train_l1', 'train_lgc', 'train_loss', 'val_l1',
                'val_steer_l1', 'val_throttle_l1', 'lr', 'grad_norm', 'elapsed_s')
LOOPBACK = ('127.0.0.1', 'localhost')
_MEMORY_FORMATS = {'channels_last': torch.channels_last, 'contiguous': torch.contiguous_format}


class TrainingError(RuntimeError):
    """Training cannot go on (non-finite loss, too little data, mismatched resume)."""


def lr_lambda(schedule, max_steps):
    """Return the LambdaLR multiplier ``f(step)`` that ``schedule`` (ScheduleConfig) describes."""
    warmup = schedule.warmup_steps
    final = schedule.final_factor
    span = max(1, max_steps - warmup)

    def factor(step):
        if step < warmup:
            return (step + 1) / warmup
        progress = min(1.0, (step - warmup) / span)
        if schedule.kind == 'linear':
            return 1.0 - (1.0 - final) * progress
        if schedule.kind == 'cosine':
            return final + (1.0 - final) * 0.5 * (1.0 + math.cos(math.pi * progress))
        return 1.0
    return factor


def default_loss_fn(train_cfg):
    """Return the paper's objective for ``train_cfg.model.variant`` (model.losses)."""
    from monet_ros.model.losses import compute_losses

    def loss_fn(output, batch):
        return compute_losses(output, batch['action'], train_cfg.loss, train_cfg.model.variant)
    return loss_fn


def init_distributed():
    """Join the torchrun process group (gloo, loopback only) when WORLD_SIZE > 1.

    Returns (rank, world_size); (0, 1) without torchrun.
    """
    world = int(os.environ.get('WORLD_SIZE', '1'))
    if world <= 1:
        return 0, 1
    if dist.is_initialized():
        return dist.get_rank(), dist.get_world_size()
    addr = os.environ.get('MASTER_ADDR', '')
    if addr not in LOOPBACK:
        raise TrainingError(f'MASTER_ADDR={addr!r}: distributed training is loopback-only here '
                            '(use --master_addr 127.0.0.1)')
    # Keep gloo's own sockets on the loopback interface too.
    os.environ.setdefault('GLOO_SOCKET_IFNAME', 'lo')
    dist.init_process_group('gloo', init_method='env://')
    return dist.get_rank(), dist.get_world_size()


def _world():
    if dist.is_available() and dist.is_initialized():
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


def _all_reduce_sum(values):
    """Sum a list of floats over ranks (a no-op in one process)."""
    tensor = torch.tensor(values, dtype=torch.float64)
    if _world()[1] > 1:
        dist.all_reduce(tensor)
    return tensor.tolist()


class Trainer:
    """Train ``model`` on ``train_set``, evaluate on ``val_set``, write RUN_DIR files on rank 0.

    RUN_DIR holds config.yaml (the resolved TrainConfig), metrics.csv (one row per evaluation)
    and checkpoints/{step_XXXXXXXX.pt, last.pt, best.pt}. ``eval_hooks`` are called as
    ``hook(trainer) -> dict`` at every evaluation on rank 0 only (no collectives inside), their
    values join the metrics row; ``log_hooks`` are called as ``hook(trainer, row)`` after it.
    """

    def __init__(self, cfg, *, train_set, val_set, out_dir, model=None, loss_fn=None,
                 eval_hooks=(), log_hooks=()):
        self.cfg = cfg
        self.rank, self.world_size = _world()
        if cfg.threads:
            torch.set_num_threads(cfg.threads)
        if cfg.batch_size % self.world_size:
            raise TrainingError(f'batch_size {cfg.batch_size} is not divisible by the '
                                f'{self.world_size} ranks')
        self.rank_batch = cfg.batch_size // self.world_size
        self.latent_mean_moved = None  # the h_d mean moved into control (init_centre_latent)
        if model is None:
            from monet_ros.model.network import build_model
            seed_everything(cfg.seed)
            model = build_model(cfg.model)
            if cfg.init_checkpoint:
                self._init_weights(model, cfg.init_checkpoint, cfg.model)
                if cfg.init_centre_latent:
                    self.latent_mean_moved = _move_latent_mean(model, train_set,
                                                               cfg.init_centre_latent)
        # The activations' layout (TrainConfig.memory_format): the weights move with it, each
        # batch is laid out alike (_laid_out), checkpoints store contiguous copies.
        self.memory_format = _MEMORY_FORMATS[cfg.memory_format]
        model.to(memory_format=self.memory_format)
        self.model = model
        self.model_cfg = getattr(model, 'cfg', cfg.model)
        self.train_set = train_set
        self.val_set = val_set
        self.loss_fn = loss_fn or default_loss_fn(cfg)
        self.eval_hooks = list(eval_hooks)
        self.log_hooks = list(log_hooks)
        self.out_dir = pathlib.Path(out_dir)
        self.ckpt_dir = self.out_dir / 'checkpoints'

        self.sampler = DistributedSampler(train_set, num_replicas=self.world_size,
                                          rank=self.rank, shuffle=True, seed=cfg.seed,
                                          drop_last=True)
        self.steps_per_epoch = len(self.sampler) // self.rank_batch
        if self.steps_per_epoch < 1:
            raise TrainingError(f'{len(train_set)} training samples make no full global batch '
                                f'of {cfg.batch_size}')

        if self.world_size > 1:
            # DDP's default syncs buffers from rank 0 at every forward (BN running stats follow
            # rank 0); sync_buffers() does it again after the last step and before evaluation.
            self.net = torch.nn.parallel.DistributedDataParallel(model)
            if self.rank:
                # Decorrelate dropout across ranks (the model itself came from rank 0).
                torch.manual_seed(cfg.seed + 1_000_003 * self.rank)
        else:
            self.net = model
        params = [p for p in model.parameters() if p.requires_grad]
        self.params = params
        self.optimizer = torch.optim.Adam(params, lr=cfg.optim.lr, betas=cfg.optim.betas,
                                          eps=cfg.optim.eps,
                                          weight_decay=cfg.optim.weight_decay)
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(
            self.optimizer, lr_lambda(cfg.schedule, cfg.max_steps))
        self.step = 0
        self.best_val_l1 = math.inf
        self.rows = []
        self._reset_running()
        self.start_time = time.monotonic()
        if self.is_main:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            configio.save_yaml(cfg, self.out_dir / 'config.yaml')

    @staticmethod
    def _init_weights(model, path, model_cfg):
        """Start from the weights of checkpoint ``path`` (fresh optimizer, schedule and step)."""
        ckpt = load_checkpoint(path)
        stored = _filled_model_cfg(ckpt.get('model_cfg') or {}, model_cfg)
        current = configio.to_dict(model_cfg)
        if stored != current:
            diff = sorted(k for k in set(stored) | set(current) if stored.get(k) != current.get(k))
            raise TrainingError(f'init_checkpoint {path}: its model_cfg differs from this run '
                                f'in {diff}')
        model.load_state_dict(ckpt['model'])

    @property
    def is_main(self):
        """Whether this process writes files (rank 0)."""
        return self.rank == 0

    def _reset_running(self):
        self._sums = {'imitation': 0.0, 'lgc': 0.0, 'total': 0.0, 'grad_norm': 0.0,
                      'lgc_positive_fraction': 0.0}
        self._count = 0
        self._lgc_count = 0

    # ---- data -------------------------------------------------------------------------------
    def _loader(self, dataset, batches):
        # A private generator: creating a DataLoader iterator must not draw from torch's global
        # RNG, or a resumed run's dropout masks would drift from the uninterrupted run's.
        return DataLoader(dataset, batch_sampler=batches, num_workers=self.cfg.data.num_workers,
                          generator=torch.Generator().manual_seed(self.cfg.seed))

    def _epoch_batches(self, epoch, skip):
        self.sampler.set_epoch(epoch)
        if hasattr(self.train_set, 'set_epoch'):
            self.train_set.set_epoch(epoch)
        weighted = self.cfg.data.balance_tasks or self.cfg.data.intervention_weight != 1.0
        indices = self._balanced(epoch) if weighted else list(self.sampler)
        b = self.rank_batch
        batches = [indices[i * b:(i + 1) * b] for i in range(self.steps_per_epoch)]
        return self._loader(self.train_set, batches[skip:])

    def _balanced(self, epoch):
        """Return this rank's indices of an epoch, drawn with replacement by weight.

        With ``data.balance_tasks`` every task label has an equal share, which
        ``data.task_weights`` multiplies for the tasks it names; without it every frame has
        the same weight. ``data.intervention_weight`` then multiplies the weight of the frames
        flagged as interventions, normalised within each task (without balance_tasks: within
        the whole set), so the task shares stay as they were.

        Seeded by (seed, epoch), so a resumed run draws the same samples; every rank draws the
        same global list and takes every W-th entry.
        """
        import numpy as np
        data = self.cfg.data
        if data.balance_tasks:
            tasks = getattr(self.train_set, 'tasks', None)
            if tasks is None:
                raise TrainingError('data.balance_tasks needs a data set with task labels')
            tasks = np.asarray(tasks)
            labels, inverse, counts = np.unique(tasks, return_inverse=True, return_counts=True)
            weights = 1.0 / counts[inverse]
            # data.task_weights scales a task's share; labels are ids into the names (-1 unknown).
            names = getattr(self.train_set, 'task_names', None) or DEFAULT_TASK_NAMES
            scale = np.array([data.task_weights.get(
                names[int(t)] if 0 <= int(t) < len(names) else '', 1.0) for t in labels])
            weights = weights * scale[inverse]
        else:
            inverse = np.zeros(len(self.train_set), dtype=np.int64)
            weights = np.ones(len(self.train_set))
        if data.intervention_weight != 1.0:
            flags = getattr(self.train_set, 'interventions', None)
            if flags is None:
                raise TrainingError('data.intervention_weight needs a data set with intervention '
                                    'flags (a shard directory from build-dataset)')
            frame = np.where(np.asarray(flags, dtype=bool), data.intervention_weight, 1.0)
            # Normalised per task: within a task, an intervention is drawn w times as often.
            mean = np.bincount(inverse, weights=frame) / np.bincount(inverse)
            weights = weights * frame / mean[inverse]
        rng = np.random.default_rng([self.cfg.seed, epoch, 7])
        total = len(self.sampler) * self.world_size
        drawn = rng.choice(len(weights), size=total, replace=True, p=weights / weights.sum())
        return drawn[self.rank::self.world_size].tolist()

    # ---- one step ---------------------------------------------------------------------------
    def _laid_out(self, batch):
        """Return the batch's image and map in the training layout (TrainConfig.memory_format)."""
        return tuple(x.contiguous(memory_format=self.memory_format) if x.dim() == 4 else x
                     for x in (batch['image'], batch['map']))

    def train_step(self, batch):
        """One optimizer step on ``batch``; returns the float losses and the gradient norm."""
        self.net.train()
        with torch.autocast('cpu', dtype=torch.bfloat16,
                            enabled=self.cfg.precision == 'bf16'):
            output = self.net(*self._laid_out(batch))
        # The losses (cosines of LGC included) are computed in fp32 on fp32 copies.
        losses = self.loss_fn(_float32(output), batch)
        self.optimizer.zero_grad(set_to_none=True)
        losses['total'].backward()
        clip = self.cfg.optim.grad_clip
        grad_norm = float(torch.nn.utils.clip_grad_norm_(
            self.params, clip if clip > 0 else math.inf))
        # The norm is of all-reduced gradients, so every rank takes the same decision here.
        if not math.isfinite(grad_norm):
            raise TrainingError(f'step {self.step + 1}: non-finite gradient norm ({grad_norm}); '
                                f'loss {float(losses["total"].detach())}')
        self.optimizer.step()
        self.scheduler.step()
        self.step += 1
        values = {k: float(losses[k].detach())
                  for k in ('total', 'imitation', 'lgc') if k in losses}
        values['grad_norm'] = grad_norm
        for k, v in values.items():
            self._sums[k] += v
        self._count += 1
        positive = float(losses.get('lgc_positive_fraction', math.nan))
        if math.isfinite(positive):
            # Share of LGC pairs that were positive: near 1 means LGC only pulls h_d together.
            values['lgc_positive_fraction'] = positive
            self._sums['lgc_positive_fraction'] += positive
            self._lgc_count += 1
        return values

    # ---- evaluation -------------------------------------------------------------------------
    def sync_buffers(self):
        """Copy rank 0's buffers (BN running stats) to every rank: identical models after it."""
        if self.world_size > 1:
            for buffer in self.model.buffers():
                dist.broadcast(buffer, 0)

    @torch.no_grad()
    def validate(self):
        """Mean L1 errors over the validation split (each rank takes every W-th sample)."""
        indices = list(range(self.rank, len(self.val_set), self.world_size))
        vb = self.cfg.val_batch_size
        batches = [indices[i:i + vb] for i in range(0, len(indices), vb)]
        if self.cfg.max_val_batches:
            batches = batches[:self.cfg.max_val_batches]
        self.model.eval()
        sums = [0.0, 0.0, 0.0]
        h_sum, h_energy = None, 0.0
        latents, tasks = [], []
        for batch in self._loader(self.val_set, batches):
            output = self.model(*self._laid_out(batch))
            error = (output.action - batch['action']).abs()  # (B, 2)
            sums[0] += float(error[:, 0].sum())
            sums[1] += float(error[:, 1].sum())
            sums[2] += error.shape[0]
            if output.latent_decision is not None:
                h = output.latent_decision.double()
                h_sum = h.sum(dim=0) if h_sum is None else h_sum + h.sum(dim=0)
                h_energy += float((h * h).sum())
                if 'task' in batch:
                    latents.append(output.latent_decision.numpy())
                    tasks.append(batch['task'].numpy())
        self.model.train()
        steer, throttle, count = _all_reduce_sum(sums)
        if count == 0:
            return {'val_l1': math.nan, 'val_steer_l1': math.nan, 'val_throttle_l1': math.nan}
        steer, throttle = steer / count, throttle / count
        # Same weighting as the imitation loss (Eq. 6), so val_l1 and train_l1 compare.
        row = {'val_l1': steer + self.cfg.loss.lambda_tau * throttle,
               'val_steer_l1': steer, 'val_throttle_l1': throttle}
        if h_sum is not None:
            # Share of h_d's energy in its mean vector, N |mean|^2 / sum |h_i|^2: 1 when every
            # h_d is the same vector (a collapsed, task-blind decision), near 0 when centred.
            totals = _all_reduce_sum([*h_sum.tolist(), h_energy])
            mean = torch.tensor(totals[:-1], dtype=torch.float64) / count
            row['val_hd_mean_energy'] = float(count * mean.dot(mean) / max(totals[-1], 1e-300))
        if latents and self.is_main:
            row['val_hd_score'] = self._hd_score(latents, tasks)
        return row

    def _hd_score(self, latents, tasks):
        """Similarity score of h_d by task on rank 0's validation samples (NaN if < 2 tasks).

        The paper's task-specificity measure (section 4.2): 1.0 when h_d looks the same for
        every task, up to K e / (e + K - 1) for K orthogonal task clusters.
        """
        import numpy as np

        from monet_ros.model.rsm import task_similarity
        names = getattr(self.val_set, 'task_names', None) or DEFAULT_TASK_NAMES
        ids = np.concatenate(tasks)
        try:
            result = task_similarity(np.concatenate(latents), ids, names)
        except (ValueError, IndexError):
            return math.nan  # too few labelled samples of any task to compare
        return result.score if len(result.classes) >= 2 else math.nan

    def evaluate(self):
        """Compute validation metrics and hooks into one metrics.csv row (rank 0); return it."""
        self.sync_buffers()
        count = max(1, self._count)
        train = _all_reduce_sum([self._sums['imitation'] / count, self._sums['lgc'] / count,
                                 self._sums['total'] / count])
        row = {'step': self.step, 'epoch': (self.step - 1) // self.steps_per_epoch,
               'train_l1': train[0] / self.world_size, 'train_lgc': train[1] / self.world_size,
               'train_loss': train[2] / self.world_size}
        row.update(self.validate())
        row['lr'] = self.optimizer.param_groups[0]['lr']
        row['grad_norm'] = self._sums['grad_norm'] / count
        if self._lgc_count:
            row['lgc_positive_fraction'] = self._sums['lgc_positive_fraction'] / self._lgc_count
        row['elapsed_s'] = round(time.monotonic() - self.start_time, 3)
        self._reset_running()
        if self.is_main:
            for hook in self.eval_hooks:
                row.update(hook(self) or {})
            self.rows.append(row)
            self._write_metrics()
            for hook in self.log_hooks:
                hook(self, row)
        return row

    def _write_metrics(self):
        columns = list(CORE_COLUMNS)
        for row in self.rows:
            columns += [k for k in row if k not in columns]
        path = self.out_dir / 'metrics.csv'
        tmp = path.with_suffix('.csv.tmp')
        with open(tmp, 'w', newline='', encoding='utf-8') as f:
            writer = csv.DictWriter(f, fieldnames=columns, restval='')
            writer.writeheader()
            writer.writerows(self.rows)
        os.replace(tmp, path)

    # ---- checkpoints ------------------------------------------------------------------------
    def checkpoint(self):
        """Return the current state as a checkpoint dict (see checkpoint.py)."""
        return make_checkpoint(
            model=self.model, model_cfg=self.model_cfg, train_cfg=self.cfg,
            optimizer=self.optimizer, scheduler=self.scheduler, step=self.step,
            metrics={'best_val_l1': self.best_val_l1,
                     'last': dict(self.rows[-1]) if self.rows else {}},
            rng=get_rng_state(), world_size=self.world_size,
            # Train-loss sums since the last evaluation, so a resumed run's next row matches.
            running={'sums': dict(self._sums), 'count': self._count,
                     'lgc_count': self._lgc_count})

    def save(self, name):
        """Write the current state to checkpoints/NAME (rank 0 only); returns the path."""
        if not self.is_main:
            return None
        return save_checkpoint(self.checkpoint(), self.ckpt_dir / name)

    def _save_periodic(self):
        path = self.save(f'step_{self.step:08d}.pt')
        self.save('last.pt')
        keep = self.cfg.keep_checkpoints
        if path is not None and keep:
            for old in sorted(self.ckpt_dir.glob('step_*.pt'))[:-keep]:
                old.unlink()

    def resume(self, path, expected_sha256=None):
        """Restore model, optimizer, scheduler, step, RNG and metrics from a checkpoint."""
        ckpt = load_checkpoint(path, expected_sha256)
        stored = _filled_model_cfg(ckpt.get('model_cfg') or {}, self.model_cfg)
        current = configio.to_dict(self.model_cfg)
        if stored != current:
            diff = sorted(k for k in set(stored) | set(current) if stored.get(k) != current.get(k))
            raise TrainingError(f'{path}: its model_cfg differs from this run in {diff}')
        for key in ('optimizer', 'scheduler'):
            if ckpt.get(key) is None:
                raise TrainingError(f'{path}: has no {key} state; it cannot be resumed from')
        self.model.load_state_dict(ckpt['model'])
        self.optimizer.load_state_dict(ckpt['optimizer'])
        self.scheduler.load_state_dict(ckpt['scheduler'])
        self.step = int(ckpt['step'])
        self.best_val_l1 = float(ckpt.get('metrics', {}).get('best_val_l1', math.inf))
        if ckpt.get('world_size', 1) != self.world_size and self.is_main:
            print(f'warning: {path} was written with {ckpt.get("world_size")} ranks, resuming '
                  f'with {self.world_size}; the batch order will differ', file=sys.stderr)
        if 'rng' in ckpt:
            set_rng_state(ckpt['rng'])
        if self.rank:
            torch.manual_seed(self.cfg.seed + 1_000_003 * self.rank + self.step)
        self.rows = [r for r in self._read_metrics() if int(r['step']) <= self.step]
        self._reset_running()
        if 'running' in ckpt:
            self._sums.update(ckpt['running']['sums'])
            self._count = int(ckpt['running']['count'])
            self._lgc_count = int(ckpt['running'].get('lgc_count', 0))
        return ckpt

    def _read_metrics(self):
        path = self.out_dir / 'metrics.csv'
        if not self.is_main or not path.is_file():
            return []
        with open(path, newline='', encoding='utf-8') as f:
            return [{k: _number(v) for k, v in row.items()} for row in csv.DictReader(f)]

    # ---- the loop ---------------------------------------------------------------------------
    def fit(self, resume=None):
        """Train to ``cfg.max_steps`` or ``cfg.stop_step`` (optionally resuming from a checkpoint).

        Returns the last metrics row.
        """
        from tqdm import tqdm
        if resume is not None:
            self.resume(resume)
        cfg = self.cfg
        show = self.is_main and not cfg.quiet and sys.stderr.isatty()
        bar = tqdm(total=cfg.max_steps, initial=self.step, disable=not show, dynamic_ncols=True,
                   desc='train')
        row = self.rows[-1] if self.rows else {}
        end = min(cfg.max_steps, cfg.stop_step or cfg.max_steps)
        try:
            while self.step < end:
                epoch, skip = divmod(self.step, self.steps_per_epoch)
                for batch in self._epoch_batches(epoch, skip):
                    values = self.train_step(batch)
                    bar.update(1)
                    if self.step % cfg.log_every == 0:
                        bar.set_postfix(loss=f'{values["total"]:.4f}',
                                        lr=f'{self.optimizer.param_groups[0]["lr"]:.2e}')
                    last = self.step >= end
                    if self.step % cfg.eval_every == 0 or last:
                        row = self.evaluate()
                        if self.is_main and not cfg.quiet:
                            bar.write(progress_line(row))
                            bar.set_postfix(loss=f'{values["total"]:.4f}',
                                            val_l1=f'{row["val_l1"]:.4f}',
                                            hd_score=_fmt(row.get('val_hd_score')))
                        if row['val_l1'] < self.best_val_l1:
                            self.best_val_l1 = row['val_l1']
                            self.save('best.pt')
                    if self.step % cfg.checkpoint_every == 0 or last:
                        self._save_periodic()
                    if last:
                        break
        finally:
            bar.close()
        self.sync_buffers()
        return row


def _move_latent_mean(model, dataset, frames):
    """Move the mean h_d of ``frames`` frames spread over ``dataset`` into control's bias.

    Returns the moved vector as a list (it is logged and kept in the trainer). Eval mode, as
    the car runs the network; the model is left in train mode for training.
    """
    import numpy as np
    from torch.utils.data import DataLoader, Subset
    from monet_ros.model.network import move_latent_mean

    count = min(int(frames), len(dataset))
    indices = np.linspace(0, len(dataset) - 1, count).astype(int).tolist()
    total = None
    model.eval()
    with torch.no_grad():
        for batch in DataLoader(Subset(dataset, indices), batch_size=64, shuffle=False):
            h = model(batch['image'], batch['map']).latent_decision
            if h is None:
                raise TrainingError('init_centre_latent: this model has no latent decision')
            total = h.sum(dim=0) if total is None else total + h.sum(dim=0)
    mean = total / count
    try:
        move_latent_mean(model, mean)
    except ValueError as exc:
        raise TrainingError(f'init_centre_latent: {exc}') from None
    model.train()
    return mean.tolist()


def _filled_model_cfg(stored, current):
    """Return a checkpoint's model_cfg with fields added since it was written at their defaults.

    A checkpoint from before a new ModelConfig switch (all switches default to the paper's
    network) describes the same network as one that names the switch's default.
    """
    defaults = configio.to_dict(type(current)())
    return {**{k: v for k, v in defaults.items() if k not in stored}, **stored}


def _float32(output):
    """Return a model output (a NamedTuple of tensors, or a tensor) with float tensors in fp32."""
    def cast(value):
        if torch.is_tensor(value) and value.is_floating_point():
            return value.float()
        return value
    if hasattr(output, '_replace') and hasattr(output, '_fields'):
        return output._replace(**{k: cast(getattr(output, k)) for k in output._fields})
    return cast(output)


def _fmt(value, digits=3):
    """Format a metric for a log line: '-' when it is missing or NaN."""
    if value is None or value == '' or (isinstance(value, float) and not math.isfinite(value)):
        return '-'
    return f'{float(value):.{digits}f}'


def progress_line(row):
    """Return the one-line summary of a metrics row that training prints at each evaluation."""
    line = (f'step {row["step"]}: train_l1 {row["train_l1"]:.4f} val_l1 {row["val_l1"]:.4f} '
            f'lr {row["lr"]:.2e}')
    if 'val_hd_score' in row or 'val_hd_mean_energy' in row:
        line += (f' | h_d score {_fmt(row.get("val_hd_score"))} mean-energy '
                 f'{_fmt(row.get("val_hd_mean_energy"))} LGC positives '
                 f'{_fmt(row.get("lgc_positive_fraction"), 2)}')
    return line


def _number(text):
    try:
        value = float(text)
    except (TypeError, ValueError):
        return text
    return int(value) if value.is_integer() and 'e' not in text and '.' not in text else value
