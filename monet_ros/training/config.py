"""Typed training configuration (TrainConfig and its parts); defaults from the paper's appendix.

Loaded with monet_ros.configio: dataclass defaults, then config/train.yaml (or another file),
then ``-o key.sub=value`` overrides; unknown keys are an error.
"""
from dataclasses import dataclass, field
import math
import typing

from monet_ros import configio, machine
from monet_ros.model.config import ModelConfig
from monet_ros.model.losses import LossConfig
from monet_ros.training.augment import AugmentConfig
from monet_ros.training.samples import TASK_NAMES

SCHEDULES = ('constant', 'linear', 'cosine')


@dataclass
class OptimConfig:
    """Adam and gradient clipping (authors: Adam, lr 3e-4, gradient-norm clip 50)."""

    lr: float = 3e-4
    betas: typing.Tuple[float, float] = (0.9, 0.999)
    eps: float = 1e-8
    weight_decay: float = 0.0
    # Max global gradient L2 norm; <= 0 disables clipping (the norm is still logged).
    grad_clip: float = 50.0

    def __post_init__(self):
        self.betas = tuple(float(b) for b in self.betas)
        if self.lr <= 0:
            raise ValueError(f'optim.lr must be > 0, got {self.lr}')
        if len(self.betas) != 2 or not all(0 <= b < 1 for b in self.betas):
            raise ValueError(f'optim.betas must be two values in [0, 1), got {self.betas}')


@dataclass
class ScheduleConfig:
    """The LambdaLR multiplier of the learning rate, as a function of the optimizer step.

    The paper names LambdaLR but not its lambda, so the lambda is a choice: 'constant',
    'linear' (1 -> final_factor at max_steps) or 'cosine' (1 -> final_factor, half a cosine),
    each after an optional linear warmup from 1/warmup_steps to 1.
    """

    kind: str = 'constant'
    warmup_steps: int = 0
    final_factor: float = 0.0

    def __post_init__(self):
        if self.kind not in SCHEDULES:
            raise ValueError(f'schedule.kind {self.kind!r} is not one of {SCHEDULES}')
        if self.warmup_steps < 0:
            raise ValueError('schedule.warmup_steps must be >= 0')
        if not 0.0 <= self.final_factor <= 1.0:
            raise ValueError(f'schedule.final_factor must be in [0, 1], got {self.final_factor}')


@dataclass
class DataConfig:
    """Where samples come from and how they are loaded."""

    # 'synthetic' (SyntheticDataset) or the path of a shard directory (training/shards.py).
    source: str = 'synthetic'
    synthetic_train_size: int = 4096
    synthetic_val_size: int = 1024
    # DataLoader worker processes per rank (0 = load in the training process).
    num_workers: int = 0
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    # Draw each epoch's samples with replacement, weighted so every task label (ST, SI, LT, RT,
    # CA, unknown) is drawn equally often. It reads the simulator's labels, and only to sample
    # (the losses never see them); car recordings have no labels, so it is off by default.
    balance_tasks: bool = False
    # With balance_tasks: multiply a task's share of the balanced draw by this weight, e.g.
    # {CA: 2} draws CA twice as often as each other task (names of samples.TASK_NAMES).
    task_weights: dict = field(default_factory=dict)
    # Draw frames flagged as interventions (build-dataset --label executed: the person's or the
    # controller's command) this many times as often as other frames of their task; the task
    # shares stay as they are. 1: every frame alike (no weighted draw at all without
    # balance_tasks). Needs a shard directory (docs/model.md, "Interventions as labels").
    intervention_weight: float = 1.0

    def __post_init__(self):
        if self.num_workers < 0:
            raise ValueError('data.num_workers must be >= 0')
        unknown = sorted(set(self.task_weights) - set(TASK_NAMES))
        if unknown:
            raise ValueError(f'data.task_weights: unknown task(s) {unknown}, expected names of '
                             f'{list(TASK_NAMES)}')
        bad = {k: v for k, v in self.task_weights.items()
               if isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0}
        if bad:
            raise ValueError(f'data.task_weights must be positive numbers, got {bad}')
        if self.task_weights and not self.balance_tasks:
            raise ValueError('data.task_weights weights the balanced draw: it needs '
                             'data.balance_tasks: true')
        if isinstance(self.intervention_weight, bool) or not self.intervention_weight > 0 \
                or not math.isfinite(self.intervention_weight):
            raise ValueError(f'data.intervention_weight must be a positive number, got '
                             f'{self.intervention_weight!r}')
        if self.synthetic_train_size < 1 or self.synthetic_val_size < 1:
            raise ValueError('data.synthetic_train_size and synthetic_val_size must be >= 1')


PRECISIONS = ('fp32', 'bf16', 'auto')
MEMORY_FORMATS = ('channels_last', 'contiguous')
# CPU flags of native bfloat16 arithmetic. Without them torch emulates bf16 convolutions: 52x
# slower than fp32 on an AVX2-only AMD EPYC (tools/build_reference.sh has the measurement).
NATIVE_BF16_FLAGS = ('avx512_bf16', 'amx_bf16')


def native_bf16(cpuinfo=machine.CPUINFO):
    """Whether this CPU computes bfloat16 natively (AVX-512 BF16 or AMX); False if unknown."""
    flags = machine.cpu_flags(cpuinfo)
    return any(flag in flags for flag in NATIVE_BF16_FLAGS)


