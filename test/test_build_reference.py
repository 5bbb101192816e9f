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
              # base trains fp32 whatever the fine-tunes use: its record says so
              f'STAGE_PRECISION=bf16 mark_done base $(date +%s) {product}\n'
              # exactly how ft_stage and dagger read the previous stage's product
              f'sed -n \'s/.*"product": "\\(.*\\)",/\\1/p\' {tmp_path}/done/stage1.json\n')
    out = subprocess.run(['bash', '-c', script], check=True, capture_output=True, text=True)
    done = json.loads((tmp_path / 'done' / 'stage1.json').read_text(encoding='utf-8'))
    assert done['product_sha256'] == done['from_sha256'] == hashlib.sha256(b'weights').hexdigest()
    assert (done['stage'], done['model'], done['seed'], done['precision']) == (
        'stage1', 'vitnet', 1, 'fp32')
    assert out.stdout.strip().splitlines()[-1] == str(product)
    base = json.loads((tmp_path / 'done' / 'base.json').read_text(encoding='utf-8'))
    assert base['precision'] == 'bf16' and base['from_sha256'] is None
    assert done['pass_left_within_m'] == 0


def test_a_work_folder_keeps_the_side_rule_it_was_recorded_with(tmp_path):
    """PASS_LEFT_WITHIN_M other than the folder's recordings': refused before anything runs."""
    (tmp_path / 'expert_side').write_text('0\n', encoding='utf-8')
    run = subprocess.run(['bash', str(SCRIPT), str(tmp_path), 'judge'], capture_output=True,
                         text=True, env={'PATH': '/usr/bin:/bin', 'PASS_LEFT_WITHIN_M': '0.25'})
    assert run.returncode == 2
    assert 'recorded with PASS_LEFT_WITHIN_M=0, not 0.25' in run.stderr
    assert (tmp_path / 'expert_side').read_text(encoding='utf-8') == '0\n'
    assert sorted(p.name for p in tmp_path.iterdir()) == ['expert_side']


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


def _function(text, name):
    """One function of the script, by name (a one-line one or up to its closing brace)."""
    start = text.index(f'\n{name}() {{') + 1
    line_end = text.index('\n', start)
    if text[start:line_end].rstrip().endswith('}'):
        return text[start:line_end + 1]
    return text[start:text.index('\n}\n', start) + 3]


STUB = '''#!/usr/bin/env bash
# monet-ros as the fine-tune needs it: build-dataset makes a manifest, study run a last.pt
echo "$*" >> "$STUB_LOG"
prev=
for a; do
    [ "$1" = build-dataset ] && [ "$prev" = --out ] && mkdir -p "$a" && touch "$a/manifest.json"
    case $a in runs_dir=*) runs=${a#runs_dir=} ;; models=*) model=${a#models=[} ;; esac
    prev=$a
done
if [ "$1" = study ]; then
    run="$runs/${model%]}-0/checkpoints"
    mkdir -p "$run" && echo weights > "$run/last.pt"
fi
'''


@pytest.mark.parametrize('call, status, wanted', [
    ('ft_stage stage3 stage2+dagger1 $W/ds3 1500 3 $W/bag_a', 0, 'from stage2'),
    ('ft_stage stage3 stage2+dagger9 $W/ds3 1500 3 $W/bag_a', 2, 'stage dagger9 is not done'),
    # How the script called it until 2026-12-24: the DAgger round's recording as the start.
    ('ft_stage stage3 dagger1 $W/ds3 1500 3 $W/bag_a', 2, 'not a checkpoint'),
    # A stage whose weights cannot be kept is not done (the next run keeps it then).
    ('KEEP_FAIL=1 ft_stage stage3 stage2+dagger1 $W/ds3 1500 3 $W/bag_a', 2,
     'stage3 could not be kept'),
])
def test_a_fine_tune_after_a_dagger_round_starts_from_the_stage_before(tmp_path, call, status,
                                                                       wanted):
    """stage3 trains on DAgger 1's recordings from stage 2's checkpoint: the round's product
    is its recording (a bag's metadata.yaml), which the rebuild's seed 0 once passed to its
    trainer as init_checkpoint (CheckpointError, the run stopped)."""
    out, calls, work, stage2_ckpt = _run_ft_stage(tmp_path, call)
    assert out.returncode == status, out.stderr
    if status == 0:
        assert f'train.init_checkpoint={stage2_ckpt} ' in calls, calls
        done = json.loads((work / 'done' / 'stage3.json').read_text(encoding='utf-8'))
        assert done['from_sha256'] == hashlib.sha256(b'stage 2').hexdigest()
        assert (f'python tools/keep_stage.py keep stage3 --keep {tmp_path}/kept --done '
                f'{work}/done --copy {work}/results/stage3/monet-0:stage3') in calls, calls
    elif 'KEEP_FAIL' in call:
        assert wanted in out.stderr, out.stderr
        assert not (work / 'done' / 'stage3.json').exists()
    else:
        assert wanted in out.stderr, out.stderr
        assert 'study run' not in calls, calls


