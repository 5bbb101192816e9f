"""tools/build_reference.sh: a stage's done file is JSON that the next stage reads back."""
import hashlib
import json
import pathlib
import subprocess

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
