"""tools/build_reference.sh: a stage's done file is JSON that the next stage reads back."""
import hashlib
import json
import pathlib
import subprocess

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
SCRIPT = ROOT / 'tools' / 'build_reference.sh'


def _functions():
    """The script's helper functions, from log() to the end of mark_done()."""
    text = SCRIPT.read_text(encoding='utf-8')
    start = text.index('\nlog() {') + 1
    end = text.index('\n}\n', text.index('\nmark_done() {')) + 3
    return text[start:end]


def test_the_script_parses():
    """bash -n: no syntax error anywhere in the script."""
    subprocess.run(['bash', '-n', str(SCRIPT)], check=True)


def test_a_done_file_is_json_and_names_its_product(tmp_path):
    """mark_done writes JSON with the SHAs; the stage after reads the product path back."""
    (tmp_path / 'done').mkdir()
    product = tmp_path / 'last.pt'
    product.write_bytes(b'weights')
    source = tmp_path / 'functions.sh'
    source.write_text(_functions(), encoding='utf-8')
    script = (f'SEED=1; MODEL=vitnet; PRECISION=fp32; W={tmp_path}; source {source}\n'
              f'mark_done stage1 $(( $(date +%s) - 3 )) {product} {product}\n'
              # exactly how ft_stage and dagger read the previous stage's product
              f'sed -n \'s/.*"product": "\\(.*\\)",/\\1/p\' {tmp_path}/done/stage1.json\n')
    out = subprocess.run(['bash', '-c', script], check=True, capture_output=True, text=True)
    done = json.loads((tmp_path / 'done' / 'stage1.json').read_text(encoding='utf-8'))
    assert done['product_sha256'] == done['from_sha256'] == hashlib.sha256(b'weights').hexdigest()
    assert (done['stage'], done['model'], done['seed'], done['precision']) == (
        'stage1', 'vitnet', 1, 'fp32')
    assert out.stdout.strip().splitlines()[-1] == str(product)


def _resume_functions():
    """trained_to() and resume_from(), as the script defines them."""
    text = SCRIPT.read_text(encoding='utf-8')
    start = text.index('\ntrained_to() {') + 1
    end = text.index('\n}\n', text.index('\nresume_from() {')) + 3
    return text[start:end]


@pytest.mark.slow
def test_an_interrupted_run_resumes_and_is_not_taken_for_finished(tmp_path):
    """A last.pt short of the stage's steps is resumed from, never marked done."""
    import torch
    ckpt = tmp_path / 'last.pt'
    torch.save({'step': 250}, ckpt)
    source = tmp_path / 'functions.sh'
    source.write_text(_resume_functions(), encoding='utf-8')

    def run(line):
        script = f'BIN={ROOT}/.venv/bin; source {source}\n{line}\n'
        return subprocess.run(['bash', '-c', script], capture_output=True, text=True)

    assert run(f'trained_to {ckpt} 2000').returncode == 1
    assert run(f'trained_to {ckpt} 250').returncode == 0
    assert run(f'trained_to {tmp_path}/none.pt 1').returncode == 1
    assert run(f'resume_from {ckpt}').stdout.strip() == f'--resume {ckpt}'
    assert run(f'resume_from {tmp_path}/none.pt').stdout.strip() == ''


def _install_case(tmp_path, verdict, force=False, tamper=False):
    """A work folder whose `ship` and `judge` are done; run the `install` stage alone."""
    work, ref = tmp_path / 'work', tmp_path / 'ref'
    cand = work / 'seed0' / 'reference'
    cand.mkdir(parents=True)
    ref.mkdir()
    for name in ('monet_ref.pt', 'monet_ref.onnx', 'monet_ref.int8.onnx', 'decoder.json',
                 'metrics.csv', 'train_config.yaml'):
        (cand / name).write_text(f'{name} of the candidate\n', encoding='utf-8')
    subprocess.run('sha256sum monet_ref.pt monet_ref.onnx monet_ref.int8.onnx decoder.json '
                   '> SHA256SUMS', shell=True, cwd=cand, check=True)
    if tamper:
        (cand / 'decoder.json').write_text('changed after the judge\n', encoding='utf-8')
    (work / 'seed0' / 'done').mkdir()
    for stage in ('ship', 'judge'):
        (work / 'seed0' / 'done' / f'{stage}.json').write_text('{}\n', encoding='utf-8')
    (work / 'seed0' / 'judge').mkdir()
    (work / 'seed0' / 'judge' / 'promote.json').write_text(
        json.dumps({'verdict': verdict}), encoding='utf-8')
    env = {'PATH': '/usr/bin:/bin', 'REFERENCE_DIR': str(ref), 'FORCE': '1' if force else '0'}
    proc = subprocess.run(['bash', str(SCRIPT), str(work), 'install'], env=env,
                          capture_output=True, text=True)
    return proc, ref


def test_install_copies_a_promoted_candidate_and_nothing_else(tmp_path):
    """`install` copies the judged files with their SHA256SUMS; no other stage runs."""
    proc, ref = _install_case(tmp_path, 'promoted')
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in ref.iterdir()) == sorted([
        'monet_ref.pt', 'monet_ref.onnx', 'monet_ref.int8.onnx', 'decoder.json', 'metrics.csv',
        'train_config.yaml', 'SHA256SUMS'])
    assert (ref / 'decoder.json').read_text(encoding='utf-8') == 'decoder.json of the candidate\n'
    subprocess.run(['sha256sum', '-c', '--quiet', 'SHA256SUMS'], cwd=ref, check=True)


@pytest.mark.parametrize('case', ['refused', 'tampered'])
def test_install_refuses_a_refused_or_changed_candidate(tmp_path, case):
    """A refusal by the judge (without FORCE=1), or a file changed since, installs nothing."""
    proc, ref = _install_case(tmp_path, 'refused' if case == 'refused' else 'promoted',
                              tamper=case == 'tampered')
    assert proc.returncode != 0
    assert list(ref.iterdir()) == []
    if case == 'refused':
        assert 'the judge refused' in proc.stderr and 'FORCE=1' in proc.stderr
        forced, ref = _install_case(tmp_path / 'forced', 'refused', force=True)
        assert forced.returncode == 0, forced.stderr
        assert (ref / 'SHA256SUMS').exists()
