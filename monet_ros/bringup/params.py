"""The stack's parameters, checked before anything starts.

The stack's parameters: config/<node>.yaml, overlays (``--overlay``, their ``up`` section) and
``--param node.key=value`` overrides, checked against the nodes' own parameter files before
anything starts; the values a node will see (``effective_parameters``).
"""
import os
import pathlib
import sys

from monet_ros.bringup.stack import ALL_NODES, HYBRID_LOCKED, LOCKED, ROS_PARAMETERS


# What `--camera-topic`, `--scan-topic` and `--odom-topic` choose, and the overlay's `up`
# section names (UP_SECTION).
TOPIC_OPTIONS = {'camera_topic': '--camera-topic', 'scan_topic': '--scan-topic',
                 'odom_topic': '--odom-topic'}


def one_line(exc):
    """Return an exception's text on one line (its type's name when it has none)."""
    return ' '.join(str(exc).split()) or type(exc).__name__


def effective_parameters(node, params=None, overlay=None, cfg_dir=None):
    """Return ``node``'s parameters as the node will get them, {name: value}.

    config/<node>.yaml first, then each overlay's ``/**`` section and its ``node`` section
    (``overlays``: in the order given), then
    ``params[node]`` (--param), each winning over the one before, as rcl applies them. A
    missing config file counts as empty; a bad overlay is a ValueError in one line.
    """
    import yaml
    cfg_dir = pathlib.Path(cfg_dir) if cfg_dir else config_dir()
    path = cfg_dir / f'{node}.yaml'
    data = (yaml.safe_load(path.read_text()) if path.is_file() else None) or {}
    values = dict((data.get(node) or {}).get('ros__parameters') or {})
    for path in overlays(overlay):
        sections = read_overlay(path)
        values.update(sections.get('/**', {}))
        values.update(sections.get(node, {}))
    values.update((params or {}).get(node, {}))
    return values


def config_dir():
    """Return the config/*.yaml folder: $MONET_ROS_CONFIG_DIR, the checkout, or the install."""
    env = os.environ.get('MONET_ROS_CONFIG_DIR')
    candidates = [pathlib.Path(env)] if env else []
    candidates += [pathlib.Path(__file__).resolve().parents[2] / 'config',
                   pathlib.Path(sys.prefix) / 'share' / 'monet_ros' / 'config']
    for c in candidates:
        if c.is_dir():
            return c
    raise FileNotFoundError('no monet_ros config folder found (tried: '
                            + ', '.join(str(c) for c in candidates) + ')')


def param_text(value):
    """Return ``value`` as the text of a ``-p key:=value`` ROS argument (YAML as rcl reads it)."""
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, (list, tuple)):
        return '[' + ','.join(param_text(v) for v in value) + ']'
    if value == '':
        return "''"     # `key:=` alone does not parse
    if isinstance(value, str) and not _reads_back(value):
        # rcl reads the text as YAML: '*->odom' is an alias there and fails to parse, 'true'
        # or '2' would not stay a string. Single-quoted YAML keeps it as written.
        return "'" + value.replace("'", "''") + "'"
    return str(value)


def _reads_back(text):
    """Whether YAML reads ``text`` back as this very string (as rcl reads a ``-p`` value)."""
    import yaml
    try:
        return yaml.safe_load(text) == text
    except yaml.YAMLError:
        return False


def known_parameters(cfg_dir, name):
    """Return the parameter names of node ``name``: its config/<name>.yaml keys and use_sim_time.

    Every node's config file holds every parameter it declares (test/test_node_params.py checks
    it), so this needs no ROS. None when the node has no config file.
    """
    import yaml
    path = pathlib.Path(cfg_dir) / f'{name}.yaml'
    if not path.is_file():
        return None
    data = yaml.safe_load(path.read_text()) or {}
    section = next(iter(data.values()), None) if isinstance(data, dict) else None
    values = (section or {}).get('ros__parameters') or {}
    return set(values) | ROS_PARAMETERS


def _unknown_message(node, key, known):
    import difflib
    close = difflib.get_close_matches(key, sorted(known), n=1, cutoff=0.6)
    return (f'{node}: unknown parameter {key!r}'
            + (f' (did you mean {close[0]!r}?)' if close else ''))


# An overlay's section for `up` itself, not for a node: the drivers' topics the stack runs on
# (TOPIC_OPTIONS, e.g. config/realsense_d435i.yaml; `up`'s options win). rcl gives it to no
# node: none is named up.
UP_SECTION = 'up'


