"""The shipped reference files: hash checks, and that model, export and decoder belong together."""
import hashlib
import json

import pytest

from monet_ros import reference
from monet_ros.hashing import file_sha256


@pytest.fixture
def fake_ref(tmp_path, monkeypatch):
    (tmp_path / 'decoder.json').write_text('{}')
    digest = hashlib.sha256(b'{}').hexdigest()
    (tmp_path / 'SHA256SUMS').write_text(f'{digest}  decoder.json\n')
    monkeypatch.setattr(reference, 'HERE', tmp_path)
    monkeypatch.setattr(reference, 'SUMS', tmp_path / 'SHA256SUMS')
    return tmp_path


def test_verify_and_resolve(fake_ref):
    """Listed files with their recorded hash verify; 'reference' resolves, other paths pass."""
    assert reference.verify() == {'decoder.json': fake_ref / 'decoder.json'}
    assert reference.resolve('reference', 'decoder.json') == str(fake_ref / 'decoder.json')
    assert reference.resolve('/x/y.json', 'decoder.json') == '/x/y.json'


def test_tampered_missing_and_unlisted_files_are_refused(fake_ref):
    """A changed byte, a missing file or an unlisted name each raise ReferenceError."""
    (fake_ref / 'decoder.json').write_text('{ }')
    with pytest.raises(reference.ReferenceError, match='does not match'):
        reference.verify()
    (fake_ref / 'decoder.json').unlink()
    with pytest.raises(reference.ReferenceError, match='missing'):
        reference.verify()
    with pytest.raises(reference.ReferenceError, match='not listed'):
        reference.verify(['monet_ref.onnx'])


def test_shipped_files_verify_and_belong_together():
    """The shipped checkpoint, its ONNX exports and the decoder all name the same checkpoint."""
    import onnx

    paths = reference.verify()
    assert set(paths) == {'monet_ref.pt', 'monet_ref.onnx', 'monet_ref.int8.onnx', 'decoder.json'}
    ckpt_sha = file_sha256(paths['monet_ref.pt'])
    decoder = json.loads(paths['decoder.json'].read_text())
    assert decoder['checkpoint']['sha256'] == ckpt_sha
    for name in ('monet_ref.onnx', 'monet_ref.int8.onnx'):
        meta = {p.key: p.value for p in onnx.load(str(paths[name])).metadata_props}
        assert meta['checkpoint_sha256'] == ckpt_sha
    # The int8 file was quantised from the shipped fp32 export (reference/README.md).
    assert json.loads(meta['quantization'])['source_sha256'] == file_sha256(
        paths['monet_ref.onnx'])
