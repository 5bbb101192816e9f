"""monet-ros promote: the per-task gate, its exits, installing, one short closed-loop run."""
import hashlib
import json

import pytest

from monet_ros import cli, reference
from monet_ros.study import promote


def _rows(**counts):
    """{task: {'success': k, 'total': n}} from task=(k, n) pairs."""
    return {task: {'success': k, 'total': n} for task, (k, n) in counts.items()}


def test_compare_refuses_a_loss_on_any_task_and_passes_a_tie():
    """Fewer successes on one task refuses, however much better the rest; a tie passes."""
    base = _rows(ST=(9, 10), SI=(5, 5), LT=(6, 7), RT=(6, 7), CA=(5, 6), all=(31, 35))
    tie = promote.compare(base, base)
    assert tie['promoted'] and not tie['losses']
    assert {row['verdict'] for row in tie['tasks'].values()} == {'same'}
    cand = _rows(ST=(10, 10), SI=(5, 5), LT=(7, 7), RT=(7, 7), CA=(4, 6), all=(33, 35))
    lost = promote.compare(base, cand)
    assert not lost['promoted'] and lost['losses'] == ['CA']
    assert lost['tasks']['all'] == {'baseline': 31, 'candidate': 33, 'total': 35,
                                    'verdict': 'better'}
    assert 'CA (4 < 5)' in promote.table(lost)
    # A task without scenarios (a --tasks subset) is no loss.
    subset = promote.compare(_rows(CA=(1, 1), all=(1, 1)), _rows(CA=(1, 1), all=(1, 1)))
    assert subset['promoted'] and subset['tasks']['ST']['verdict'] == 'none'
    with pytest.raises(ValueError, match='same ones'):
        promote.compare(_rows(CA=(1, 2)), _rows(CA=(1, 3)))


def test_per_task_counts_add_up_over_worlds_and_seeds():
    """The gate judges the sums over every (world, seed) run."""
    total = promote.sum_per_task([_rows(CA=(1, 2), all=(3, 4)), _rows(CA=(2, 2), all=(2, 4))])
    assert total == _rows(CA=(3, 4), all=(5, 8))


@pytest.mark.parametrize('name, content, why', [
    ('bad.pt', b'not a checkpoint\n', 'not a monet_ros checkpoint'),
    ('model.txt', b'x', 'not a .pt checkpoint'),
    ('missing.pt', None, 'no such file')])
def test_a_file_that_is_no_model_is_bad_input(tmp_path, capsys, name, content, why):
    """Exit 2 with one line naming the file; no report, nothing installed."""
    path = tmp_path / name
    if content is not None:
        path.write_bytes(content)
    code = cli.main(['promote', str(path), '--out', str(tmp_path / 'out'),
                     '--install', str(tmp_path / 'car')])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1
    assert why in err and name in err
    assert not (tmp_path / 'out' / promote.REPORT_FILE).exists()
    assert not (tmp_path / 'car').exists()


def test_worlds_must_be_held_out(tmp_path, capsys):
    """A training world is no gate."""
    code = cli.main(['promote', str(reference.CHECKPOINT), '--worlds', 'env1',
                     '--out', str(tmp_path)])
    assert code == 2 and 'heldout' in capsys.readouterr().err


def test_refused_candidate_exits_1_and_is_not_installed(tmp_path, capsys, monkeypatch):
    """The CLI over a refused verdict: the losing tasks named, exit 1, the report written."""
    verdict = promote.compare(_rows(CA=(5, 6), all=(30, 35)), _rows(CA=(4, 6), all=(30, 35)))
    report = {'verdict': 'refused', 'losses': verdict['losses'], 'per_task': verdict['tasks'],
              'candidate': {'path': 'c.pt', 'sha256': '1' * 64},
              'baseline': {'path': 'b.pt', 'sha256': '2' * 64},
              'worlds': ['heldout'], 'seeds': [0], 'installed': None}
    monkeypatch.setattr(promote, 'run_gate', lambda *a, **k: dict(report))
    code = cli.main(['promote', 'c.pt', '--out', str(tmp_path / 'out'),
                     '--install', str(tmp_path / 'car')])
    out = capsys.readouterr().out
    assert code == 1 and 'refused' in out and 'CA (4 < 5)' in out
    assert not (tmp_path / 'car').exists()
    written = json.loads((tmp_path / 'out' / promote.REPORT_FILE).read_text())
    assert written['verdict'] == 'refused' and written['losses'] == ['CA']