def resolve_precision(precision, cpuinfo=machine.CPUINFO):
    """'auto' becomes 'bf16' on a CPU with native bf16 and 'fp32' elsewhere; others stay."""
    if precision != 'auto':
        return precision
    return 'bf16' if native_bf16(cpuinfo) else 'fp32'


@dataclass
class TrainConfig:
    """Everything a training run needs; the resolved copy is written as RUN_DIR/config.yaml."""

    model: ModelConfig = field(default_factory=ModelConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    schedule: ScheduleConfig = field(default_factory=ScheduleConfig)
    data: DataConfig = field(default_factory=DataConfig)
    seed: int = 0
    # Global batch (all ranks together); each of W ranks takes batch_size / W.
    batch_size: int = 512
    max_steps: int = 650_000
    # Stop early at this step (0: at max_steps); the schedule still spans max_steps, so a run
    # can be stopped, then resumed with other data or a longer max_steps.
    stop_step: int = 0
    # Evaluate (metrics.csv row, best checkpoint) and checkpoint every so many steps; both also
    # happen at the last step.
    eval_every: int = 2000
    checkpoint_every: int = 10_000
    # Periodic step_*.pt files kept (oldest deleted first); last.pt and best.pt always kept.
    keep_checkpoints: int = 3
    val_batch_size: int = 512
    # Cap on validation batches per evaluation (0 = the whole validation split).
    max_val_batches: int = 0
    # Progress-bar refresh interval in steps; quiet turns the bar and the eval lines off.
    log_every: int = 20
    quiet: bool = False
    # torch intra-op threads per process (0 = torch's default).
    threads: int = 0
    # Forward and loss under CPU autocast: 'fp32' (none) or 'bf16' (matmuls and convolutions
    # in bfloat16, on AMX/AVX-512-BF16 where the CPU has them); weights, optimizer state and
    # gradients stay fp32. Evaluation always runs fp32. 'auto': bf16 where the CPU has native
    # bf16 (NATIVE_BF16_FLAGS), else fp32; the config keeps what was resolved, so config.yaml
    # and the checkpoint beside the results say what ran.
    precision: str = 'fp32'
    # Layout of the image and map activations in training: 'channels_last' (NHWC) or
    # 'contiguous' (NCHW). The same results to float rounding (about 1e-7); oneDNN's
    # convolutions, batch norms and poolings run faster on NHWC: a batch-32 step of the paper
    # architecture on one thread of the 2-core AMD EPYC took 1,250 ms against 1,954 ms
    # (`monet-ros bench-model`, README "Benchmarks"). Checkpoints store the weights
    # contiguous either way; evaluation, export and inference do not depend on it.
    memory_format: str = 'channels_last'
    # Fine-tuning: a checkpoint whose weights the model starts from (same model config); the
    # optimizer, schedule and step start fresh. Empty: the seeded initialisation.
    init_checkpoint: str = ''
    # With init_checkpoint: the mean h_d over this many training frames (eval mode, spread over
    # the split) is moved into control's FC bias (network.move_latent_mean: the policy is
    # unchanged, h_d loses its constant). 0: off. Additive variants only (docs/model.md).
    init_centre_latent: int = 0

    def __post_init__(self):
        for name in ('batch_size', 'max_steps', 'eval_every', 'checkpoint_every',
                     'val_batch_size', 'log_every'):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f'{name} must be a positive integer, got {value!r}')
        for name in ('keep_checkpoints', 'max_val_batches', 'threads', 'stop_step',
                     'init_centre_latent'):
            if getattr(self, name) < 0:
                raise ValueError(f'{name} must be >= 0')
        if self.memory_format not in MEMORY_FORMATS:
            raise ValueError(f'memory_format must be one of {MEMORY_FORMATS}, got '
                             f'{self.memory_format!r}')
        if self.precision not in PRECISIONS:
            raise ValueError(f'precision must be one of {PRECISIONS}, got {self.precision!r}')
        self.precision = resolve_precision(self.precision)
        if self.init_centre_latent and not self.init_checkpoint:
            raise ValueError('init_centre_latent moves the h_d mean of an init_checkpoint: set '
                             'init_checkpoint too')
        if not 0 <= self.seed < 2 ** 32:
            raise ValueError(f'seed must be in [0, 2**32), got {self.seed}')


def parse_overrides(texts):
    """Merge several ``key.sub=value`` strings into one nested override mapping."""
    merged = {}
    for text in texts or ():
        configio.deep_update(merged, configio.parse_override(text))
    return merged


def load_train_config(path=None, overrides=(), base=None):
    """Return a TrainConfig: ``base`` (or defaults), then the YAML at ``path``, then overrides.

    ``overrides`` is a sequence of ``key.sub=value`` strings. Raises configio.ConfigError for
    unknown keys and wrong types, ValueError for values a dataclass refuses.
    """
    cfg = base if base is not None else TrainConfig()
    if path is not None:
        cfg = configio.merge(TrainConfig, cfg, configio.load_yaml(path))
    extra = parse_overrides(overrides)
    if extra:
        cfg = configio.merge(TrainConfig, cfg, extra)
    return cfg
