"""Figures of the post-hoc interpretation: paper Fig. 7 style timelines and learning curves.

Pure matplotlib (Agg backend) over plain arrays, so the same code draws from a replayed bag, a
live run's recording, or an offline evaluation.
"""
import numpy as np

from monet_ros.interpret.saliency import overlay


def _pyplot():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def decision_timeline(path, *, times_s, probabilities, class_names, entropy, steering,
                      snapshots=(), title='MoNet decision timeline', max_entropy=None,
                      sources=(), end_s=None):
    """Write a Fig. 7 style PNG to ``path``.

    ``times_s`` (T,), ``probabilities`` (T, K), ``entropy`` (T,) and ``steering`` (T,) share one
    time axis (``steering`` may have its own length if given as (times, values)).
    ``snapshots`` is a sequence of (time_s, camera image (H, W) uint8 or [-1, 1] float,
    saliency (h, w) in [0, 1]) drawn as camera + saliency overlays above the curves.
    ``sources`` is the hybrid's hand-overs, (time_s, source name) in time order: each is
    marked by a dashed line, and the spans the controller drives are shaded (until ``end_s``,
    default the last time).
    """
    plt = _pyplot()
    times_s = np.asarray(times_s, dtype=float)
    probabilities = np.asarray(probabilities, dtype=float).reshape(len(times_s), -1)
    if probabilities.shape[1] != len(class_names):
        raise ValueError(f'{probabilities.shape[1]} probability columns for '
                         f'{len(class_names)} class names')
    if isinstance(steering, tuple):
        steer_t, steer_v = (np.asarray(a, dtype=float) for a in steering)
    else:
        steer_t, steer_v = times_s, np.asarray(steering, dtype=float)
    n_snap = len(snapshots)
    fig = plt.figure(figsize=(12, 8.5 if n_snap else 6.5), dpi=100)
    grid = fig.add_gridspec(4 if n_snap else 3, max(n_snap, 1),
                            height_ratios=([1.6] if n_snap else []) + [1.2, 0.8, 0.8])
    row = 0
    if n_snap:
        for k, (t, image, sal) in enumerate(snapshots):
            ax = fig.add_subplot(grid[0, k])
            ax.imshow(overlay(image, sal))
            ax.set_title(f't = {t:.1f} s', fontsize=9)
            ax.axis('off')
        row = 1
    ax_p = fig.add_subplot(grid[row, :])
    for k, name in enumerate(class_names):
        ax_p.plot(times_s, probabilities[:, k], label=name, linewidth=1.2)
    ax_p.set_ylabel('probability')
    ax_p.set_ylim(-0.02, 1.02)
    ax_p.legend(loc='upper right', ncol=len(class_names), fontsize=8)
    ax_e = fig.add_subplot(grid[row + 1, :], sharex=ax_p)
    ax_e.plot(times_s, entropy, color='k', linewidth=1.0)
    if max_entropy is not None:
        ax_e.axhline(max_entropy, color='grey', linestyle=':', linewidth=0.8)
    ax_e.set_ylabel('entropy (nats)')
    ax_s = fig.add_subplot(grid[row + 2, :], sharex=ax_p)
    ax_s.plot(steer_t, steer_v, color='tab:purple', linewidth=1.0)
    ax_s.axhline(0.0, color='grey', linewidth=0.5)
    ax_s.set_ylabel('steering (+ left)')
    ax_s.set_ylim(-1.05, 1.05)
    ax_s.set_xlabel('time (s)')
    for t, _, _ in snapshots:
        for ax in (ax_p, ax_e, ax_s):
            ax.axvline(t, color='grey', linewidth=0.6, alpha=0.6)
    _mark_sources(sources, (ax_p, ax_e, ax_s), end_s if end_s is not None else
                  float(max(times_s.max(initial=0.0), steer_t.max(initial=0.0))))
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def _mark_sources(sources, axes, end_s):
    """Shade the controller's spans and mark every hand-over on ``axes``."""
    sources = list(sources)
    label = 'controller drives'
    for k, (t, name) in enumerate(sources):
        until = sources[k + 1][0] if k + 1 < len(sources) else end_s
        for ax in axes:
            ax.axvline(t, color='tab:red', linestyle='--', linewidth=0.8)
        if name == 'controller' and until > t:
            for ax in axes:
                ax.axvspan(t, until, color='tab:orange', alpha=0.25, linewidth=0,
                           label=label if ax is axes[-1] else None)
            label = None
    if label is None:
        axes[-1].legend(loc='lower left', fontsize=8)


def learning_curves(path, rows, *, keys=('train_l1', 'val_l1'), title='Learning curves'):
    """Write a PNG of metrics rows (dicts with 'step' and ``keys``) from a trainer's CSV."""
    plt = _pyplot()
    fig, axes = plt.subplots(len(keys), 1, figsize=(8, 2.4 * len(keys)), sharex=True,
                             squeeze=False)
    for ax, key in zip(axes[:, 0], keys):
        pts = [(float(r['step']), float(r[key])) for r in rows
               if r.get(key) not in (None, '', 'nan')]
        if pts:
            steps, values = zip(*pts)
            ax.plot(steps, values, marker='.', linewidth=1.0)
        ax.set_ylabel(key)
    axes[-1, 0].set_xlabel('step')
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
