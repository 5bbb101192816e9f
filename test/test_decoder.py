"""Decoder: fit on separable clusters, Platt known answer, JSON round trip, refusals, the CLI."""
import hashlib
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from monet_ros import cli
from monet_ros.interpret import decoder as dec

CLASSES = ('ST', 'LT', 'RT', 'CA')
SHA = hashlib.sha256(b'checkpoint').hexdigest()
GRID = (0.01, 0.1, 1.0)  # small grid: each test fit stays well under a second


def clusters(n_per_class, *, labels=CLASSES, dim=8, spread=1.0, seed=0):
    """Gaussian clusters around well-separated random centres, one per label."""
    rng = np.random.default_rng(seed)
    centres = np.random.default_rng(123).normal(size=(len(labels), dim)) * 4.0
    x = np.concatenate([c + spread * rng.normal(size=(n_per_class, dim)) for c in centres])
    return x, np.repeat(np.asarray(labels), n_per_class)


@pytest.fixture(scope='module')
def fitted():
    """One decoder fitted on 4 separable clusters (shared by the read-only tests)."""
    x, y = clusters(40)
    return dec.fit_decoder(x, y, checkpoint_sha256=SHA, checkpoint_name='model.pt', c_grid=GRID)


@pytest.mark.slow
def test_separable_clusters_are_decoded(fitted):
    """On fresh samples: probabilities in [0, 1], rows sum to 1, right class on top > 95%."""
    x, y = clusters(50, seed=7)
    p = fitted.predict_proba(x)
    assert p.shape == (200, 4)
    assert np.all((p >= 0) & (p <= 1))
    np.testing.assert_allclose(p.sum(axis=1), 1.0, atol=1e-12)
    assert np.mean(np.array(fitted.label(p)) == y) > 0.95
    assert fitted.classes == CLASSES and fitted.feature == 'latent_decision'
    assert fitted.training['counts'] == {c: 40 for c in CLASSES}
    assert fitted.cv['best_accuracy'] > 0.95


def test_single_vector_matches_batch_row(fitted):
    """A (D,) vector gives (K,) probabilities equal to its row in a batch, and one label."""
    x, _ = clusters(3, seed=8)
    p1 = fitted.predict_proba(x[5])
    assert p1.shape == (4,)
    np.testing.assert_allclose(p1, fitted.predict_proba(x)[5], rtol=1e-12)
    assert fitted.label(p1) in CLASSES
    assert fitted.predict(x[5]) == fitted.label(p1)


def test_probability_is_normalised_platt_sigmoids(fitted):
    """The documented rule: per-class sigmoids 1 / (1 + exp(a f + b)) divided by their sum."""
    x, _ = clusters(5, seed=9)
    f = fitted.decision_function(x)
    sig = 1.0 / (1.0 + np.exp(fitted.platt_a * f + fitted.platt_b))
    np.testing.assert_allclose(fitted.class_sigmoids(x), sig, rtol=1e-10)
    np.testing.assert_allclose(fitted.predict_proba(x), sig / sig.sum(axis=1, keepdims=True),
                               rtol=1e-10)
    # Far from every margin the log-space normalisation still returns a finite vector.
    p = fitted.predict_proba(np.full(8, 1e6))
    assert np.all(np.isfinite(p)) and p.sum() == pytest.approx(1.0)


def test_platt_recovers_a_known_sigmoid():
    """Labels drawn from P(y=1|f) = 1 / (1 + exp(-2 f + 0.5)) give back a = -2, b = 0.5."""
    rng = np.random.default_rng(4)
    f = rng.uniform(-3, 3, 20000)
    y = rng.random(20000) < 1.0 / (1.0 + np.exp(-2.0 * f + 0.5))
    a, b = dec._platt_fit(f, y)
    assert a == pytest.approx(-2.0, abs=0.1)
    assert b == pytest.approx(0.5, abs=0.1)


