"""``monet-ros fit-decoder``: fit the task decoder on exported features and write it as JSON.

The features file is an .npz with the feature matrix under its name and task labels under
``task`` (strings, or integers indexing a ``task_names`` array); the checkpoint is only hashed.
"""
import os
import sys


def add_arguments(parser):
    """Register the fit-decoder options on ``parser``."""
    parser.add_argument('--features', required=True, metavar='FILE.npz',
                        help='features and task labels (keys: the feature name, task, '
                             '[task_names])')
    parser.add_argument('--checkpoint', required=True, metavar='CKPT',
                        help='model checkpoint the features came from (only its SHA-256 is '
                             'read and stored)')
    parser.add_argument('--out', required=True, metavar='DECODER.json', help='output file')
    parser.add_argument('--classes', default='ST,LT,RT,CA',
                        help='comma-separated class order (default: %(default)s)')
    parser.add_argument('--merge', action='append', default=None, metavar='SRC=DST',
                        help='regroup label SRC into class DST (repeatable or comma-separated; '
                             'default: SI=ST when ST is a class and SI is not)')
    parser.add_argument('--no-merge', action='store_true', help='apply no regrouping at all')
    parser.add_argument('--drop-unknown', action='store_true',
                        help='ignore samples whose label is not among the classes '
                             '(default: refuse them)')
    parser.add_argument('--feature', default='latent_decision',
                        help='feature key in the .npz (default: %(default)s)')
    parser.add_argument('--folds', type=int, default=5,
                        help='stratified cross-validation folds (default: %(default)s)')
    parser.add_argument('--c-grid', default=None, metavar='C1,C2,...',
                        help='SVM C values to cross-validate (default: 1e-3 .. 1e2)')
    parser.add_argument('--seed', type=int, default=0, help='CV shuffling seed')


def _split(text):
    return [t.strip() for t in text.split(',') if t.strip()]


def parse_merge(items):
    """Turn ``['SI=ST', 'A=B,C=D']`` into ``{'SI': 'ST', 'A': 'B', 'C': 'D'}``."""
    mapping = {}
    for item in items:
        for pair in _split(item):
            source, sep, target = pair.partition('=')
            if not sep or not source.strip() or not target.strip():
                raise ValueError(f'--merge {pair!r}: expected SRC=DST, e.g. SI=ST')
            mapping[source.strip()] = target.strip()
    return mapping


def load_features(path, feature):
    """Return ``(features (N, D), labels (N,) str)`` from the .npz at ``path``, or raise."""
    import zipfile

    import numpy as np

    try:
        archive = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise ValueError(f'{path}: features file not found') from None
    except (OSError, ValueError, zipfile.BadZipFile) as exc:
        raise ValueError(f'{path}: not a readable .npz file ({exc})') from None
    if not hasattr(archive, 'files'):
        raise ValueError(f'{path}: expected an .npz archive, got a single array')
    with archive:
        keys = list(archive.files)
        for key in (feature, 'task'):
            if key not in keys:
                raise ValueError(f'{path}: no array {key!r} (arrays: {keys})')
        try:
            x = archive[feature]
            task = archive['task']
            names = archive['task_names'] if 'task_names' in keys else None
        except ValueError as exc:
            raise ValueError(f'{path}: cannot read arrays without pickle ({exc})') from None
    if x.ndim != 2:
        raise ValueError(f'{path}: {feature!r} must be (N, D), got shape {x.shape}')
    if task.ndim != 1 or task.shape[0] != x.shape[0]:
        raise ValueError(f'{path}: task must be (N,) = ({x.shape[0]},), got shape {task.shape}')
    if task.dtype.kind in 'US':
        labels = task.astype(str)
    elif task.dtype.kind in 'iu':
        if names is None:
            raise ValueError(f'{path}: integer task labels need a task_names array')
        if names.ndim != 1 or names.dtype.kind not in 'US':
            raise ValueError(f'{path}: task_names must be a 1-D array of strings')
        if task.size and (task.min() < 0 or task.max() >= len(names)):
            raise ValueError(f'{path}: task labels must index task_names (0..{len(names) - 1}), '
                             f'got {task.min()}..{task.max()}')
        labels = names.astype(str)[task]
    else:
        raise ValueError(f'{path}: task must hold strings or integers, got dtype {task.dtype}')
    return x, labels


def run(args):
    """Fit and save the decoder; print the cross-validation result and the counts."""
    from monet_ros.hashing import file_sha256
    from monet_ros.interpret import decoder as dec

    try:
        classes = _split(args.classes)
        if args.no_merge and args.merge:
            raise ValueError('--merge and --no-merge contradict each other')
        merge = {} if args.no_merge else (parse_merge(args.merge) if args.merge else None)
        c_grid = dec.DEFAULT_C_GRID
        if args.c_grid is not None:
            try:
                c_grid = tuple(float(c) for c in _split(args.c_grid))
            except ValueError:
                raise ValueError(f'--c-grid {args.c_grid!r}: expected numbers') from None
        x, labels = load_features(args.features, args.feature)
        try:
            sha = file_sha256(args.checkpoint)
        except OSError as exc:
            raise ValueError(f'{args.checkpoint}: cannot read checkpoint '
                             f'({exc.strerror or exc})') from None
        decoder = dec.fit_decoder(
            x, labels, checkpoint_sha256=sha,
            checkpoint_name=os.path.basename(args.checkpoint), classes=classes, merge=merge,
            drop_unknown=args.drop_unknown, feature=args.feature, c_grid=c_grid,
            n_folds=args.folds, seed=args.seed)
        decoder.save(args.out)
    except (ValueError, OSError) as exc:
        print(f'fit-decoder: error: {exc}', file=sys.stderr)
        return 1
    t, cv = decoder.training, decoder.cv
    print(f'{t["n_samples"]} samples of {decoder.feature} ({decoder.feature_dim} dims) from '
          f'{args.features}; checkpoint {decoder.checkpoint_name} sha256 '
          f'{decoder.checkpoint_sha256}')
    print('counts: ' + ', '.join(f'{c}={n}' for c, n in t['counts'].items()))
    for source, target in t['merge'].items():
        print(f'merged {source} -> {target}: {t["merged_counts"].get(source, 0)} samples')
    if t['dropped']:
        print('dropped: ' + ', '.join(f'{c}={n}' for c, n in t['dropped'].items()))
    for c_value, mean, std in zip(cv['c_grid'], cv['mean_accuracy'], cv['std_accuracy']):
        print(f'C={c_value:g}: CV accuracy {mean:.4f} +/- {std:.4f}')
    print(f'chosen C={decoder.C:g}: {cv["n_folds"]}-fold CV accuracy {cv["best_accuracy"]:.4f}')
    print(f'wrote {args.out}')
    return 0