@pytest.mark.parametrize('model, centre', [('monet', 2000), ('vitnet', 0)])
def test_a_fine_tune_centres_h_d_only_for_a_model_that_has_one(tmp_path, model, centre):
    """ViTNet has no h_d: its trainer refuses init_centre_latent, and ViTNet's stage 1 of the
    rebuild stopped there (2026-12-24) until the script asked for it for MoNet only."""
    out, calls, work, _ = _run_ft_stage(
        tmp_path, 'ft_stage stage3 stage2+dagger1 $W/ds3 1500 3 $W/bag_a', model)
    assert out.returncode == 0, out.stderr
    assert f'models=[{model}]' in calls, calls
    assert f'train.init_centre_latent={centre} ' in calls, calls
    assert (work / 'done' / 'stage3.json').exists()


def _run_ft_stage(tmp_path, call, model='monet'):
    """Run the script's ft_stage CALL for MODEL with monet-ros and python stubbed; returns the
    finished process, the stub's call log, the work folder and stage 2's checkpoint."""
    text = SCRIPT.read_text(encoding='utf-8')
    names = ('log', 'sha', 'done_file', 'is_done', 'mark_done', 'wants', 'keep', 'need',
             'dataset', 'ft_stage')
    source = tmp_path / 'functions.sh'
    source.write_text(''.join(_function(text, n) for n in names), encoding='utf-8')
    bin_dir = tmp_path / 'bin'
    bin_dir.mkdir()
    (bin_dir / 'monet-ros').write_text(STUB, encoding='utf-8')
    (bin_dir / 'monet-ros').chmod(0o755)
    # tools/keep_stage.py's call, recorded (test_a_kept_stage_survives_a_lost_work_folder runs it)
    (bin_dir / 'python').write_text('#!/bin/sh\necho "python $*" >> "$STUB_LOG"\n'
                                    '[ -z "$KEEP_FAIL" ]\n',
                                    encoding='utf-8')
    (bin_dir / 'python').chmod(0o755)
    work = tmp_path / 'w'
    (work / 'done').mkdir(parents=True)
    stage2_ckpt = work / 'stages' / 'stage2' / 'last.pt'
    stage2_ckpt.parent.mkdir(parents=True)
    stage2_ckpt.write_bytes(b'stage 2')
    bag = work / 'bags' / 'dagger_env1_boxes_s21' / 'metadata.yaml'
    bag.parent.mkdir(parents=True)
    bag.write_text('rosbag2_bagfile_information: {}\n', encoding='utf-8')
    log = tmp_path / 'calls.log'
    script = (f'set -eu; SEED=0; MODEL={model}; PRECISION=fp32; W={work}; WORK={work}; '
              f'BIN={bin_dir}; KEEP={tmp_path}/kept; STAGES=(all); export STUB_LOG={log}; '
              f'source {source}\n'
              f'mark_done stage2 $(date +%s) {stage2_ckpt}\n'
              f'mark_done dagger1 $(date +%s) {bag} {stage2_ckpt}\n'
              f'{call}\n')
    out = subprocess.run(['bash', '-c', script], capture_output=True, text=True)
    calls = log.read_text(encoding='utf-8') if log.exists() else ''
    return out, calls, work, stage2_ckpt


def _stage_done(done_dir, stage, product):
    """A done file as mark_done writes it, naming PRODUCT (a real checkpoint)."""
    done_dir.mkdir(parents=True, exist_ok=True)
    sha = hashlib.sha256(product.read_bytes()).hexdigest()
    (done_dir / f'{stage}.json').write_text(
        f'{{"stage": "{stage}", "model": "monet", "seed": 0, "precision": "fp32", '
        f'"wall_s": 5,\n "finished": "2026-12-24T16:00:00Z",\n "product": "{product}",\n '
        f'"product_sha256": "{sha}",\n "from_sha256": null}}\n', encoding='utf-8')
    return sha