def test_entropy_known_values(fitted):
    """Uniform -> ln K (nats), one-hot -> 0, rows of a batch independently; bad input refused."""
    for k in (2, 4, 5):
        assert dec.entropy(np.full(k, 1.0 / k)) == pytest.approx(math.log(k))
    assert fitted.max_entropy == pytest.approx(math.log(4))
    assert fitted.entropy(np.eye(4)[2]) == 0.0
    np.testing.assert_allclose(dec.entropy([[0.5, 0.5], [1.0, 0.0]]), [math.log(2), 0.0])
    with pytest.raises(ValueError, match='sum to 1'):
        dec.entropy([0.5, 0.6])
    with pytest.raises(ValueError, match='non-negative'):
        dec.entropy([1.5, -0.5])


def test_json_round_trip_is_identical(fitted, tmp_path):
    """Save then load: the same probabilities bit for bit, and every field on disk."""
    path = tmp_path / 'decoder.json'
    fitted.save(path)
    data = json.loads(path.read_text())
    assert data['format'] == dec.FORMAT_NAME and data['version'] == dec.FORMAT_VERSION
    assert data['classes'] == list(CLASSES) and data['feature_dim'] == 8
    assert data['checkpoint'] == {'sha256': SHA, 'name': 'model.pt'}
    assert data['cv']['c_grid'] == list(GRID) and data['svm']['C'] in GRID
    loaded = dec.load_decoder(path, expected_checkpoint_sha256=SHA)
    x, _ = clusters(20, seed=11)
    np.testing.assert_array_equal(loaded.predict_proba(x), fitted.predict_proba(x))
    assert loaded.classes == fitted.classes and loaded.C == fitted.C
    assert loaded.training == json.loads(json.dumps(fitted.training))
    # Upper-case hashes are the same hash.
    dec.load_decoder(path, expected_checkpoint_sha256=SHA.upper())


def test_other_checkpoint_is_refused(fitted, tmp_path):
    """A decoder fitted on checkpoint X is refused for checkpoint Y; the message names both."""
    path = tmp_path / 'decoder.json'
    fitted.save(path)
    other = hashlib.sha256(b'another checkpoint').hexdigest()
    with pytest.raises(dec.CheckpointMismatchError) as info:
        dec.load_decoder(path, expected_checkpoint_sha256=other)
    message = str(info.value)
    assert SHA in message and other in message and str(path) in message
    assert 'model.pt' in message and '\n' not in message


def _corrupt(data, edit):
    data = json.loads(json.dumps(data))
    edit(data)
    return json.dumps(data)


MALFORMED = {
    'wrong format': (lambda d: d.update(format='something.else'), 'not a monet_ros.decoder'),
    'future version': (lambda d: d.update(version=2), 'unsupported version 2'),
    'missing field': (lambda d: d.pop('platt'), r"missing field\(s\) \['platt'\]"),
    'unknown field': (lambda d: d.update(extra=1), r"unknown field\(s\) \['extra'\]"),
    'coef shape': (lambda d: d['svm'].update(coef=d['svm']['coef'][:3]),
                   r'svm.coef: expected shape \(4, 8\)'),
    'ragged coef': (lambda d: d['svm']['coef'][0].pop(), 'svm.coef: ragged'),
    'string in mean': (lambda d: d['scaler']['mean'].__setitem__(0, 'x'),
                       'scaler.mean: expected an array of numbers'),
    'zero scale': (lambda d: d['scaler']['scale'].__setitem__(0, 0.0), 'scale must be > 0'),
    'bool dim': (lambda d: d.update(feature_dim=True), 'feature_dim: expected a positive'),
    'short hash': (lambda d: d['checkpoint'].update(sha256='abc'), 'sha256 must be 64'),
    'duplicate classes': (lambda d: d.update(classes=['ST', 'ST', 'RT', 'CA']),
                          'names must be unique'),
    'C not positive': (lambda d: d['svm'].update(C=-1.0), 'svm.C: expected a positive'),
    'C not in grid': (lambda d: d['svm'].update(C=123.0), 'not in cv.c_grid'),
    'count mismatch': (lambda d: d['training']['counts'].update(ST=1),
                       'sum 121 != training.n_samples 160'),
    'platt length': (lambda d: d['platt']['a'].pop(), r'platt.a: expected shape \(4,\)'),
    'svm kind': (lambda d: d['svm'].update(loss='hinge'), 'squared_hinge one-vs-rest'),
}


