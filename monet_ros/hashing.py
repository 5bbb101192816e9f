"""The one SHA-256 helper: hex digest of a file's bytes, read in chunks (docs/architecture.md)."""
import hashlib

CHUNK_BYTES = 1 << 20


def file_sha256(path, *, chunk_bytes=CHUNK_BYTES):
    """Return the hex SHA-256 of the bytes of the file at ``path``."""
    digest = hashlib.sha256()
    with open(path, 'rb') as f:
        for chunk in iter(lambda: f.read(chunk_bytes), b''):
            digest.update(chunk)
    return digest.hexdigest()
