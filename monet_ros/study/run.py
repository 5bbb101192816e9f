"""One run of a study: train, then judge the model on held-out frames and held-out scenarios.

``run_study(study, model, seed)`` trains ``<runs_dir>/<model>-<seed>/`` (resuming from its
``last.pt`` when a session ended mid-run), then writes ``<results_dir>/<model>-<seed>/``:

- ``result.json``: budget, timings, versions, validation L1, similarity scores of h_d (z_p and
  z_c too) on held-out frames with the RSM matrices, decoder accuracy, closed-loop success
  per task with counts, and the per-scenario outcomes;
- ``metrics.csv`` and ``config.yaml`` of the training run;
- figures: ``learning_curves.png``, ``rsm.png``, ``tsne.png``, ``timeline.png`` (Fig. 7 style,
  one held-out scenario per task).

A results directory with a ``result.json`` is a finished run and is never redone.
"""
import json
import math
import pathlib
import platform
import shutil
import sys
import time

import numpy as np

from monet_ros import configio
from monet_ros.model.rsm import TASK_CLASSES
from monet_ros.study.config import run_name, train_config

RESULT_VERSION = 1
# The paper's budget (appendix): 650k steps at batch 512.
PAPER_SAMPLES = 650_000 * 512
TIMELINE_TASKS = ('ST', 'LT', 'RT', 'CA')


class StudyError(RuntimeError):
    """A run cannot go on (missing data, a results directory that is not a run's)."""


def _log(message):
    print(f'[study {time.strftime("%H:%M:%S")}] {message}', flush=True)


def _write_json(path, data):
    tmp = path.with_name(f'.{path.name}.tmp')
    tmp.write_text(json.dumps(data, indent=1, sort_keys=False) + '\n', encoding='utf-8')
    tmp.replace(path)


def _round(value, digits=4):
    if isinstance(value, dict):
        return {k: _round(v, digits) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_round(v, digits) for v in value]
    if isinstance(value, (float, np.floating)):
        return None if not math.isfinite(float(value)) else round(float(value), digits)
    if isinstance(value, np.integer):
        return int(value)
    return value


def _versions():
    import onnxruntime
    import sklearn
    import torch

    from monet_ros.model.checkpoint import software_versions
    versions = dict(software_versions())
    versions.update({'torch': torch.__version__, 'onnxruntime': onnxruntime.__version__,
                     'scikit-learn': sklearn.__version__, 'numpy': np.__version__,
                     'python': platform.python_version()})
    return versions


def _machine():
    cpu = platform.processor() or ''
    try:
        for line in pathlib.Path('/proc/cpuinfo').read_text().splitlines():
            if line.startswith('model name'):
                cpu = line.split(':', 1)[1].strip()
                break
    except OSError:
        pass
    import os
    return {'cpu': cpu, 'cores': os.cpu_count(), 'platform': platform.platform()}


# ---- training ---------------------------------------------------------------------------------
def train(study, model, seed, run_dir):
    """Train one run to its budget, resuming from ``run_dir/checkpoints/last.pt`` if present.

    Returns ``(trainer, seconds spent here)``; the seconds of every session add up in
    ``run_dir/timing.json``.
    """
    from monet_ros.model.checkpoint import load_checkpoint
    from monet_ros.training.data import build_datasets
    from monet_ros.training.trainer import Trainer

    cfg = train_config(study, model, seed)
    train_set, val_set = build_datasets(cfg)
    trainer = Trainer(cfg, train_set=train_set, val_set=val_set, out_dir=run_dir)
    last = run_dir / 'checkpoints' / 'last.pt'
    end = min(cfg.max_steps, cfg.stop_step or cfg.max_steps)
    timing_path = run_dir / 'timing.json'
    timing = json.loads(timing_path.read_text()) if timing_path.is_file() else {'sessions': []}
    if last.is_file():
        step = int(load_checkpoint(last)['step'])
        if step >= end:
            trainer.resume(last)
            return trainer, timing
        _log(f'{run_dir.name}: resuming at step {step} of {end}')
        trainer.resume(last)
    else:
        _log(f'{run_dir.name}: training {end} steps at batch {cfg.batch_size} '
             f'({cfg.precision}, {cfg.threads} thread(s))')
    start_step, t0 = trainer.step, time.monotonic()
    trainer.log_hooks.append(lambda tr, row: _log(f'{run_dir.name}: {_progress(row)}'))
    trainer.fit()
    timing['sessions'].append({'from_step': start_step, 'to_step': trainer.step,
                               'seconds': round(time.monotonic() - t0, 1)})
    _write_json(timing_path, timing)
    return trainer, timing