def overlays(overlay):
    """``--overlay`` as a list of paths: None, one path, or several (a later one wins)."""
    if overlay is None:
        return []
    if isinstance(overlay, (str, os.PathLike)):
        return [overlay]
    return list(overlay)


def up_settings(overlay):
    """Return the overlays' ``up`` sections as {camera_topic | scan_topic | odom_topic: topic}.

    An empty value is as if unset; a key that is not one of TOPIC_OPTIONS is a ValueError in
    one line.
    """
    out = {}
    for path in overlays(overlay):
        for key, value in read_overlay(path).get(UP_SECTION, {}).items():
            if key not in TOPIC_OPTIONS:
                raise ValueError(f'--overlay {path}: '
                                 + _unknown_message(UP_SECTION, key, TOPIC_OPTIONS))
            if value is not None and str(value).strip():
                out[key] = str(value).strip()
    return out


def read_overlay(path):
    """Return the overlay params file as {section: {parameter: value}}; ValueError in one line.

    Sections are node names or ``/**`` (every node), as ROS params files have them.
    """
    import yaml
    path = pathlib.Path(path)
    if not path.is_file():
        raise ValueError(f'--overlay {path}: no such file')
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f'--overlay {path}: cannot read it: {exc}') from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, 'problem_mark', None)
        where = f' at line {mark.line + 1}' if mark is not None else ''
        problem = getattr(exc, 'problem', None) or type(exc).__name__
        raise ValueError(f'--overlay {path}: not valid YAML{where}: {problem}') from None
    if not isinstance(data, dict):
        raise ValueError(f'--overlay {path}: expected a ROS params file '
                         '(node: {ros__parameters: {...}})')
    out = {}
    for section, body in data.items():
        values = body.get('ros__parameters') if isinstance(body, dict) else None
        if not isinstance(values, dict):
            raise ValueError(f'--overlay {path}: section {section!r} has no ros__parameters '
                             'mapping')
        out[str(section).lstrip('/') if section != '/**' else '/**'] = values
    return out


def check_parameters(mode, names, params, overlay, cfg_dir, *, hybrid=False):
    """Refuse, in one line (ValueError), unknown or mode-locked parameters before any start.

    Return {node: keys the overlay sets}: a mode default (MODE_PARAMS) yields to those.
    With ``hybrid`` the settings of HYBRID_LOCKED are locked too.
    """
    known = {name: known_parameters(cfg_dir, name) for name in names}
    locked = {node: dict(keys) for node, keys in LOCKED.get(mode, {}).items()}
    if hybrid:
        for node, keys in HYBRID_LOCKED.get(mode, {}).items():
            locked.setdefault(node, {}).update(keys)
    sections = [(node, values, '--param') for node, values in params.items()]
    overlay_keys = {}
    for path in overlays(overlay):
        for section, values in read_overlay(path).items():
            if section == UP_SECTION:
                continue     # up's own (up_settings checks it)
            if section != '/**' and section not in known:
                if section not in ALL_NODES:
                    raise ValueError(f'--overlay {path}: section {section!r} is not a node '
                                     f'({", ".join(ALL_NODES)}) or {UP_SECTION}')
                continue     # a node of another mode (or one this run leaves out)
            sections.append((section, values, f'--overlay {path}'))
            for target in (names if section == '/**' else [section]):
                overlay_keys.setdefault(target, set()).update(values)
    for node, values, where in sections:
        for key in values:
            for target in (names if node == '/**' else [node]):
                prefix = f'--param {target}.{key}' if where == '--param' else where
                if known[target] is not None and key not in known[target]:
                    raise ValueError(f'{prefix}: {_unknown_message(target, key, known[target])}')
                if key in locked.get(target, {}):
                    raise ValueError(f'{prefix}: {target}.{key} is set by mode {mode!r} '
                                     f'({locked[target][key]})')
    return overlay_keys


def parse_param(text):
    """``node.key=value`` -> (node, key, value as YAML)."""
    import yaml
    if '=' not in text or '.' not in text.split('=', 1)[0]:
        raise ValueError(f'--param {text!r}: expected node.key=value')
    lhs, raw = text.split('=', 1)
    node, key = lhs.split('.', 1)
    return node, key, yaml.safe_load(raw)
