"""Backend auto for a folder of exports: the faster agreeing export wins, cached per machine.

The timings are stand-ins (a timer injected in place of ``backend_choice.measure``), so no test
depends on which file is really faster here; the shipped-folder and node tests only check that
the record is complete and names a shipped file.
"""
import json
import shutil

import numpy as np
import pytest
import torch

from monet_ros import reference
from monet_ros.hashing import file_sha256
from monet_ros.model import backend_choice
from monet_ros.model.checkpoint import make_checkpoint, save_checkpoint
from monet_ros.model.config import ModelConfig
from monet_ros.model.inference import Policy, PolicyError
from monet_ros.model.network import build_model
from monet_ros.model.quantize import MAX_ACTION_ERROR, quantize_onnx, set_metadata
from monet_ros.training.export_onnx import export_onnx

TINY = dict(cnn_channels=8, planning_token_dim=8, attn_dim=8, control_pre_hidden=(32, 32))
CANDIDATE_FIELDS = {'file', 'kind', 'backend', 'sha256', 'p50_ms', 'p99_ms', 'action_error',
                    'kept', 'reason'}
RECORD_FIELDS = {'chosen', 'kind', 'backend', 'candidates', 'cpu', 'isa', 'versions', 'threads',
                 'tolerance', 'inputs', 'calls', 'warmup', 'measured_at', 'loadavg', 'key',
                 'checkpoint_sha256', 'cache'}


@pytest.fixture(scope='module')
def model_files(tmp_path_factory):
    """A tiny MoNet: its checkpoint, fp32 export, int8 export and a tampered 'int8' copy."""
    torch.manual_seed(0)
    cfg = ModelConfig(**TINY)
    model = build_model(cfg).eval()
    root = tmp_path_factory.mktemp('backend_choice')
    ckpt = save_checkpoint(make_checkpoint(model=model, model_cfg=cfg), root / 'm.pt')
    meta = {'checkpoint_sha256': file_sha256(ckpt)}
    export_onnx(model, root / 'm.onnx', metadata=meta)
    fp32 = Policy.load(root / 'm.onnx', num_threads=1)
    feeds = [dict(zip(('image', 'topology_map'), fp32.prepare(frame, tmap)))
             for frame, tmap in backend_choice.probe_frames()]
    quantize_onnx(root / 'm.onnx', root / 'm.int8.onnx', feeds)
    # Same checkpoint record, other weights: control's last bias moved, so the actions move.
    with torch.no_grad():
        last = [m for m in model.control.modules() if isinstance(m, torch.nn.Linear)][-1]
        last.bias.add_(1.5)
    export_onnx(model, root / 'tampered.onnx', metadata=meta)
    set_metadata(root / 'tampered.onnx', quantization={'target': 'cpu'})
    export_onnx(model, root / 'other.onnx', metadata={'checkpoint_sha256': 'ab' * 32})
    return root


def folder_of(root, dst, *names):
    """Copy the named files of ``root`` into a new folder ``dst``; return it."""
    dst.mkdir()
    for name in names:
        shutil.copy(root / name, dst / name)
    return dst


class StubTimer:
    """A timer standing in for ``measure``: fixed ms per file, counting how often it ran."""

    def __init__(self, ms):
        self.ms = ms
        self.runs = 0

    def __call__(self, runs):
        self.runs += 1
        for fn in runs.values():
            fn(0)    # the candidate really runs, so a broken one would show
        return {name: np.full(20, self.ms[name]) for name in runs}


def test_the_faster_agreeing_export_is_chosen(model_files, tmp_path):
    """Whichever of fp32 and int8 the timer says is faster by p50 is chosen; both are listed."""
    folder = folder_of(model_files, tmp_path / 'f', 'm.onnx', 'm.int8.onnx', 'm.pt')
    for fast, slow in (('m.int8.onnx', 'm.onnx'), ('m.onnx', 'm.int8.onnx')):
        record = backend_choice.choose(folder, use_cache=False,
                                       timer=StubTimer({fast: 2.0, slow: 3.0}))
        assert record['chosen'] == fast and record['backend'] == 'onnx'
        assert RECORD_FIELDS <= set(record)
        by_file = {c['file']: c for c in record['candidates']}
        assert list(by_file) == ['m.onnx', 'm.int8.onnx']    # fp32 first, the .pt is no export
        assert [by_file[n]['kind'] for n in by_file] == ['fp32 ONNX', 'int8 ONNX']
        for c in by_file.values():
            assert set(c) == CANDIDATE_FIELDS and c['kept']
            assert c['sha256'] == file_sha256(folder / c['file'])
        assert by_file[fast]['p50_ms'] == 2.0 and by_file[slow]['p50_ms'] == 3.0
        assert by_file['m.onnx']['action_error'] == 0.0
        assert 0.0 < by_file['m.int8.onnx']['action_error'] <= MAX_ACTION_ERROR
        text = backend_choice.describe(record)
        assert f'{fast} 2.00 ms p50' in text and f'{slow} 3.00 ms p50' in text
    tie = backend_choice.choose(folder, use_cache=False,
                                timer=StubTimer({'m.onnx': 2.0, 'm.int8.onnx': 2.0}))
    assert tie['chosen'] == 'm.onnx'


