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