def test_install_copies_the_judged_bytes_and_updates_the_sums(tmp_path):
    """The copy has the judged hash and a SHA256SUMS line; a changed file installs nothing."""
    src = tmp_path / 'cand.pt'
    src.write_bytes(b'weights')
    sha = hashlib.sha256(b'weights').hexdigest()
    car = tmp_path / 'car'
    car.mkdir()
    (car / 'SHA256SUMS').write_text(f'{"0" * 64}  monet_ref.pt\n{"1" * 64}  decoder.json\n')
    target = promote.install(src, sha, car, 'monet_ref.pt')
    assert target.read_bytes() == b'weights'
    assert (car / 'SHA256SUMS').read_text().splitlines() == [
        f'{"1" * 64}  decoder.json', f'{sha}  monet_ref.pt']
    with pytest.raises(promote.PromoteError, match='changed since it was judged'):
        promote.install(src, '2' * 64, tmp_path / 'other')
    assert not list((tmp_path / 'other').iterdir())


@pytest.mark.slow
def test_shipped_model_against_itself_is_promoted(tmp_path, capsys):
    """One held-out CA scenario, the shipped model as both: a tie, promoted and installed."""
    out, car = tmp_path / 'out', tmp_path / 'car'
    args = ['promote', str(reference.CHECKPOINT), '--worlds', 'heldout', '--tasks', 'CA',
            '--limit', '1', '--threads', '1', '--baseline-cache', str(tmp_path / 'cache')]
    code = cli.main([*args, '--quiet', '--out', str(out), '--install', str(car)])
    assert code == 0, capsys.readouterr()
    report = json.loads((out / promote.REPORT_FILE).read_text())
    sha = reference.recorded_sums()['monet_ref.pt']
    assert report['verdict'] == 'promoted' and report['losses'] == []
    assert report['candidate']['sha256'] == report['baseline']['sha256'] == sha
    ca = report['per_task']['CA']
    assert ca['total'] == 1 and ca['baseline'] == ca['candidate']
    assert report['worlds'] == ['heldout'] and report['seeds'] == [0]
    assert report['versions']['monet_ros'] and len(report['runs']) == 1
    assert hashlib.sha256((car / 'monet_ref.pt').read_bytes()).hexdigest() == sha
    assert report['installed'] == str((car / 'monet_ref.pt').resolve())
    # The same gate again: the baseline's drive comes from the cache (only the candidate is
    # driven), with the same outcomes and verdict.
    assert report['baseline_cache']['misses'] == 1
    capsys.readouterr()
    assert cli.main([*args, '--out', str(tmp_path / 'again')]) == 0
    lines = capsys.readouterr().out.splitlines()
    driven = [ln.split()[2] for ln in lines if ln.startswith('  heldout')]
    assert driven == ['candidate'], lines
    assert any('1 of 1 (world, seed) runs from the cache' in ln for ln in lines)
    again = json.loads((tmp_path / 'again' / promote.REPORT_FILE).read_text())
    assert again['baseline_cache']['hits'] == 1 and again['per_task'] == report['per_task']
    for key in ('per_task', 'outcomes', 'scenarios'):
        assert again['runs'][0]['baseline'][key] == report['runs'][0]['baseline'][key]
    # With camera noise the baseline is driven again (another key), and the report says so.
    assert report['sensor'] == {'noise_std': 0.0, 'brightness_jitter': 0.0}
    capsys.readouterr()
    assert cli.main([*args, '--sensor-noise', '--out', str(tmp_path / 'noisy')]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [ln.split()[2] for ln in lines if ln.startswith('  heldout')] == [
        'baseline', 'candidate'], lines
    assert any('camera noise 2, brightness jitter 0.05' in ln for ln in lines), lines
    noisy = json.loads((tmp_path / 'noisy' / promote.REPORT_FILE).read_text())
    assert noisy['sensor'] == {'noise_std': 2.0, 'brightness_jitter': 0.05}
    assert noisy['baseline_cache']['misses'] == 1


def test_a_cached_row_is_read_back_by_its_key_only(tmp_path):
    """What is written is read back under its key; a corrupt file or another key is no hit."""
    row = {'per_task': {'CA': {'success': 1, 'total': 1}}, 'outcomes': {}, 'scenarios': []}
    assert promote._write_cached(tmp_path / 'c', 'k' * 64, {'world': 'heldout'}, row) is None
    assert promote._read_cached(tmp_path / 'c', 'k' * 64) == row
    assert promote._read_cached(tmp_path / 'c', 'j' * 64) is None
    (tmp_path / 'c' / f'baseline-{"k" * 64}.json').write_text('{not json')
    assert promote._read_cached(tmp_path / 'c', 'k' * 64) is None
    (tmp_path / 'c' / f'baseline-{"k" * 64}.json').write_text('{"key": "other", "row": {}}')
    assert promote._read_cached(tmp_path / 'c', 'k' * 64) is None
    # A cache that cannot be written is a warning, not a failed gate.
    (tmp_path / 'file').write_text('')
    assert 'not written' in promote._write_cached(tmp_path / 'file', 'k' * 64, {}, row)


def test_the_cache_key_changes_with_what_the_drives_depend_on(tmp_path):
    """Baseline, world, seed, tasks, limit, threads, code and camera noise each change the key."""
    base = dict(tasks=None, limit=0, threads=1, code='c' * 64)
    key = promote.baseline_cache_key('a' * 64, 'heldout', 0, **base)[0]
    assert key == promote.baseline_cache_key('a' * 64, 'heldout', 0, **base)[0]
    others = [promote.baseline_cache_key('b' * 64, 'heldout', 0, **base),
              promote.baseline_cache_key('a' * 64, 'heldout2', 0, **base),
              promote.baseline_cache_key('a' * 64, 'heldout', 1, **base),
              promote.baseline_cache_key('a' * 64, 'heldout', 0, **{**base, 'tasks': ['CA']}),
              promote.baseline_cache_key('a' * 64, 'heldout', 0, **{**base, 'limit': 2}),
              promote.baseline_cache_key('a' * 64, 'heldout', 0, **{**base, 'threads': 2}),
              promote.baseline_cache_key('a' * 64, 'heldout', 0, **{**base, 'code': 'd' * 64}),
              promote.baseline_cache_key('a' * 64, 'heldout', 0, **base,
                                         sensor={'noise_std': 2.0, 'brightness_jitter': 0.05})]
    assert len({k for k, _ in others} | {key}) == 9
    # The noiseless camera named or not is one key.
    assert key == promote.baseline_cache_key('a' * 64, 'heldout', 0, **base, sensor={
        'noise_std': 0.0, 'brightness_jitter': 0.0})[0]
    # The code digest follows a file's bytes and its name.
    (tmp_path / 'a.py').write_text('x = 1\n')
    one = promote.code_digest(tmp_path)
    (tmp_path / 'a.py').write_text('x = 2\n')
    two = promote.code_digest(tmp_path)
    (tmp_path / 'a.py').rename(tmp_path / 'b.py')
    assert len({one, two, promote.code_digest(tmp_path)}) == 3