def test_an_export_that_disagrees_with_fp32_is_refused(model_files, tmp_path):
    """A tampered 'int8' file is refused though it times fastest; a loose tolerance keeps it."""
    folder = folder_of(model_files, tmp_path / 'f', 'm.onnx', 'tampered.onnx')
    timer = StubTimer({'m.onnx': 5.0, 'tampered.onnx': 1.0})
    record = backend_choice.choose(folder, use_cache=False, timer=timer)
    assert record['chosen'] == 'm.onnx'
    tampered = next(c for c in record['candidates'] if c['file'] == 'tampered.onnx')
    assert not tampered['kept'] and tampered['action_error'] > MAX_ACTION_ERROR
    assert 'differ from fp32' in tampered['reason'] and tampered['p50_ms'] is None
    assert 'refused: steering or throttle differ' in backend_choice.describe(record)
    loose = backend_choice.choose(folder, use_cache=False, timer=timer, tolerance=10.0)
    assert loose['chosen'] == 'tampered.onnx'


def test_exports_of_different_checkpoints_are_refused_in_one_line(model_files, tmp_path):
    """An export recording another checkpoint stops the choice with one line naming both."""
    folder = folder_of(model_files, tmp_path / 'f', 'm.onnx', 'other.onnx')
    with pytest.raises(PolicyError, match='not of one checkpoint') as info:
        backend_choice.choose(folder, use_cache=False, timer=StubTimer({}))
    assert '\n' not in str(info.value) and 'other.onnx records abab' in str(info.value)
    with pytest.raises(PolicyError, match='no .onnx export'):
        backend_choice.choose(folder_of(model_files, tmp_path / 'g', 'm.pt'), use_cache=False)


def test_the_choice_is_cached_and_measured_again_on_a_key_change(
        model_files, tmp_path, monkeypatch):
    """Same machine, files and threads: cached; another thread count, CPU or file: measured."""
    folder = folder_of(model_files, tmp_path / 'f', 'm.onnx', 'm.int8.onnx')
    cache = tmp_path / 'cache'
    timer = StubTimer({'m.onnx': 3.0, 'm.int8.onnx': 2.0})

    def choose(**kw):
        return backend_choice.choose(folder, cache_dir=cache, timer=timer, **kw)

    first = choose()
    assert first['cache']['status'] == 'measured' and timer.runs == 1
    stored = json.loads((cache / backend_choice.CACHE_FILE).read_text())
    assert list(stored['choices']) == [first['key']]
    again = choose()
    assert again['cache']['status'] == 'cached' and timer.runs == 1
    assert again['chosen'] == first['chosen'] and again['key'] == first['key']
    assert choose(num_threads=2)['cache']['status'] == 'measured' and timer.runs == 2
    assert choose(refresh=True)['cache']['status'] == 'measured again' and timer.runs == 3
    monkeypatch.setattr(backend_choice, 'cpu_model', lambda: 'another CPU')
    assert choose()['cpu'] == 'another CPU' and timer.runs == 4
    monkeypatch.undo()
    assert choose()['cache']['status'] == 'cached' and timer.runs == 4
    shutil.copy(model_files / 'tampered.onnx', folder / 'm.int8.onnx')   # another file
    changed = choose()
    assert changed['cache']['status'] == 'measured' and timer.runs == 5
    assert changed['chosen'] == 'm.onnx'


def test_a_corrupt_cache_is_measured_again_with_a_warning(model_files, tmp_path, caplog):
    """Garbage, or JSON of another shape, in the cache file: a warning and a new measurement."""
    folder = folder_of(model_files, tmp_path / 'f', 'm.onnx', 'm.int8.onnx')
    cache = tmp_path / 'cache'
    cache.mkdir()
    timer = StubTimer({'m.onnx': 3.0, 'm.int8.onnx': 2.0})
    for garbage in ('{"format": 1, "choi', '[1, 2]', '{"format": 1, "choices": 7}'):
        (cache / backend_choice.CACHE_FILE).write_text(garbage)
        caplog.clear()
        record = backend_choice.choose(folder, cache_dir=cache, timer=timer)
        assert record['cache']['status'] == 'measured again: the cache file was corrupt'
        assert record['chosen'] == 'm.int8.onnx'
        assert any('measuring again' in r.getMessage() for r in caplog.records)
        stored = json.loads((cache / backend_choice.CACHE_FILE).read_text())
        assert record['key'] in stored['choices']
    assert backend_choice.choose(folder, cache_dir=cache, timer=timer)['cache']['status'] == \
        'cached'


