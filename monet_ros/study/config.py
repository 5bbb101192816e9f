"""What a study is: the models, seeds, data and shared training budget (study/study.yaml).

Every run of a study trains one model variant with one seed on the same data and the same
TrainConfig overrides, so the runs differ only in ``model.variant`` and ``seed``. Paths are
relative to the repository root unless absolute.
"""
from dataclasses import dataclass, field
import pathlib
from typing import Dict, List

from monet_ros import configio
from monet_ros.model.config import VARIANTS

REPO = pathlib.Path(__file__).resolve().parents[2]


@dataclass
class StudyConfig:
    """One study: models x seeds, trained and judged alike."""

    name: str = 'study'
    # Training shards (build-dataset output) and the held-out world's frames (shards too; all
    # of them in the train split, since nothing trains on them).
    data: str = 'data/study/ds'
    heldout_data: str = 'data/study/ds_heldout'
    # Checkpoints and ONNX exports (large, never committed) and results (small, committed).
    runs_dir: str = 'data/study/runs'
    results_dir: str = 'study/results'
    models: List[str] = field(default_factory=lambda: list(VARIANTS))
    seeds: List[int] = field(default_factory=lambda: [0, 1])
    # TrainConfig overrides every run shares (nested mapping, like -o key.sub=value).
    train: Dict = field(default_factory=dict)
    # Held-out frames the similarity scores, decoder accuracy and t-SNE use (evenly spread).
    features_limit: int = 3000
    # Validation frames of the training data the decoder is fitted on.
    decoder_limit: int = 3000
    tsne_points: int = 1500
    # Closed loop: the world whose shipped scenario file is run, and the evaluation seed.
    world: str = 'heldout'
    eval_seed: int = 0
    # Only these tasks' scenarios (empty: all 35); for quick checks, never for the report.
    eval_tasks: List[str] = field(default_factory=list)
    threads: int = 1

    def __post_init__(self):
        unknown = [m for m in self.models if m not in VARIANTS]
        if unknown or not self.models:
            raise ValueError(f'study models {unknown or self.models} must be among {VARIANTS}')
        if not self.seeds or len(set(self.seeds)) != len(self.seeds):
            raise ValueError(f'study seeds must be distinct and non-empty, got {self.seeds}')
        for name in ('features_limit', 'decoder_limit', 'tsne_points', 'threads'):
            if getattr(self, name) < 1:
                raise ValueError(f'{name} must be >= 1')
        for key in ('seed', 'quiet', 'threads'):
            if key in self.train:
                raise ValueError(f'study train overrides may not set {key!r}: the study sets it')
        if 'source' in (self.train.get('data') or {}):
            raise ValueError("study train overrides may not set 'data.source': the study's "
                             'data field does')
        if 'variant' in (self.train.get('model') or {}):
            raise ValueError("study train overrides may not set 'model.variant': the study's "
                             'models list does')

    def path(self, value):
        """Resolve a configured path against the repository root."""
        p = pathlib.Path(value)
        return p if p.is_absolute() else REPO / p

    def run_names(self):
        """Every run of the study as ``(model, seed, name)``, models first, in config order."""
        return [(m, s, run_name(m, s)) for m in self.models for s in self.seeds]


def run_name(model, seed):
    """Directory name of one run: ``<model>-<seed>``."""
    return f'{model}-{int(seed)}'


def load_study_config(path, overrides=()):
    """Read a StudyConfig YAML and apply ``key=value`` overrides; ConfigError names the key."""
    from monet_ros.training.config import parse_overrides
    cfg = configio.merge(StudyConfig, StudyConfig(), configio.load_yaml(path))
    extra = parse_overrides(overrides)
    return configio.merge(StudyConfig, cfg, extra) if extra else cfg


def train_config(study, model, seed):
    """Return the TrainConfig of one run: the study's overrides, this variant and seed."""
    from monet_ros.training.config import TrainConfig
    cfg = configio.merge(TrainConfig, TrainConfig(), study.train)
    extra = {'model': {'variant': model}, 'seed': int(seed), 'quiet': True,
             'data': {'source': str(study.path(study.data))}, 'threads': int(study.threads)}
    if cfg.init_checkpoint:
        extra['init_checkpoint'] = str(study.path(cfg.init_checkpoint))
    return configio.merge(TrainConfig, cfg, extra)