@pytest.mark.parametrize('case', sorted(MALFORMED))
def test_malformed_fields_are_refused(fitted, tmp_path, case):
    """Every field is checked: one DecoderError line naming the file and the field."""
    edit, reason = MALFORMED[case]
    path = tmp_path / 'decoder.json'
    path.write_text(_corrupt(fitted.to_dict(), edit))
    with pytest.raises(dec.DecoderError, match=reason) as info:
        dec.load_decoder(path)
    message = str(info.value)
    assert message.startswith(f'{path}: malformed decoder file') and '\n' not in message


def test_nan_in_file_is_refused(fitted, tmp_path):
    """Python's json reads NaN; the loader still refuses it."""
    path = tmp_path / 'decoder.json'
    path.write_text(json.dumps(fitted.to_dict()).replace(
        str(fitted.to_dict()['platt']['b'][0]), 'NaN', 1))
    with pytest.raises(dec.DecoderError, match='non-finite'):
        dec.load_decoder(path)


@pytest.mark.parametrize('content, message', [
    (None, 'decoder file not found'),
    ('dir', 'cannot read decoder file'),
    (b'\x80\x81\xff binary', 'not UTF-8'),
    ('{"format": ', 'not valid JSON'),
    ('[1, 2, 3]', 'top level'),
])
def test_unreadable_files_fail_with_one_line(tmp_path, content, message):
    """Missing, directory, binary, truncated JSON, wrong top level: one line naming the file."""
    path = tmp_path / 'decoder.json'
    if content == 'dir':
        path.mkdir()
    elif isinstance(content, bytes):
        path.write_bytes(content)
    elif content is not None:
        path.write_text(content)
    with pytest.raises(dec.DecoderError, match=message) as info:
        dec.load_decoder(path)
    assert str(info.value).startswith(str(path)) and '\n' not in str(info.value)


def test_bad_features_at_prediction(fitted):
    """Wrong width and non-finite values are refused with the feature's name."""
    with pytest.raises(ValueError, match=r'latent_decision must be \(8,\)'):
        fitted.predict_proba(np.zeros(5))
    with pytest.raises(ValueError, match='non-finite'):
        fitted.predict_proba(np.full(8, np.nan))


@pytest.mark.slow
def test_merge_and_regroup_refit_the_decoder_only():
    """SI merges into ST by default; other groupings are refits on the same features."""
    x, y = clusters(12, labels=('ST', 'SI', 'LT', 'RT', 'CA'), dim=6)
    d = dec.fit_decoder(x, y, checkpoint_sha256=SHA, c_grid=GRID)
    assert d.classes == CLASSES
    assert d.training['counts']['ST'] == 24 and d.training['merged_counts'] == {'SI': 12}
    assert d.training['merge'] == {'SI': 'ST'}
    with pytest.raises(dec.DecoderError, match=r"labels \['SI'\] are not among"):
        dec.fit_decoder(x, y, checkpoint_sha256=SHA, merge={}, c_grid=GRID)
    five = dec.fit_decoder(x, y, checkpoint_sha256=SHA, classes=('ST', 'SI', 'LT', 'RT', 'CA'),
                           c_grid=GRID)
    assert five.num_classes == 5 and five.training['merge'] == {}
    three = dec.fit_decoder(x, y, checkpoint_sha256=SHA, classes=('LT', 'RT', 'CA'),
                            drop_unknown=True, c_grid=GRID)
    assert three.training['dropped'] == {'SI': 12, 'ST': 12}
    assert three.training['n_samples'] == 36
    with pytest.raises(dec.DecoderError, match='XX is not one of the classes'):
        dec.fit_decoder(x, y, checkpoint_sha256=SHA, merge={'SI': 'XX'})


def test_two_classes_and_cross_validation_bookkeeping():
    """K = 2 still stores one row per class; C is the best CV score, ties to the smaller C."""
    x, y = clusters(3, labels=('LT', 'RT'), dim=4)
    d = dec.fit_decoder(x, y, checkpoint_sha256=SHA, classes=('LT', 'RT'), c_grid=GRID)
    assert d.coef.shape == (2, 4)
    assert d.cv['n_folds'] == 3  # 5 folds asked, 3 samples per class
    assert d.predict(x) == list(y)
    means = d.cv['mean_accuracy']
    assert d.C == GRID[int(np.argmax(means))]  # argmax returns the first (smallest C) of ties
    with pytest.raises(dec.DecoderError, match='at least 2 samples'):
        dec.fit_decoder(x[:4], y[:4], checkpoint_sha256=SHA, classes=('LT', 'RT'))