def test_an_explicit_backend_or_file_wins_over_the_choice(model_files, tmp_path, monkeypatch):
    """Policy.load: a file, a folder with a backend or a SHA-256, and a folder with auto."""
    folder = folder_of(model_files, tmp_path / 'f', 'm.onnx', 'm.int8.onnx', 'm.pt')
    monkeypatch.setenv('XDG_CACHE_HOME', str(tmp_path / 'xdg'))
    timer = StubTimer({'m.onnx': 3.0, 'm.int8.onnx': 2.0})
    monkeypatch.setattr(backend_choice, 'measure', timer)
    auto = Policy.load(folder, num_threads=1)
    assert auto.path == folder / 'm.int8.onnx' and auto.choice['chosen'] == 'm.int8.onnx'
    assert auto.quantization is not None and timer.runs == 1
    assert (tmp_path / 'xdg' / 'monet_ros' / backend_choice.CACHE_FILE).is_file()
    explicit = {
        'onnx': Policy.load(folder, backend='onnx', num_threads=1),
        'torch': Policy.load(folder, backend='torch', num_threads=1),
        'sha': Policy.load(folder, expected_sha256=file_sha256(folder / 'm.onnx'),
                           num_threads=1),
        'file': Policy.load(folder / 'm.onnx', num_threads=1),
    }
    assert explicit['onnx'].path == folder / 'm.onnx' and explicit['onnx'].backend == 'onnx'
    assert explicit['torch'].path == folder / 'm.pt' and explicit['torch'].backend == 'torch'
    assert explicit['sha'].path == folder / 'm.onnx'
    assert explicit['file'].path == folder / 'm.onnx'
    assert all(p.choice is None for p in explicit.values()) and timer.runs == 1
    with pytest.raises(PolicyError, match='no model file in the folder has the SHA-256'):
        Policy.load(folder, expected_sha256='ab' * 32)
    with pytest.raises(PolicyError, match='backend tensorrt needs exactly one file'):
        Policy.load(folder, backend='tensorrt')


def test_an_engine_without_tensorrt_is_listed_as_refused(model_files, tmp_path):
    """A .engine beside the exports is a candidate; without tensorrt it is refused, named."""
    folder = folder_of(model_files, tmp_path / 'f', 'm.onnx')
    (folder / 'm.engine').write_bytes(b'not an engine')
    record = backend_choice.choose(folder, use_cache=False, timer=StubTimer({'m.onnx': 3.0}))
    engine = next(c for c in record['candidates'] if c['file'] == 'm.engine')
    assert record['chosen'] == 'm.onnx' and not engine['kept']
    assert engine['kind'] == 'TensorRT engine' and engine['reason']


@pytest.mark.slow
def test_the_shipped_folder_chooses_a_shipped_export_with_a_complete_record():
    """The real measurement on the shipped folder: one of its exports, every figure present."""
    reference.verify()
    record = backend_choice.choose(reference.HERE, use_cache=False)
    shipped = {'monet_ref.onnx', 'monet_ref.int8.onnx'}
    assert record['chosen'] in shipped and RECORD_FIELDS <= set(record)
    assert {c['file'] for c in record['candidates']} == shipped
    for c in record['candidates']:
        assert set(c) == CANDIDATE_FIELDS and c['kept'], c
        assert 0 < c['p50_ms'] <= c['p99_ms'] and c['action_error'] <= MAX_ACTION_ERROR
    assert record['checkpoint_sha256'] == file_sha256(reference.CHECKPOINT)
    assert record['threads'] == 1 and record['calls'] == backend_choice.TIMED_CALLS
    assert {'onnxruntime', 'torch', 'numpy'} <= set(record['versions'])
    assert record['cpu'] == backend_choice.cpu_model()


@pytest.mark.slow
def test_the_monet_node_on_the_reference_folder_logs_its_choice(tmp_path):
    """model_path reference + backend auto: one INFO line with the figures, and diagnostics."""
    from ros_harness import diagnostic_value, NodeProcess, Probe

    with Probe('choice_probe') as probe, NodeProcess(
            'monet', params={'model_path': 'reference', 'num_threads': 1},
            env={'XDG_CACHE_HOME': str(tmp_path / 'xdg')}) as node:
        probe.subscribe_diagnostics()
        assert probe.wait_for(
            lambda: diagnostic_value(probe, 'monet', 'backend_choice') is not None, 60.0), \
            node.output
        lines = [line for line in node.output.splitlines() if 'backend auto:' in line]
        assert len(lines) == 1 and 'monet_ref.onnx' in lines[0], node.output
        assert 'monet_ref.int8.onnx' in lines[0] and 'CHOSEN' in lines[0]
        value = diagnostic_value(probe, 'monet', 'backend_choice')
        assert 'ms p50 of 2 candidates (measured)' in value
        assert diagnostic_value(probe, 'monet', 'backend') == 'onnx'
        assert (tmp_path / 'xdg' / 'monet_ros' / backend_choice.CACHE_FILE).is_file()
