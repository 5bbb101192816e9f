"""Behavioural decoder (paper section 3.4, Eq. 10-11): latent decision -> task probabilities.

Fitting uses scikit-learn; loading and prediction need numpy only, and the file is plain JSON.
"""
import dataclasses
import json
import math
import os
import re

import numpy as np

from monet_ros.model.arrays import as_numpy, feature_matrix
from monet_ros.model.rsm import merge_labels, TASK_CLASSES, TASK_MERGE

FORMAT_NAME = 'monet_ros.decoder'
FORMAT_VERSION = 1
DEFAULT_CLASSES = TASK_CLASSES
DEFAULT_MERGE = TASK_MERGE
DEFAULT_FEATURE = 'latent_decision'
DEFAULT_C_GRID = (0.001, 0.01, 0.1, 1.0, 10.0, 100.0)
PROBABILITY_RULE = ('per-class Platt sigmoids P_k = 1 / (1 + exp(a_k * f_k + b_k)) '
                    'normalised to sum 1')
ENTROPY_BASE = 'e'  # natural log: the entropy of K classes is at most ln K (ln 4 = 1.386)

_SHA256_RE = re.compile(r'^[0-9a-f]{64}$')
_ARRAY_FIELDS = ('mean', 'scale', 'coef', 'intercept', 'platt_a', 'platt_b')
_TOP_KEYS = ('format', 'version', 'classes', 'feature', 'feature_dim', 'checkpoint', 'scaler',
             'svm', 'platt', 'probability', 'entropy_base', 'cv', 'training')


class DecoderError(ValueError):
    """A decoder file that is missing, unreadable or malformed, or a decoder that cannot be fit."""


class CheckpointMismatchError(DecoderError):
    """A decoder file fitted on another checkpoint than the one it is loaded with."""


def entropy(p):
    """Return the Shannon entropy in nats (natural log) of a probability vector or rows of one.

    ``p`` is (K,) or (N, K), each row non-negative and summing to 1; ``0 * ln 0`` counts as 0.
    The uniform vector over K classes gives ln K (1.386 for 4 classes), a one-hot vector 0.
    """
    q = as_numpy(p).astype(np.float64)
    if q.ndim not in (1, 2) or q.shape[-1] < 1:
        raise ValueError(f'probabilities must be (K,) or (N, K), got shape {q.shape}')
    if not np.all(np.isfinite(q)) or np.any(q < 0):
        raise ValueError('probabilities must be finite and non-negative')
    if not np.allclose(q.sum(axis=-1), 1.0, atol=1e-6):
        raise ValueError('probabilities must sum to 1 along the last axis')
    terms = np.where(q > 0, q * np.log(np.where(q > 0, q, 1.0)), 0.0)
    return -terms.sum(axis=-1)


def _platt_fit(decision, positive, *, max_iter=100, min_step=1e-10, sigma=1e-12, eps=1e-5):
    """Fit Platt's ``P(y=1|f) = 1 / (1 + exp(a f + b))`` by maximum likelihood (Eq. 11).

    Newton's method with backtracking, after Lin, Lin and Weng (2007), "A note on Platt's
    probabilistic outputs", with Platt's smoothed targets so that separable data still gives
    finite (a, b). Returns ``(a, b)``.
    """
    f = np.asarray(decision, dtype=np.float64)
    y = np.asarray(positive, dtype=bool)
    n_pos = float(y.sum())
    n_neg = float(y.size - n_pos)
    hi, lo = (n_pos + 1.0) / (n_pos + 2.0), 1.0 / (n_neg + 2.0)
    t = np.where(y, hi, lo)

    def objective(a, b):
        z = a * f + b
        # -[t log p + (1 - t) log(1 - p)] with p = 1 / (1 + exp(z)), written without overflow.
        return float(np.sum(t * z + np.logaddexp(0.0, -z)))

    a, b = 0.0, math.log((n_neg + 1.0) / (n_pos + 1.0))
    fval = objective(a, b)
    for _ in range(max_iter):
        z = a * f + b
        p = np.exp(-np.logaddexp(0.0, z))  # 1 / (1 + exp(z))
        q = 1.0 - p
        d2 = p * q
        h11 = sigma + float(np.sum(f * f * d2))
        h22 = sigma + float(np.sum(d2))
        h21 = float(np.sum(f * d2))
        d1 = t - p
        g1 = float(np.sum(f * d1))
        g2 = float(np.sum(d1))
        if abs(g1) < eps and abs(g2) < eps:
            break
        det = h11 * h22 - h21 * h21
        da = -(h22 * g1 - h21 * g2) / det
        db = -(-h21 * g1 + h11 * g2) / det
        gd = g1 * da + g2 * db
        step = 1.0
        while step >= min_step:
            new_a, new_b = a + step * da, b + step * db
            new_f = objective(new_a, new_b)
            if new_f < fval + 1e-4 * step * gd:
                a, b, fval = new_a, new_b, new_f
                break
            step /= 2.0
        if step < min_step:
            break
    return a, b