@pytest.mark.slow
def test_loading_needs_neither_torch_nor_sklearn(fitted, tmp_path):
    """The interpreter loads and runs a decoder with numpy alone."""
    path = tmp_path / 'decoder.json'
    fitted.save(path)
    code = ('import sys; sys.modules["torch"] = None; sys.modules["sklearn"] = None\n'
            'from monet_ros.interpret.decoder import load_decoder\n'
            f'd = load_decoder({str(path)!r})\n'
            'p = d.predict_proba([0.0] * 8)\n'
            'print(d.label(p), round(float(p.sum()), 6))\n')
    proc = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          timeout=30)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split()[0] in CLASSES and proc.stdout.split()[1] == '1.0'


def test_cli_end_to_end(tmp_path, capsys):
    """fit-decoder on an .npz with integer labels + task_names writes a loadable decoder."""
    x, y = clusters(10, labels=('ST', 'SI', 'LT', 'RT', 'CA'), dim=6)
    names = np.array(['ST', 'SI', 'LT', 'RT', 'CA'])
    codes = np.array([list(names).index(s) for s in y])
    features = tmp_path / 'features.npz'
    np.savez(features, latent_decision=x, task=codes, task_names=names)
    ckpt = tmp_path / 'model.pt'
    ckpt.write_bytes(b'not really a checkpoint, only hashed')
    out = tmp_path / 'decoder.json'
    rc = cli.main(['fit-decoder', '--features', str(features), '--checkpoint', str(ckpt),
                   '--out', str(out), '--merge', 'SI=ST', '--c-grid', '0.1,1', '--seed', '3'])
    printed = capsys.readouterr().out
    assert rc == 0
    assert 'CV accuracy' in printed and 'ST=20' in printed and 'merged SI -> ST: 10' in printed
    d = dec.load_decoder(out, expected_checkpoint_sha256=hashlib.sha256(
        ckpt.read_bytes()).hexdigest())
    assert d.classes == CLASSES and d.checkpoint_name == 'model.pt' and d.cv['seed'] == 3
    assert np.mean(np.array(d.predict(x)) == dec.merge_labels(y, {'SI': 'ST'})) > 0.95
    # String labels work too, and --classes / --feature pick another grouping and key.
    np.savez(features, z_p=x, task=y)
    rc = cli.main(['fit-decoder', '--features', str(features), '--checkpoint', str(ckpt),
                   '--out', str(out), '--feature', 'z_p', '--classes', 'LT,RT,CA',
                   '--drop-unknown', '--c-grid', '1'])
    assert rc == 0 and dec.load_decoder(out).classes == ('LT', 'RT', 'CA')
    assert dec.load_decoder(out).feature == 'z_p'


@pytest.mark.parametrize('problem, message', [
    ('no feature', "no array 'latent_decision'"),
    ('no checkpoint', 'cannot read checkpoint'),
    ('bad merge', 'expected SRC=DST'),
    ('int labels without names', 'need a task_names array'),
    ('not an npz', 'not a readable .npz'),
])
def test_cli_errors_are_one_clear_line(tmp_path, capsys, problem, message):
    """Bad inputs exit 1 with one line naming the problem, and write nothing."""
    x, y = clusters(4, dim=3)
    features = tmp_path / 'features.npz'
    ckpt = tmp_path / 'model.pt'
    ckpt.write_bytes(b'weights')
    args = ['fit-decoder', '--features', str(features), '--checkpoint', str(ckpt),
            '--out', str(tmp_path / 'decoder.json')]
    if problem == 'no feature':
        np.savez(features, z_p=x, task=y)
    elif problem == 'no checkpoint':
        np.savez(features, latent_decision=x, task=y)
        ckpt.unlink()
    elif problem == 'bad merge':
        np.savez(features, latent_decision=x, task=y)
        args += ['--merge', 'SI']
    elif problem == 'int labels without names':
        np.savez(features, latent_decision=x, task=np.zeros(len(y), dtype=int))
    else:
        features.write_text('plain text')
    assert cli.main(args) == 1
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1
    assert not (tmp_path / 'decoder.json').exists()