def _progress(row):
    from monet_ros.training.trainer import progress_line
    return progress_line(row)


# ---- held-out frames --------------------------------------------------------------------------
def features_of(study, model):
    """Latent features on the held-out world's frames and on the validation split."""
    from monet_ros.interpret.features import extract_features
    from monet_ros.training.shards import ShardDataset
    heldout = ShardDataset(str(study.path(study.heldout_data)), 'train')
    val = ShardDataset(str(study.path(study.data)), 'val')
    held = extract_features(model, heldout, limit=study.features_limit, threads=study.threads)
    fit = extract_features(model, val, limit=study.decoder_limit, threads=study.threads)
    return held, heldout.task_names, fit, val.task_names


def decoder_feature(features):
    """Return the feature the task decoder reads: h_d, or z_c for ViTNet (it has no h_d)."""
    return 'latent_decision' if 'latent_decision' in features else 'z_c'


def judge_features(held, held_names, fit, fit_names, *, checkpoint_sha256, seed):
    """Similarity scores and RSMs of every feature; decoder fitted on ``fit``, scored on held."""
    from monet_ros.interpret.decoder import fit_decoder
    from monet_ros.interpret.features import similarity_table
    from monet_ros.model.rsm import merge_labels, TASK_MERGE
    table = similarity_table(held, held['task'], held_names)
    similarity = {key: {'score': r.score, 'classes': list(r.classes), 'counts': r.counts,
                        'similarity': r.similarity.tolist(), 'rsm': r.rsm.tolist()}
                  for key, r in table.items()}
    feature = decoder_feature(held)
    keep = fit['task'] >= 0
    fit_labels = merge_labels(np.asarray(fit_names, dtype=str)[fit['task'][keep]], TASK_MERGE)
    # The decoder's classes: the four tasks, less any the fitting frames lack (tiny data sets).
    classes = [c for c in TASK_CLASSES if np.sum(fit_labels == c) >= 2]
    decoder = fit_decoder(fit[feature][keep], fit_labels, classes=classes,
                          checkpoint_sha256=checkpoint_sha256, feature=feature, seed=seed,
                          drop_unknown=True)
    hkeep = held['task'] >= 0
    truth = merge_labels(np.asarray(held_names, dtype=str)[held['task'][hkeep]], TASK_MERGE)
    predicted = np.asarray(decoder.predict(held[feature][hkeep]), dtype=str)
    known = np.isin(truth, decoder.classes)
    per_class = {c: {'correct': int(np.sum((truth == c) & (predicted == c))),
                     'total': int(np.sum(truth == c))} for c in decoder.classes}
    correct = int(np.sum(truth[known] == predicted[known]))
    accuracy = {'feature': feature, 'heldout_correct': correct,
                'heldout_total': int(known.sum()), 'per_class': per_class,
                'cv_accuracy': decoder.cv['best_accuracy'], 'fit_samples': int(keep.sum())}
    accuracy['heldout_accuracy'] = accuracy['heldout_correct'] / max(1, accuracy['heldout_total'])
    return similarity, accuracy, decoder


