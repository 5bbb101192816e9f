"""The shipped reference model and decoder, trained by this project's own pipeline.

``tools/build_reference.sh`` rebuilds every file here; SHA256SUMS records their hashes and
``verify()`` checks them, so a corrupted or swapped file is refused before it is loaded.
"""
import pathlib

from monet_ros.hashing import file_sha256

HERE = pathlib.Path(__file__).resolve().parent
CHECKPOINT = HERE / 'monet_ref.pt'
ONNX = HERE / 'monet_ref.onnx'
DECODER = HERE / 'decoder.json'
SUMS = HERE / 'SHA256SUMS'


class ReferenceError(RuntimeError):
    """A shipped reference file is missing or does not match its recorded SHA-256."""


def recorded_sums():
    """Return {file name: sha256} from SHA256SUMS."""
    if not SUMS.is_file():
        raise ReferenceError(f'{SUMS}: missing (rebuild with tools/build_reference.sh)')
    sums = {}
    for line in SUMS.read_text().splitlines():
        if line.strip():
            digest, name = line.split(maxsplit=1)
            sums[name.strip().lstrip('*')] = digest
    return sums


def verify(names=None):
    """Check the reference files against SHA256SUMS; return {name: path}, or raise."""
    sums = recorded_sums()
    out = {}
    for name in names or sorted(sums):
        path = HERE / name
        if name not in sums:
            raise ReferenceError(f'{path}: not listed in {SUMS}')
        if not path.is_file():
            raise ReferenceError(f'{path}: missing (rebuild with tools/build_reference.sh)')
        actual = file_sha256(path)
        if actual != sums[name]:
            raise ReferenceError(f'{path}: SHA-256 {actual} does not match the recorded '
                                 f'{sums[name]}')
        out[name] = path
    return out


def resolve(value, name):
    """Return ``value``, or the verified path of the shipped file ``name`` if it is 'reference'."""
    return str(verify([name])[name]) if value == 'reference' else value