@dataclasses.dataclass(frozen=True, kw_only=True, eq=False)
class Decoder:
    """A fitted decoder: standardisation, one-vs-rest linear SVM, per-class Platt sigmoids.

    ``predict_proba`` returns, for each class k, the Platt sigmoid
    ``1 / (1 + exp(a_k f_k + b_k))`` of the SVM output ``f_k = w_k . x_std + c_k`` (paper
    Eq. 11), and then divides the K sigmoids by their sum so that the vector sums to 1 (the
    sigmoids of a one-vs-rest SVM need not). Entropy is in nats (natural log).
    """

    classes: tuple
    feature: str
    feature_dim: int
    checkpoint_sha256: str
    checkpoint_name: str
    mean: np.ndarray
    scale: np.ndarray
    coef: np.ndarray
    intercept: np.ndarray
    platt_a: np.ndarray
    platt_b: np.ndarray
    C: float
    cv: dict
    training: dict

    def __post_init__(self):
        for name in _ARRAY_FIELDS:
            value = getattr(self, name)
            if isinstance(value, np.ndarray) and value.dtype.kind in 'iuf':
                # One memory layout for fitted and loaded decoders, so that both sum the dot
                # products in the same order and give bit-identical probabilities.
                value = np.array(value, dtype=np.float64, order='C')
                value.flags.writeable = False
                object.__setattr__(self, name, value)
        _validate_fields(self)

    @property
    def num_classes(self):
        """Number of classes K."""
        return len(self.classes)

    @property
    def max_entropy(self):
        """Entropy of the uniform vector, ln K (nats)."""
        return math.log(self.num_classes)

    def _features(self, x):
        x = as_numpy(x)
        if not (np.issubdtype(x.dtype, np.number) and x.dtype.kind != 'c'):
            raise ValueError(f'{self.feature} must be real-valued, got dtype {x.dtype}')
        x = x.astype(np.float64)
        single = x.ndim == 1
        if single:
            x = x[None]
        if x.ndim != 2 or x.shape[1] != self.feature_dim:
            raise ValueError(f'{self.feature} must be ({self.feature_dim},) or '
                             f'(N, {self.feature_dim}), got shape {tuple(x.shape)}')
        if not np.all(np.isfinite(x)):
            raise ValueError(f'{self.feature} contains non-finite values')
        return x, single

    def decision_function(self, x):
        """Return the SVM outputs f (N, K) (or (K,) for one vector) on standardised features."""
        x, single = self._features(x)
        f = ((x - self.mean) / self.scale) @ self.coef.T + self.intercept
        return f[0] if single else f

    def class_sigmoids(self, x):
        """Return the per-class Platt sigmoids (Eq. 11) before normalisation, in (0, 1)."""
        z = self.platt_a * self.decision_function(x) + self.platt_b
        return np.exp(-np.logaddexp(0.0, z))

    def predict_proba(self, x):
        """Return task probabilities (N, K) for (N, D) features, or (K,) for one (D,) vector.

        Each row is the per-class Platt sigmoids normalised to sum 1 (computed in log space,
        so it stays finite however far a sample lies from the margins).
        """
        z = self.platt_a * self.decision_function(x) + self.platt_b
        log_sig = -np.logaddexp(0.0, z)  # log(1 / (1 + exp(z)))
        log_sig -= log_sig.max(axis=-1, keepdims=True)
        p = np.exp(log_sig)
        return p / p.sum(axis=-1, keepdims=True)

    def entropy(self, p):
        """Return the entropy of probability vector(s) ``p`` in nats (at most ln K)."""
        return entropy(p)

    def label(self, p):
        """Return the class name with the highest probability (a list of names for (N, K))."""
        q = as_numpy(p)
        if q.shape[-1:] != (self.num_classes,) or q.ndim not in (1, 2):
            raise ValueError(f'probabilities must be ({self.num_classes},) or '
                             f'(N, {self.num_classes}), got shape {q.shape}')
        idx = np.argmax(q, axis=-1)
        if q.ndim == 1:
            return self.classes[int(idx)]
        return [self.classes[int(i)] for i in idx]

    def predict(self, x):
        """Return the most probable class name(s) for feature vector(s) ``x``."""
        return self.label(self.predict_proba(x))

    def to_dict(self):
        """Return the JSON-safe dict stored on disk (see ``save``)."""
        def floats(a):
            return np.asarray(a, dtype=np.float64).tolist()
        return {
            'format': FORMAT_NAME,
            'version': FORMAT_VERSION,
            'classes': list(self.classes),
            'feature': self.feature,
            'feature_dim': int(self.feature_dim),
            'checkpoint': {'sha256': self.checkpoint_sha256, 'name': self.checkpoint_name},
            'scaler': {'mean': floats(self.mean), 'scale': floats(self.scale)},
            'svm': {'loss': 'squared_hinge', 'multi_class': 'ovr', 'C': float(self.C),
                    'coef': floats(self.coef), 'intercept': floats(self.intercept)},
            'platt': {'a': floats(self.platt_a), 'b': floats(self.platt_b)},
            'probability': PROBABILITY_RULE,
            'entropy_base': ENTROPY_BASE,
            'cv': _plain(self.cv),
            'training': _plain(self.training),
        }

    def save(self, path):
        """Write the decoder as JSON to ``path`` atomically (a temporary file, then a rename)."""
        text = json.dumps(self.to_dict(), indent=1, allow_nan=False)
        tmp = f'{path}.tmp{os.getpid()}'
        try:
            with open(tmp, 'w', encoding='utf-8') as f:
                f.write(text + '\n')
            os.replace(tmp, path)
        finally:
            if os.path.exists(tmp):
                os.remove(tmp)