def validation_l1(held):
    """Mean L1 of steering and throttle on the held-out frames (the network's own outputs)."""
    error = np.abs(held['action'] - held['target_action']).mean(axis=0)
    return {'steer': float(error[0]), 'throttle': float(error[1])}


# ---- closed loop ------------------------------------------------------------------------------
def closed_loop(study, onnx_path, decoder):
    """Run the held-out scenarios with the exported model; return (results dict, timelines)."""
    from monet_ros.sim.evaluate import evaluate, load_policy, NetworkDriver
    from monet_ros.sim.scenarios import load_scenarios
    from monet_ros.sim.world import load_world

    policy = load_policy(onnx_path, num_threads=study.threads)
    world = load_world(study.world, study.eval_seed)
    scenarios = load_scenarios(world.name, world, study.eval_seed,
                               tasks=list(study.eval_tasks) or None)
    traces = {}
    first_of_task = {}
    for sc in scenarios:
        first_of_task.setdefault(sc.task, sc.name)

    def factory(car, seed):
        driver = NetworkDriver(policy, keep_trace=True)
        drivers.append(driver)
        return driver
    drivers = []

    def progress(result):
        driver = drivers[-1]
        if first_of_task.get(result.task) == result.name:
            traces[result.task] = (result, driver.trace)
        driver.trace = []

    results = evaluate(factory, world, scenarios, study.eval_seed, policy_name=str(onnx_path),
                       progress=progress)
    timelines = {}
    for task in TIMELINE_TASKS:
        if task not in traces:
            continue
        result, trace = traces[task]
        t = np.array([row['time_s'] for row in trace])
        steer = np.array([float(row['action'][0]) for row in trace])
        entry = {'scenario': result.name, 'outcome': result.outcome, 'time_s': t - t[0],
                 'steering': steer, 'labels': [row['task'] for row in trace]}
        if trace and trace[0]['latent_decision'] is not None and \
                decoder.feature == 'latent_decision':
            x = np.stack([row['latent_decision'] for row in trace])
            p = decoder.predict_proba(x)
            entry.update(probabilities=p, entropy=decoder.entropy(p))
        timelines[task] = entry
    return results.to_dict(), timelines


