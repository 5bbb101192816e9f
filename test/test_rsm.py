"""RSM and similarity score: hand-computed answers, a brute-force reference, edge cases."""
import math

import numpy as np
import pytest

from monet_ros.model.rsm import class_similarity, row_softmax, similarity_score

CLASSES = ('ST', 'LT', 'RT', 'CA')


def brute_force_similarity(x, y, classes, include_self_pairs):
    """S_ab by explicit loops over all pairs (zero vectors have cosine 0)."""
    def cos(u, v):
        nu, nv = np.linalg.norm(u), np.linalg.norm(v)
        return 0.0 if nu == 0 or nv == 0 else float(u @ v / (nu * nv))
    s = np.zeros((len(classes), len(classes)))
    for a, ca in enumerate(classes):
        for b, cb in enumerate(classes):
            vals = [cos(x[i], x[j]) for i in np.flatnonzero(y == ca)
                    for j in np.flatnonzero(y == cb) if include_self_pairs or i != j]
            s[a, b] = np.mean(vals)
    return s


def test_orthogonal_classes_score_by_hand():
    """Each class on its own axis (any positive lengths): S = I, score = 4e / (e + 3)."""
    rng = np.random.default_rng(1)
    x = np.concatenate([np.outer(rng.uniform(0.5, 3.0, 5), np.eye(4)[k]) for k in range(4)])
    y = np.repeat(CLASSES, 5)
    r = class_similarity(x, y, classes=CLASSES)
    np.testing.assert_allclose(r.similarity, np.eye(4), atol=1e-12)
    e = math.e
    np.testing.assert_allclose(np.diag(r.rsm), e / (e + 3))
    assert r.score == pytest.approx(4 * e / (e + 3))  # 1.8995
    assert r.classes == CLASSES and r.counts == {c: 5 for c in CLASSES}


def test_identical_features_score_one():
    """Every sample the same vector: S is all ones, the softmax uniform, the score 1.0."""
    x = np.tile([0.3, -1.0, 2.0], (12, 1))
    y = np.repeat(CLASSES, 3)
    r = class_similarity(x, y, classes=CLASSES)
    np.testing.assert_allclose(r.similarity, 1.0)
    np.testing.assert_allclose(r.rsm, 0.25)
    assert r.score == pytest.approx(1.0)


def test_small_case_by_hand_with_and_without_self_pairs():
    """a = {e1, e2}, b = {e1, e1}: the diagonal depends on the self-pair rule as computed."""
    x = np.array([[1.0, 0.0], [0.0, 1.0], [2.0, 0.0], [1.0, 0.0]])
    y = np.array(['a', 'a', 'b', 'b'])
    excl = class_similarity(x, y)
    # S_aa = cos(e1, e2) = 0, S_bb = 1, S_ab = (1 + 1 + 0 + 0) / 4 = 0.5.
    np.testing.assert_allclose(excl.similarity, [[0.0, 0.5], [0.5, 1.0]], atol=1e-12)
    e5, e1 = math.exp(0.5), math.e
    assert excl.score == pytest.approx(1 / (1 + e5) + e1 / (e5 + e1))
    incl = class_similarity(x, y, include_self_pairs=True)
    # S_aa = (1 + 0 + 0 + 1) / 4 = 0.5 once the two self pairs count.
    np.testing.assert_allclose(incl.similarity, [[0.5, 0.5], [0.5, 1.0]], atol=1e-12)
    assert incl.include_self_pairs and not excl.include_self_pairs


@pytest.mark.parametrize('include_self_pairs', [False, True])
def test_matches_brute_force(include_self_pairs):
    """The vectorised sums equal an explicit loop over pairs, zero vectors included."""
    rng = np.random.default_rng(2)
    x = rng.normal(size=(30, 5))
    x[3] = 0.0
    y = rng.choice(CLASSES, size=30)
    y[:8] = CLASSES * 2  # every class has at least 2 samples
    r = class_similarity(x, y, classes=CLASSES, include_self_pairs=include_self_pairs)
    np.testing.assert_allclose(
        r.similarity, brute_force_similarity(x, y, CLASSES, include_self_pairs), atol=1e-12)
    np.testing.assert_allclose(r.rsm, row_softmax(r.similarity))
    np.testing.assert_allclose(r.rsm.sum(axis=1), 1.0)
    assert r.score == pytest.approx(np.trace(r.rsm))


