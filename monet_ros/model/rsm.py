"""Task-specificity RSM and similarity score (paper section 4.2) of any feature matrix.

S_ab = mean cosine similarity over pairs (i in a, j in b) (average linkage), row-wise softmax
over b, score = trace: 1.0 when all K classes look alike, K e / (e + K - 1) when orthogonal.
"""
from dataclasses import dataclass

import numpy as np

from monet_ros.model.arrays import as_numpy, feature_matrix

MISSING_MODES = ('error', 'drop')
# The decoder's four task classes; the paper merges straight-through-intersection (SI) into
# straight driving (ST) for the analysis (appendix).
TASK_CLASSES = ('ST', 'LT', 'RT', 'CA')
TASK_MERGE = {'SI': 'ST'}


@dataclass(frozen=True, eq=False)
class RSMResult:
    """The similarity matrix of one feature, its row-wise softmax and the similarity score.

    ``similarity[a, b]`` is the mean cosine similarity S_ab, ``rsm`` its row-wise softmax,
    ``score`` the trace of ``rsm``. ``classes`` lists the rows in order (classes without
    samples removed when ``missing='drop'``; they are listed in ``absent``); ``counts`` gives
    the number of samples of every requested class.
    """

    classes: tuple
    counts: dict
    similarity: np.ndarray
    rsm: np.ndarray
    score: float
    absent: tuple
    include_self_pairs: bool


def row_softmax(matrix):
    """Return the softmax of each row of ``matrix`` (K, K): rows are positive and sum to 1."""
    m = np.asarray(matrix, dtype=np.float64)
    e = np.exp(m - m.max(axis=1, keepdims=True))
    return e / e.sum(axis=1, keepdims=True)


def class_similarity(features, labels, *, classes=None, include_self_pairs=False,
                     missing='error'):
    """Return the RSM of ``features`` (N, D) grouped by ``labels`` (N,) as an RSMResult.

    Labels are compared as strings. ``classes`` fixes the rows' order (default: the sorted
    distinct labels); samples whose label is not among ``classes`` are ignored.

    Within a class (a == b) the pairs i == j are excluded by default: each one contributes
    cos = 1 whatever the representation, which would pull small classes' diagonal towards 1.
    The diagonal is then the mean over distinct pairs, and a class needs 2 samples.
    ``include_self_pairs=True`` averages over all n_a^2 pairs instead.

    A zero feature vector has cosine similarity 0 with everything (as in scikit-learn). A
    requested class with no samples raises ValueError (``missing='error'``) or is left out of
    the matrix and listed in ``absent`` (``missing='drop'``).

    The sums are vectorised: with unit rows u_i and class sums s_a, the sum of cos over
    (i in a, j in b) is s_a . s_b, so the cost is O(N D + K^2 D).
    """
    if missing not in MISSING_MODES:
        raise ValueError(f'missing must be one of {MISSING_MODES}, got {missing!r}')
    x, y = feature_matrix(features, labels)
    if classes is None:
        classes = sorted(set(y.tolist()))
    classes = tuple(str(c) for c in classes)
    if not classes or len(set(classes)) != len(classes):
        raise ValueError(f'classes must be distinct and non-empty, got {list(classes)}')
    counts = {c: int(np.sum(y == c)) for c in classes}
    absent = tuple(c for c in classes if counts[c] == 0)
    if absent and missing == 'error':
        raise ValueError(f'no samples for class(es) {list(absent)} (counts {counts}); '
                         "pass missing='drop' to leave them out")
    present = tuple(c for c in classes if counts[c] > 0)
    if not present:
        raise ValueError(f'no samples for any of the classes {list(classes)}')
    if not include_self_pairs:
        single = [c for c in present if counts[c] < 2]
        if single:
            raise ValueError(f'class(es) {single} have 1 sample: the within-class similarity '
                             'over distinct pairs needs 2 (or include_self_pairs=True)')

    norms = np.linalg.norm(x, axis=1, keepdims=True)
    units = np.divide(x, norms, out=np.zeros_like(x), where=norms > 0)  # zero rows stay zero
    onehot = (y[None, :] == np.asarray(present)[:, None]).astype(np.float64)  # (K, N)
    sums = onehot @ units  # (K, N) @ (N, D) -> (K, D): s_a
    n = onehot.sum(axis=1)  # (K,)
    pair_sums = sums @ sums.T  # (K, K): sum of cos over all (i in a, j in b)
    pairs = np.outer(n, n)
    if not include_self_pairs:
        # Remove the i == j terms u_i . u_i (1 for a non-zero row, 0 for a zero row).
        self_terms = onehot @ (norms[:, 0] > 0).astype(np.float64)  # (K,)
        pair_sums[np.diag_indices_from(pair_sums)] -= self_terms
        pairs[np.diag_indices_from(pairs)] -= n
    similarity = pair_sums / pairs
    soft = row_softmax(similarity)
    return RSMResult(classes=present, counts=counts, similarity=similarity, rsm=soft,
                     score=float(np.trace(soft)), absent=absent,
                     include_self_pairs=bool(include_self_pairs))


def similarity_score(features, labels, **kwargs):
    """Return the similarity score (trace of the row-softmaxed RSM); see ``class_similarity``."""
    return class_similarity(features, labels, **kwargs).score


def merge_labels(labels, mapping):
    """Return ``labels`` (strings) with every label that is a key of ``mapping`` replaced."""
    return np.array([mapping.get(str(s), str(s)) for s in labels], dtype=object).astype(str)


def task_similarity(features, task_ids, task_names, *, classes=TASK_CLASSES, merge=None):
    """Return the RSMResult of ``features`` (N, D) by task, SI merged into ST as in the paper.

    ``task_ids`` (N,) index ``task_names``; a negative id (no label) drops the row; classes
    without samples are left out (``missing='drop'``). ``merge`` defaults to TASK_MERGE.
    """
    ids = np.asarray(task_ids).reshape(-1)
    keep = ids >= 0
    names = np.asarray(task_names, dtype=str)
    labels = merge_labels(names[ids[keep]], TASK_MERGE if merge is None else merge)
    return class_similarity(as_numpy(features)[keep], labels, classes=list(classes),
                            missing='drop')