# ---- figures ----------------------------------------------------------------------------------
def _pyplot():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def rsm_figure(path, similarity, title):
    """Heat maps of the row-softmaxed RSM of each feature, with the similarity score."""
    plt = _pyplot()
    keys = list(similarity)
    fig, axes = plt.subplots(1, len(keys), figsize=(3.6 * len(keys), 3.4), squeeze=False)
    for ax, key in zip(axes[0], keys):
        entry = similarity[key]
        m = np.asarray(entry['rsm'])
        im = ax.imshow(m, cmap='viridis', vmin=0.0, vmax=max(0.5, float(m.max())))
        ax.set_xticks(range(len(entry['classes'])), entry['classes'])
        ax.set_yticks(range(len(entry['classes'])), entry['classes'])
        for (i, j), v in np.ndenumerate(m):
            ax.text(j, i, f'{v:.2f}', ha='center', va='center', fontsize=7, color='w')
        ax.set_title(f'{key}: score {entry["score"]:.3f}', fontsize=9)
        fig.colorbar(im, ax=ax, fraction=0.046)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def tsne_figure(path, held, names, feature, *, points, seed, title):
    """t-SNE of one feature on held-out frames, coloured by task (SI merged into ST)."""
    from sklearn.manifold import TSNE

    from monet_ros.model.rsm import merge_labels, TASK_MERGE
    plt = _pyplot()
    keep = np.flatnonzero(held['task'] >= 0)
    if len(keep) > points:
        keep = keep[np.linspace(0, len(keep) - 1, points).astype(int)]
    x = held[feature][keep].astype(np.float64)
    labels = merge_labels(np.asarray(names, dtype=str)[held['task'][keep]], TASK_MERGE)
    emb = TSNE(n_components=2, perplexity=min(30.0, max(2.0, (len(x) - 1) / 3.0)),
               init='pca', random_state=seed).fit_transform(x)
    fig, ax = plt.subplots(figsize=(5, 4.5))
    for task in TASK_CLASSES:
        sel = labels == task
        if sel.any():
            ax.scatter(emb[sel, 0], emb[sel, 1], s=4, label=f'{task} ({int(sel.sum())})')
    ax.legend(fontsize=8, markerscale=3)
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def timeline_figure(path, timelines, classes, title):
    """Fig. 7 style: decoded probabilities, entropy and steering of one scenario per task."""
    plt = _pyplot()
    tasks = [t for t in TIMELINE_TASKS if t in timelines]
    fig, axes = plt.subplots(3, len(tasks), figsize=(4.2 * len(tasks), 6.5), squeeze=False,
                             sharex='col')
    for col, task in enumerate(tasks):
        entry = timelines[task]
        t = np.asarray(entry['time_s'])
        ax_p, ax_e, ax_s = axes[:, col]
        if 'probabilities' in entry:
            p = np.asarray(entry['probabilities'])
            for k, name in enumerate(classes):
                ax_p.plot(t, p[:, k], label=name, linewidth=1.0)
            ax_e.plot(t, entry['entropy'], color='k', linewidth=1.0)
            ax_e.axhline(math.log(len(classes)), color='grey', linestyle=':', linewidth=0.8)
        else:
            ax_p.text(0.5, 0.5, 'no latent decision', ha='center', transform=ax_p.transAxes)
        ax_p.set_ylim(-0.02, 1.02)
        ax_p.set_title(f'{task}: {entry["scenario"]} ({entry["outcome"]})', fontsize=9)
        ax_s.plot(t, entry['steering'], color='tab:purple', linewidth=1.0)
        ax_s.set_ylim(-1.05, 1.05)
        ax_s.set_xlabel('time (s)')
        if col == 0:
            ax_p.set_ylabel('probability')
            ax_e.set_ylabel('entropy (nats)')
            ax_s.set_ylabel('steering (+ left)')
        if 'probabilities' in entry and col == 0:
            ax_p.legend(fontsize=7, ncol=2)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=70)
    plt.close(fig)


LEARNING_KEYS = ('train_l1', 'val_l1', 'val_hd_score', 'val_hd_mean_energy',
                 'lgc_positive_fraction')


