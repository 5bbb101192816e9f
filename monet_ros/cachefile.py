"""The one home of the per-user cache: its folder and an atomic JSON write (docs/architecture.md).

Backend auto's measured choice (model/backend_choice.py) and the promote gate's baseline drives
(study/promote.py) live under $XDG_CACHE_HOME/monet_ros, else ~/.cache/monet_ros. A cache is
an optimisation: a file that cannot be written is a warning for the caller to show, never an
error.
"""
import json
import os
import pathlib


def default_cache_dir(*parts):
    """Return $XDG_CACHE_HOME/monet_ros (else ~/.cache/monet_ros), joined with ``parts``."""
    base = os.environ.get('XDG_CACHE_HOME') or os.path.join(os.path.expanduser('~'), '.cache')
    return pathlib.Path(base, 'monet_ros', *parts)


def write_json(path, data, *, what='cache', **dump):
    """Write ``data`` as JSON to ``path`` atomically; return None, or a warning line on failure.

    ``dump`` goes to json.dumps (indent, sort_keys). Readers see the old file or the new one,
    never a half-written one; the temporary file is removed whatever happens.
    """
    path = pathlib.Path(path)
    tmp = path.with_name(f'.{path.name}.{os.getpid()}.tmp')
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp.write_text(json.dumps(data, **dump), encoding='utf-8')
        os.replace(tmp, path)
    except OSError as exc:
        return f'{path}: {what} not written ({exc.strerror or exc})'
    finally:
        if tmp.exists():
            tmp.unlink()
    return None
