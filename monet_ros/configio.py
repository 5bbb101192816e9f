"""Typed configuration: dataclasses with defaults, overridden from YAML, written beside results.

Unknown keys are an error (a typo in a YAML file must not silently fall back to a default).
"""
import dataclasses
import typing

import yaml


def field_param(description, range=None):  # noqa: A002 - same shape as nodes.params.param
    """Return a core config field's metadata, which the node layer turns into a parameter.

    The form nodes/params.py reads into a read-only ParameterDescriptor: a description and an
    optional (low, high) range.
    """
    return {'description': description, 'range': range, 'read_only': True}


def field_internal(why):
    """Return the metadata of a core config field that no node declares as a parameter.

    ``why`` says what sets it instead (a nested config the node declares on its own, a constant
    nobody tunes). nodes/params.py and config/<node>.yaml leave such a field out.
    """
    return {'parameter': False, 'why': why}


def parameter_fields(cls):
    """Return the fields of dataclass ``cls`` that a node declares (all but field_internal's)."""
    return tuple(f for f in dataclasses.fields(cls) if f.metadata.get('parameter', True))


class ConfigError(ValueError):
    """A configuration file or override that does not fit its dataclass."""


def _coerce(field_type, value, where):
    origin = typing.get_origin(field_type)
    if dataclasses.is_dataclass(field_type):
        if isinstance(value, field_type):
            return value
        if not isinstance(value, dict):
            raise ConfigError(f'{where}: expected a mapping, got {type(value).__name__}')
        return from_dict(field_type, value, where)
    if origin in (tuple, list):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f'{where}: expected a list, got {type(value).__name__}')
        args = typing.get_args(field_type)
        item_type = args[0] if args else None
        items = [_coerce(item_type, v, f'{where}[{i}]') if item_type not in (None, Ellipsis)
                 else v for i, v in enumerate(value)]
        return tuple(items) if origin is tuple else items
    if origin is typing.Union:
        args = [a for a in typing.get_args(field_type) if a is not type(None)]
        if value is None:
            return None
        return _coerce(args[0], value, where) if len(args) == 1 else value
    if field_type is float and isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    if field_type is float and isinstance(value, str):
        # YAML 1.1 reads '3e-4' (no dot) as a string; accept it, refuse anything non-numeric.
        try:
            return float(value)
        except ValueError:
            raise ConfigError(f'{where}: expected float, got {value!r}') from None
    if field_type is int and isinstance(value, bool):
        raise ConfigError(f'{where}: expected int, got bool')
    if field_type in (int, str, bool) and not isinstance(value, field_type):
        raise ConfigError(f'{where}: expected {field_type.__name__}, got {value!r}')
    return value


def from_dict(cls, data, where=None):
    """Build dataclass ``cls`` from a (possibly partial, possibly nested) mapping."""
    where = where or cls.__name__
    data = dict(data or {})
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(f'{where}: unknown key(s) {unknown}; known: {sorted(names)}')
    kwargs = {k: _coerce(hints[k], v, f'{where}.{k}') for k, v in data.items()}
    return cls(**kwargs)


def to_dict(obj):
    """Return a plain (YAML/JSON-safe) dict of a dataclass instance."""
    def plain(v):
        if isinstance(v, tuple):
            return [plain(x) for x in v]
        if isinstance(v, list):
            return [plain(x) for x in v]
        if isinstance(v, dict):
            return {k: plain(x) for k, x in v.items()}
        return v
    return plain(dataclasses.asdict(obj))


def deep_update(dst, src):
    """Update mapping ``dst`` in place from ``src``, merging nested mappings key by key."""
    for k, v in src.items():
        if isinstance(v, dict) and isinstance(dst.get(k), dict):
            deep_update(dst[k], v)
        else:
            dst[k] = v
    return dst


def merge(cls, base, overrides):
    """Return ``base`` (a ``cls`` instance) with the nested ``overrides`` mapping applied."""
    return from_dict(cls, deep_update(to_dict(base), overrides or {}))


# libyaml's safe loader where PyYAML has it: the same objects, 8x faster (env1.yaml: 11.5 ms ->
# 1.4 ms on the 2-core AMD EPYC); the pure-Python one otherwise.
_SAFE_LOADER = getattr(yaml, 'CSafeLoader', yaml.SafeLoader)


def load_yaml(path):
    """Read a YAML mapping from ``path`` with a clear error for missing or malformed files."""
    try:
        with open(path, 'r', encoding='utf-8') as f:
            data = yaml.load(f, Loader=_SAFE_LOADER)
    except FileNotFoundError:
        raise ConfigError(f'{path}: config file not found') from None
    except yaml.YAMLError as exc:
        raise ConfigError(f'{path}: not valid YAML ({exc})') from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f'{path}: expected a mapping at the top level')
    return data


def load(cls, path=None, overrides=None):
    """Defaults of ``cls``, updated from the YAML file at ``path``, then from ``overrides``."""
    cfg = cls()
    if path is not None:
        cfg = merge(cls, cfg, load_yaml(path))
    if overrides:
        cfg = merge(cls, cfg, overrides)
    return cfg


def parse_override(text):
    """Turn ``a.b.c=value`` into ``{'a': {'b': {'c': value}}}`` with ``value`` parsed as YAML."""
    if '=' not in text:
        raise ConfigError(f'override {text!r}: expected key=value')
    key, raw = text.split('=', 1)
    value = yaml.safe_load(raw)
    out = {}
    node = out
    parts = key.strip().split('.')
    for p in parts[:-1]:
        node = node.setdefault(p, {})
    node[parts[-1]] = value
    return out


def save_yaml(obj, path):
    """Write a dataclass instance (or a plain dict) as YAML to ``path``."""
    data = to_dict(obj) if dataclasses.is_dataclass(obj) else obj
    with open(path, 'w', encoding='utf-8') as f:
        yaml.safe_dump(data, f, sort_keys=False)