# ---- one run ----------------------------------------------------------------------------------
def run_study(study, model, seed, *, force=False):
    """Train and judge one run; return the path of its result.json (existing runs: kept)."""
    import torch

    from monet_ros.hashing import file_sha256
    from monet_ros.interpret.figures import learning_curves
    from monet_ros.training.export_onnx import export_onnx

    name = run_name(model, seed)
    out = study.path(study.results_dir) / name
    result_path = out / 'result.json'
    if result_path.is_file() and not force:
        _log(f'{name}: finished earlier ({result_path}); skipped')
        return result_path
    for key in ('data', 'heldout_data'):
        if not (study.path(getattr(study, key)) / 'manifest.json').is_file():
            raise StudyError(f'{key} {study.path(getattr(study, key))}: no shard directory '
                             f'(build it with tools/build_study_data.sh)')
    torch.set_num_threads(study.threads)
    run_dir = study.path(study.runs_dir) / name
    trainer, timing = train(study, model, seed, run_dir)
    net = trainer.model.eval()
    last = run_dir / 'checkpoints' / 'last.pt'
    sha = file_sha256(last)

    t0 = time.monotonic()
    held, held_names, fit, fit_names = features_of(study, net)
    similarity, decoding, decoder = judge_features(held, held_names, fit, fit_names,
                                                   checkpoint_sha256=sha, seed=seed)
    features_s = time.monotonic() - t0
    for key, entry in similarity.items():
        _log(f'{name}: similarity score of {key} on held-out frames {entry["score"]:.3f}')

    t0 = time.monotonic()
    onnx_path = run_dir / 'model.onnx'
    export_onnx(net, onnx_path, metadata={'checkpoint_sha256': sha,
                                          'checkpoint_step': str(trainer.step)})
    evaluation, timelines = closed_loop(study, onnx_path, decoder)
    eval_s = time.monotonic() - t0
    per_task = evaluation['per_task']
    counts = ', '.join(f'{t} {r["success"]}/{r["total"]}' for t, r in per_task.items())
    _log(f'{name}: closed loop {counts}')

    out.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(run_dir / 'metrics.csv', out / 'metrics.csv')
    configio.save_yaml(trainer.cfg, out / 'config.yaml')
    learning_curves(out / 'learning_curves.png', trainer.rows,
                    keys=[k for k in LEARNING_KEYS if any(k in r for r in trainer.rows)],
                    title=f'{name}: learning curves')
    rsm_figure(out / 'rsm.png', similarity, f'{name}: RSM on held-out frames')
    tsne_figure(out / 'tsne.png', held, held_names, decoder_feature(held),
                points=study.tsne_points, seed=seed,
                title=f'{name}: t-SNE of {decoder_feature(held)} (held-out frames)')
    timeline_figure(out / 'timeline.png', timelines, decoder.classes,
                    f'{name}: decoded decision on held-out scenarios')
    plain = {task: {k: (v.tolist() if hasattr(v, 'tolist') else v) for k, v in e.items()}
             for task, e in timelines.items()}
    _write_json(out / 'timelines.json', _round(plain, 3))
    cfg = trainer.cfg
    samples = cfg.batch_size * trainer.step
    last_row = trainer.rows[-1] if trainer.rows else {}
    result = {
        'format': 'monet_ros.study.result', 'version': RESULT_VERSION,
        'study': study.name, 'model': model, 'seed': int(seed), 'name': name,
        'budget': {'steps': trainer.step, 'batch_size': cfg.batch_size, 'samples': samples,
                   'paper_samples': PAPER_SAMPLES, 'fraction_of_paper': samples / PAPER_SAMPLES,
                   'precision': cfg.precision, 'threads': cfg.threads},
        'timing_s': {'train': sum(s['seconds'] for s in timing['sessions']),
                     'train_sessions': timing['sessions'], 'features': features_s,
                     'closed_loop': eval_s},
        'checkpoint_sha256': sha,
        'versions': _versions(), 'machine': _machine(),
        'validation': {'val_l1': last_row.get('val_l1'), 'best_val_l1': trainer.best_val_l1,
                       'val_hd_score': last_row.get('val_hd_score'),
                       'val_hd_mean_energy': last_row.get('val_hd_mean_energy'),
                       'heldout_l1': validation_l1(held)},
        'heldout_frames': {'count': int(len(held['task'])),
                           'data': str(study.heldout_data)},
        'similarity': similarity,
        'decoder': decoding,
        'closed_loop': {'world': evaluation['world'], 'seed': evaluation['seed'],
                        'per_task': per_task, 'outcomes': evaluation['outcomes'],
                        'scenarios': [{k: s[k] for k in ('name', 'task', 'outcome', 'time_s',
                                                         'max_deviation_m')}
                                      for s in evaluation['scenarios']]},
    }
    _write_json(result_path, _round(result, 5))
    _log(f'{name}: wrote {out}')
    return result_path


def run_all(study, *, models=None, seeds=None, force=False):
    """Run every (model, seed) of the study not finished yet; return the result paths."""
    paths = []
    for model, seed, _ in study.run_names():
        if (models and model not in models) or (seeds and seed not in seeds):
            continue
        paths.append(run_study(study, model, seed, force=force))
    return paths


def main_error(message):
    """Print one error line for the study command; return exit status 2."""
    print(f'monet-ros study: {message}', file=sys.stderr)
    return 2