def test_invariances_and_class_order():
    """Positive row scaling and sample order change nothing; class order permutes the matrix."""
    rng = np.random.default_rng(3)
    x = rng.normal(size=(20, 4))
    y = np.repeat(CLASSES, 5)
    base = class_similarity(x, y, classes=CLASSES)
    scaled = class_similarity(x * rng.uniform(0.1, 10, (20, 1)), y, classes=CLASSES)
    np.testing.assert_allclose(scaled.similarity, base.similarity, atol=1e-12)
    perm = rng.permutation(20)
    shuffled = class_similarity(x[perm], y[perm], classes=CLASSES)
    np.testing.assert_allclose(shuffled.similarity, base.similarity, atol=1e-12)
    order = [3, 1, 0, 2]
    other = class_similarity(x, y, classes=[CLASSES[i] for i in order])
    np.testing.assert_allclose(other.similarity, base.similarity[np.ix_(order, order)],
                               atol=1e-12)
    assert other.score == pytest.approx(base.score)
    assert similarity_score(x, y, classes=CLASSES) == base.score


def test_integer_labels_and_default_class_order():
    """Labels compare as strings; default classes are the sorted distinct labels."""
    x = np.eye(2)[[0, 0, 1, 1]]
    r = class_similarity(x, np.array([1, 1, 0, 0]))
    assert r.classes == ('0', '1')
    np.testing.assert_allclose(r.similarity, np.eye(2), atol=1e-12)


def test_classes_without_samples():
    """An empty class is an error by default; with missing='drop' it is left out and listed."""
    x = np.eye(3)[[0, 0, 1, 1, 2, 2]]
    y = np.array(['ST', 'ST', 'LT', 'LT', 'RT', 'RT'])
    with pytest.raises(ValueError, match=r"no samples for class\(es\) \['CA'\]"):
        class_similarity(x, y, classes=CLASSES)
    r = class_similarity(x, y, classes=CLASSES, missing='drop')
    assert r.classes == ('ST', 'LT', 'RT') and r.absent == ('CA',)
    assert r.counts['CA'] == 0 and r.similarity.shape == (3, 3)
    assert r.score == pytest.approx(3 * math.e / (math.e + 2))


def test_single_sample_class_needs_self_pairs():
    """One sample has no distinct pair: refused unless self pairs are included."""
    x = np.array([[1.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    y = np.array(['a', 'a', 'b'])
    with pytest.raises(ValueError, match=r"\['b'\] have 1 sample"):
        class_similarity(x, y)
    r = class_similarity(x, y, include_self_pairs=True)
    assert r.similarity[1, 1] == pytest.approx(1.0)


@pytest.mark.parametrize('x, y, message', [
    (np.zeros((4,)), ['a'] * 4, r'\(N, D\)'),
    (np.full((4, 2), np.nan), ['a'] * 4, 'non-finite'),
    (np.ones((4, 2)), ['a'] * 3, '4 feature rows but 3 labels'),
    (np.array([['x', 'y']] * 4), ['a'] * 4, 'numbers'),
])
def test_bad_input(x, y, message):
    """Wrong shapes, lengths and values fail with a clear message."""
    with pytest.raises(ValueError, match=message):
        class_similarity(x, np.asarray(y))


def test_bad_options():
    """Unknown missing-mode and duplicate classes are refused."""
    x, y = np.eye(2)[[0, 0, 1, 1]], np.array(['a', 'a', 'b', 'b'])
    with pytest.raises(ValueError, match='missing'):
        class_similarity(x, y, missing='ignore')
    with pytest.raises(ValueError, match='distinct'):
        class_similarity(x, y, classes=['a', 'a'])