def _plain(value):
    """Return ``value`` with numpy scalars and arrays turned into JSON-safe Python values."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    return value


def _validate_fields(d):
    """Raise DecoderError unless every field of Decoder ``d`` has the right type and shape."""
    classes = d.classes
    if (not isinstance(classes, tuple) or len(classes) < 2
            or not all(isinstance(c, str) and c for c in classes)):
        raise DecoderError(f'classes must be at least 2 non-empty names, got {classes!r}')
    if len(set(classes)) != len(classes):
        raise DecoderError(f'classes must be unique, got {list(classes)}')
    if not isinstance(d.feature, str) or not d.feature:
        raise DecoderError(f'feature must be a non-empty name, got {d.feature!r}')
    if isinstance(d.feature_dim, bool) or not isinstance(d.feature_dim, int) or d.feature_dim < 1:
        raise DecoderError(f'feature_dim must be a positive integer, got {d.feature_dim!r}')
    if not isinstance(d.checkpoint_sha256, str) or not _SHA256_RE.match(d.checkpoint_sha256):
        raise DecoderError('checkpoint sha256 must be 64 lowercase hex digits, '
                           f'got {d.checkpoint_sha256!r}')
    if not isinstance(d.checkpoint_name, str):
        raise DecoderError(f'checkpoint name must be a string, got {d.checkpoint_name!r}')
    k, dim = len(classes), d.feature_dim
    shapes = {'mean': (dim,), 'scale': (dim,), 'coef': (k, dim), 'intercept': (k,),
              'platt_a': (k,), 'platt_b': (k,)}
    for name, shape in shapes.items():
        a = getattr(d, name)
        if not isinstance(a, np.ndarray) or a.dtype != np.float64:
            raise DecoderError(f'{name} must be a float64 array')
        if a.shape != shape:
            raise DecoderError(f'{name} must have shape {shape}, got {a.shape}')
        if not np.all(np.isfinite(a)):
            raise DecoderError(f'{name} contains non-finite values')
    if np.any(d.scale <= 0):
        raise DecoderError('scaler scale must be > 0')
    if (isinstance(d.C, bool) or not isinstance(d.C, (int, float)) or not math.isfinite(d.C)
            or d.C <= 0):
        raise DecoderError(f'svm C must be a positive number, got {d.C!r}')
    if not isinstance(d.cv, dict) or not isinstance(d.training, dict):
        raise DecoderError('cv and training must be mappings')


def _array(value, shape, where):
    """Return ``value`` (nested JSON lists) as a float64 array of ``shape``, else raise."""
    try:
        raw = np.asarray(value)
    except ValueError:
        raise DecoderError(f'{where}: ragged array') from None
    if raw.dtype.kind not in 'iuf':
        raise DecoderError(f'{where}: expected an array of numbers')
    if raw.shape != shape:
        raise DecoderError(f'{where}: expected shape {shape}, got {raw.shape}')
    return raw.astype(np.float64)


def _mapping(data, key, keys, where):
    value = data.get(key)
    if not isinstance(value, dict):
        raise DecoderError(f'{where}{key}: expected a mapping')
    missing = [k for k in keys if k not in value]
    if missing:
        raise DecoderError(f'{where}{key}: missing {missing}')
    return value


def _count(value, where):
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise DecoderError(f'{where}: expected a non-negative integer, got {value!r}')
    return value


def _positive_number(value, where):
    if (isinstance(value, bool) or not isinstance(value, (int, float))
            or not math.isfinite(value) or value <= 0):
        raise DecoderError(f'{where}: expected a positive number, got {value!r}')
    return float(value)


def _validate_cv(cv, c_value):
    """Check the cross-validation record: the grid, its scores, and that C is one of the grid."""
    cv = _mapping({'cv': cv}, 'cv', ('n_folds', 'seed', 'c_grid', 'mean_accuracy',
                                     'std_accuracy', 'best_accuracy'), '')
    if _count(cv['n_folds'], 'cv.n_folds') < 2:
        raise DecoderError('cv.n_folds: must be >= 2')
    if isinstance(cv['seed'], bool) or not isinstance(cv['seed'], int):
        raise DecoderError(f'cv.seed: expected an integer, got {cv["seed"]!r}')
    grid = cv['c_grid']
    if not isinstance(grid, list) or not grid:
        raise DecoderError('cv.c_grid: expected a non-empty list')
    grid = [_positive_number(c, 'cv.c_grid[]') for c in grid]
    for key in ('mean_accuracy', 'std_accuracy'):
        scores = _array(cv[key], (len(grid),), f'cv.{key}')
        if not np.all((scores >= 0) & (scores <= 1)):
            raise DecoderError(f'cv.{key}: scores must be in [0, 1]')
    best = cv['best_accuracy']
    if isinstance(best, bool) or not isinstance(best, (int, float)) or not 0 <= best <= 1:
        raise DecoderError(f'cv.best_accuracy: expected a number in [0, 1], got {best!r}')
    if c_value not in grid:
        raise DecoderError(f'svm.C {c_value} is not in cv.c_grid {grid}')
    return cv


def _validate_training(training, classes):
    """Check the training record: per-class counts that match the classes and the total."""
    training = _mapping({'training': training}, 'training',
                        ('n_samples', 'counts', 'merge', 'dropped'), '')
    n = _count(training['n_samples'], 'training.n_samples')
    counts = training['counts']
    if not isinstance(counts, dict) or sorted(counts) != sorted(classes):
        raise DecoderError(f'training.counts: expected one count per class {list(classes)}')
    total = sum(_count(v, f'training.counts.{c}') for c, v in counts.items())
    if total != n:
        raise DecoderError(f'training.counts: sum {total} != training.n_samples {n}')
    for key in ('merge', 'dropped'):
        if not isinstance(training[key], dict):
            raise DecoderError(f'training.{key}: expected a mapping')
    return training


def decoder_from_dict(data):
    """Build a Decoder from the dict stored on disk, validating every field; DecoderError if not.

    The messages do not name a file; ``load_decoder`` prefixes the path.
    """
    if not isinstance(data, dict):
        raise DecoderError('expected a JSON object at the top level')
    if data.get('format') != FORMAT_NAME:
        raise DecoderError(f'not a {FORMAT_NAME} file (format {data.get("format")!r})')
    if data.get('version') != FORMAT_VERSION:
        raise DecoderError(f'unsupported version {data.get("version")!r} '
                           f'(this code reads version {FORMAT_VERSION})')
    missing = [k for k in _TOP_KEYS if k not in data]
    unknown = sorted(set(data) - set(_TOP_KEYS))
    if missing:
        raise DecoderError(f'missing field(s) {missing}')
    if unknown:
        raise DecoderError(f'unknown field(s) {unknown}')
    classes = data['classes']
    if not isinstance(classes, list):
        raise DecoderError('classes: expected a list of names')
    classes = tuple(classes)
    if len(classes) < 2 or not all(isinstance(c, str) and c for c in classes):
        raise DecoderError(f'classes: expected at least 2 non-empty names, got {list(classes)}')
    if len(set(classes)) != len(classes):
        raise DecoderError(f'classes: names must be unique, got {list(classes)}')
    k = len(classes)
    dim = data['feature_dim']
    if isinstance(dim, bool) or not isinstance(dim, int) or dim < 1:
        raise DecoderError(f'feature_dim: expected a positive integer, got {dim!r}')
    if data['probability'] != PROBABILITY_RULE:
        raise DecoderError(f'probability: unknown rule {data["probability"]!r}')
    if data['entropy_base'] != ENTROPY_BASE:
        raise DecoderError(f'entropy_base: expected {ENTROPY_BASE!r}, got '
                           f'{data["entropy_base"]!r}')
    ckpt = _mapping(data, 'checkpoint', ('sha256', 'name'), '')
    scaler = _mapping(data, 'scaler', ('mean', 'scale'), '')
    svm = _mapping(data, 'svm', ('loss', 'multi_class', 'C', 'coef', 'intercept'), '')
    platt = _mapping(data, 'platt', ('a', 'b'), '')
    if svm['loss'] != 'squared_hinge' or svm['multi_class'] != 'ovr':
        raise DecoderError(f'svm: expected a squared_hinge one-vs-rest SVM, got loss '
                           f'{svm["loss"]!r}, multi_class {svm["multi_class"]!r}')
    c_value = _positive_number(svm['C'], 'svm.C')
    decoder = Decoder(
        classes=classes,
        feature=data['feature'],
        feature_dim=dim,
        checkpoint_sha256=ckpt['sha256'],
        checkpoint_name=ckpt['name'],
        mean=_array(scaler['mean'], (dim,), 'scaler.mean'),
        scale=_array(scaler['scale'], (dim,), 'scaler.scale'),
        coef=_array(svm['coef'], (k, dim), 'svm.coef'),
        intercept=_array(svm['intercept'], (k,), 'svm.intercept'),
        platt_a=_array(platt['a'], (k,), 'platt.a'),
        platt_b=_array(platt['b'], (k,), 'platt.b'),
        C=c_value,
        cv=_validate_cv(data['cv'], c_value),
        training=_validate_training(data['training'], classes),
    )
    return decoder


def load_decoder(path, expected_checkpoint_sha256=None):
    """Load a decoder JSON file (no pickle, no code run), validating every field and shape.

    With ``expected_checkpoint_sha256`` (the SHA-256 of the model checkpoint in use), a file
    fitted on another checkpoint is refused with CheckpointMismatchError naming both hashes.
    Any missing, unreadable or malformed file raises DecoderError with one line naming it.
    """
    try:
        with open(path, 'r', encoding='utf-8') as f:
            text = f.read()
    except FileNotFoundError:
        raise DecoderError(f'{path}: decoder file not found') from None
    except UnicodeDecodeError:
        raise DecoderError(f'{path}: decoder file is not UTF-8 text (not JSON)') from None
    except OSError as exc:
        raise DecoderError(f'{path}: cannot read decoder file ({exc.strerror or exc})') from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise DecoderError(f'{path}: not valid JSON (line {exc.lineno}, column {exc.colno}: '
                           f'{exc.msg})') from None
    try:
        decoder = decoder_from_dict(data)
    except DecoderError as exc:
        raise DecoderError(f'{path}: malformed decoder file: {exc}') from None
    if expected_checkpoint_sha256 is not None:
        expected = str(expected_checkpoint_sha256).lower()
        if expected != decoder.checkpoint_sha256:
            name = f' ({decoder.checkpoint_name})' if decoder.checkpoint_name else ''
            raise CheckpointMismatchError(
                f'{path}: decoder was fitted on checkpoint sha256 {decoder.checkpoint_sha256}'
                f'{name}, but the model in use has sha256 {expected}; refit it with '
                f'monet-ros fit-decoder')
    return decoder


def _resolve_merge(classes, merge):
    """Return the label mapping to apply: ``merge``, or the applicable part of DEFAULT_MERGE."""
    if merge is None:
        return {s: t for s, t in DEFAULT_MERGE.items() if t in classes and s not in classes}
    merge = {str(s): str(t) for s, t in dict(merge).items()}
    for source, target in merge.items():
        if target not in classes:
            raise DecoderError(f'merge {source}={target}: {target} is not one of the classes '
                               f'{list(classes)}')
        if source in classes:
            raise DecoderError(f'merge {source}={target}: {source} is itself a class; '
                               'drop it from the classes to merge it')
    return merge


def fit_decoder(features, labels, *, checkpoint_sha256, checkpoint_name='',
                classes=DEFAULT_CLASSES, merge=None, drop_unknown=False,
                feature=DEFAULT_FEATURE, c_grid=DEFAULT_C_GRID, n_folds=5, seed=0,
                max_iter=10000):
    """Fit the decoder on ``features`` (N, D) and task ``labels`` (N,) strings; return it.

    Labels are first regrouped with ``merge`` (default: SI -> ST when ST is a class and SI is
    not); labels then outside ``classes`` are an error unless ``drop_unknown``. Regrouping
    only refits this decoder, never the network. C is chosen from ``c_grid`` by stratified
    ``n_folds``-fold cross-validation accuracy (ties go to the smaller C, the stronger
    regularisation); the standardisation is refit inside each fold. The Platt sigmoids are
    fitted on the out-of-fold SVM outputs at the chosen C; the SVM and scaler stored are then
    refit on all samples.
    """
    # sklearn only here: loading a decoder must not need it.
    from sklearn.model_selection import cross_val_predict, StratifiedKFold
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler
    from sklearn.svm import LinearSVC

    classes = tuple(str(c) for c in classes)
    if len(classes) < 2 or len(set(classes)) != len(classes):
        raise DecoderError(f'need at least 2 distinct classes, got {list(classes)}')
    x, raw = feature_matrix(features, labels, error=DecoderError, allow_empty=False)
    mapping = _resolve_merge(classes, merge)
    merged_counts = {s: int(np.sum(raw == s)) for s in mapping}
    y = merge_labels(raw, mapping)
    known = np.isin(y, classes)
    dropped = {str(s): int(np.sum(y == s)) for s in sorted(set(y[~known].tolist()))}
    if dropped and not drop_unknown:
        raise DecoderError(f'labels {sorted(dropped)} are not among the classes {list(classes)} '
                           '(merge them or pass drop_unknown)')
    x, y = x[known], y[known]
    counts = {c: int(np.sum(y == c)) for c in classes}
    empty = [c for c, n in counts.items() if n < 2]
    if empty:
        raise DecoderError(f'every class needs at least 2 samples; too few for {empty} '
                           f'(counts {counts})')
    folds = min(int(n_folds), min(counts.values()))
    if folds < 2:
        raise DecoderError(f'n_folds must be >= 2, got {n_folds}')
    grid = [float(c) for c in c_grid]
    if not grid or any(not math.isfinite(c) or c <= 0 for c in grid):
        raise DecoderError(f'c_grid must be positive numbers, got {list(c_grid)}')
    y_idx = np.array([classes.index(c) for c in y])
    splitter = StratifiedKFold(n_splits=folds, shuffle=True, random_state=seed)
    splits = list(splitter.split(x, y_idx))

    def model(c_value):
        return make_pipeline(StandardScaler(), LinearSVC(
            C=c_value, loss='squared_hinge', penalty='l2', max_iter=max_iter,
            random_state=seed))

    def ovr_scores(f):
        # A binary LinearSVC has one output (positive = classes[1]); one-vs-rest wants both.
        return np.stack([-f, f], axis=1) if f.ndim == 1 else f  # (N,) -> (N, 2)

    means, stds = [], []
    for c_value in grid:
        acc = []
        for train, test in splits:
            m = model(c_value).fit(x[train], y_idx[train])
            acc.append(float(np.mean(m.predict(x[test]) == y_idx[test])))
        means.append(float(np.mean(acc)))
        stds.append(float(np.std(acc)))
    best_acc = max(means)
    best = min(i for i, m in enumerate(means) if m >= best_acc - 1e-12)
    c_best = grid[best]

    oof = ovr_scores(cross_val_predict(model(c_best), x, y_idx, cv=splits,
                                       method='decision_function'))
    platt = [_platt_fit(oof[:, k], y_idx == k) for k in range(len(classes))]
    final = model(c_best).fit(x, y_idx)
    scaler, svm = final[0], final[1]
    coef = np.asarray(svm.coef_, dtype=np.float64)
    intercept = np.asarray(svm.intercept_, dtype=np.float64)
    if coef.shape[0] == 1:
        coef = np.concatenate([-coef, coef])  # (1, D) -> (2, D)
        intercept = np.concatenate([-intercept, intercept])
    return Decoder(
        classes=classes, feature=str(feature), feature_dim=int(x.shape[1]),
        checkpoint_sha256=str(checkpoint_sha256).lower(), checkpoint_name=str(checkpoint_name),
        mean=np.asarray(scaler.mean_, dtype=np.float64),
        scale=np.asarray(scaler.scale_, dtype=np.float64),
        coef=coef, intercept=intercept,
        platt_a=np.array([a for a, _ in platt]), platt_b=np.array([b for _, b in platt]),
        C=c_best,
        cv={'n_folds': folds, 'seed': int(seed), 'c_grid': grid, 'mean_accuracy': means,
            'std_accuracy': stds, 'best_accuracy': best_acc},
        training={'n_samples': int(len(y)), 'counts': counts, 'merge': mapping,
                  'merged_counts': merged_counts, 'dropped': dropped},
    )