def _checkpoint(path, step):
    """A small real checkpoint with optimizer state, as training leaves one."""
    import torch
    from monet_ros.model.checkpoint import make_checkpoint, save_checkpoint
    model = torch.nn.Linear(3, 2)
    opt = torch.optim.Adam(model.parameters())
    model(torch.ones(1, 3)).sum().backward()
    opt.step()
    return save_checkpoint(make_checkpoint(model=model, model_cfg={'variant': 'tiny'},
                                           optimizer=opt, step=step), path)


@pytest.mark.slow
def test_a_kept_stage_survives_a_lost_work_folder(tmp_path):
    """keep strips a stage into the committed folder; a new work folder's restore goes on
    after it, the product the kept weights (their source SHA checked), and drops what no later
    stage needs; weights that do not match their done file are refused."""
    import torch
    import importlib.util
    spec = importlib.util.spec_from_file_location('keep_stage', ROOT / 'tools' / 'keep_stage.py')
    ks = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(ks)
    work, kept = tmp_path / 'work', tmp_path / 'kept'
    results = work / 'results'
    results.mkdir(parents=True)
    (results / 'result.json').write_text('{"ok": 1}\n', encoding='utf-8')
    shas = {}
    for step, stage in ((10, 'base'), (20, 'stage1')):
        product = _checkpoint(work / f'{stage}_last.pt', step)
        shas[stage] = _stage_done(work / 'done', stage, product)
        ks.keep(stage, kept, work / 'done', [f'{results}:{stage}'])
    assert sorted(p.name for p in kept.iterdir()) == [
        'base', 'done_base.json', 'done_stage1.json', 'stage1', 'stage1.pt']  # base.pt dropped
    assert (kept / 'stage1' / 'result.json').read_text(encoding='utf-8') == '{"ok": 1}\n'
    weights = torch.load(kept / 'stage1.pt', weights_only=True)
    assert weights['optimizer'] is None and weights['step'] == 20
    assert weights['source_checkpoint_sha256'] == shas['stage1']
    # `ship` strips a restored stage's kept weights: the training checkpoint stays the source
    shipped = torch.load(ks.strip(kept / 'stage1.pt', tmp_path / 'ship.pt'), weights_only=True)
    assert shipped['source_checkpoint_sha256'] == shas['stage1']
    assert torch.equal(shipped['model']['weight'], weights['model']['weight'])

    # the machine is gone: a new work folder, nothing in it
    new_done = tmp_path / 'new' / 'done'
    got = ks.restore(['base', 'stage1', 'stage2'], kept, new_done)
    assert [s for s, _ in got] == ['base', 'stage1']
    assert sorted(p.name for p in new_done.iterdir()) == ['base.json', 'stage1.json']
    out = subprocess.run(['sed', '-n', 's/.*"product": "\\(.*\\)",/\\1/p',
                          str(new_done / 'stage1.json')], capture_output=True, text=True)
    assert out.stdout.strip() == str(kept.resolve() / 'stage1.pt')  # what stage 2 starts from
    done = json.loads((new_done / 'stage1.json').read_text(encoding='utf-8'))
    assert done['product_sha256'] == hashlib.sha256(
        (kept / 'stage1.pt').read_bytes()).hexdigest()
    assert done['trained_product'] == str(work / 'stage1_last.pt')
    assert ks.restore(['base', 'stage1', 'stage2'], kept, new_done) == []  # already done

    # kept weights from another checkpoint than the done file names: refused, nothing written
    ks.keep('stage1', tmp_path / 'bad', work / 'done')
    bad_done = tmp_path / 'bad' / 'done_stage1.json'
    bad_done.write_text(bad_done.read_text(encoding='utf-8').replace(
        shas['stage1'], '0' * 64), encoding='utf-8')
    with pytest.raises(ks.KeepError, match='refusing to go on'):
        ks.restore(['stage1'], tmp_path / 'bad', tmp_path / 'new2' / 'done')
    assert not (tmp_path / 'new2' / 'done' / 'stage1.json').exists()
    # a DAgger round's product, a recording, is not kept
    meta = work / 'metadata.yaml'
    meta.write_text('rosbag2_bagfile_information: {}\n', encoding='utf-8')
    _stage_done(work / 'done', 'dagger1', meta)
    with pytest.raises(ks.KeepError, match='not a checkpoint'):
        ks.keep('dagger1', kept, work / 'done')
