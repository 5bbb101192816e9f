"""ROS namespaces for ``up --namespace car1``.

ROS namespaces for ``up --namespace car1``: the name rule, topics in a namespace, and params
files rewritten so their sections name the nodes under it.
"""
import pathlib
import re

from monet_ros.bringup.params import one_line


# A ROS namespace: tokens of letters, digits and underscores, none starting with a digit,
# joined by single slashes (a leading slash is optional, none at the end).
_NAMESPACE = re.compile(r'/?[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*')


def ros_namespace(text):
    """Return ``text`` as an absolute ROS namespace ('car1' -> '/car1'); None for the root.

    None, '' and '/' are the root namespace; a name that breaks the ROS name rules is a
    ValueError in one line.
    """
    if text is None or str(text).strip() in ('', '/'):
        return None
    text = str(text).strip()
    if not _NAMESPACE.fullmatch(text):
        raise ValueError(f'--namespace {text!r}: not a ROS namespace (letters, digits and '
                         'underscores, tokens joined by single slashes, none starting with a '
                         'digit; e.g. car1 or fleet/car1)')
    return '/' + text.lstrip('/')


def in_namespace(topic, namespace):
    """Return the name bringup gives a node for stack topic ``topic`` (absolute, as in a bag).

    In the root namespace the absolute name, as always; in a namespace the relative one, which
    the node resolves in its namespace ('/sim/serial_port' -> 'sim/serial_port').
    """
    return topic if namespace is None else topic.lstrip('/')


def namespaced_params_file(path, namespace, out_dir):
    """Write a copy of params file ``path`` whose node sections are under ``namespace``.

    rcl matches a section by the node's full name: 'camera' is /camera, which a node in /car1
    (/car1/camera) does not get. The copy names it /car1/camera; ``/**`` sections stay.
    Returns the copy's path in ``out_dir``; a file that is not a params file is a ValueError.
    """
    import yaml
    path = pathlib.Path(path)
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise ValueError(f'{path}: cannot read it as a params file: {one_line(exc)}') from None
    if not isinstance(data, dict):
        raise ValueError(f'{path}: expected a ROS params file (node: {{ros__parameters: ...}})')
    sections = {(str(section) if str(section).startswith('/**')
                 else f'{namespace}/{str(section).lstrip("/")}'): body
                for section, body in data.items()}
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    copy = out / path.name
    k = 1
    while copy.exists():          # the overlay may share a config file's name
        copy = out / f'{path.stem}_{k}{path.suffix}'
        k += 1
    copy.write_text(f'# {path} with its node sections under namespace {namespace} '
                    '(monet-ros up --namespace)\n'
                    + yaml.safe_dump(sections, default_flow_style=False, sort_keys=False))
    return copy
