"""Declare a node's parameters from a typed dataclass and read them once into an instance.

Each dataclass field becomes one ROS parameter with a ParameterDescriptor built from the field's
metadata: ``description`` (required), ``range`` ((low, high) or (low, high, step)), and
``read_only`` (default True: these nodes read parameters once at start-up).

    @dataclass
    class CameraParams:
        rate_hz: float = field(default=30.0, metadata=param('Publish rate', range=(0.1, 120.0)))

ROS users type a whole number for a float (``-p rate:=0``, ``--param replay.rate=2``); rclpy
would refuse that integer for a DOUBLE parameter (``expecting type 'DOUBLE'``), so an integer
override of a float field (or integers in a float array) is taken as that float before the field
is declared, and its range check then applies as usual.

rclpy ignores a parameter given for a node that never declares it; here the first
``declare_params`` of a node checks every override it was started with (params files, ``-p``)
against the parameters of its module's ``PARAMS`` and raises StartupError naming the unknown
ones (``sim: unknown parameter 'wrold' (did you mean 'world'?)``).
"""
import dataclasses
import difflib
import sys
import typing

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType
from rclpy.parameter import Parameter

from monet_ros.configio import parameter_fields
from monet_ros.nodes.runner import StartupError

# Parameters rclpy declares itself, or by prefix (QoS overrides), that a node may be given.
_BUILTIN_PREFIXES = ('qos_overrides.',)


def param(description, *, range=None, read_only=True):  # noqa: A002 - mirrors the ROS field
    """Return dataclass field metadata describing one parameter."""
    return {'description': description, 'range': range, 'read_only': read_only}


_TYPES = {
    bool: ParameterType.PARAMETER_BOOL,
    int: ParameterType.PARAMETER_INTEGER,
    float: ParameterType.PARAMETER_DOUBLE,
    str: ParameterType.PARAMETER_STRING,
}
_ARRAY_TYPES = {
    bool: ParameterType.PARAMETER_BOOL_ARRAY,
    int: ParameterType.PARAMETER_INTEGER_ARRAY,
    float: ParameterType.PARAMETER_DOUBLE_ARRAY,
    str: ParameterType.PARAMETER_STRING_ARRAY,
}


def _ros_type(hint):
    if hint in _TYPES:
        return _TYPES[hint], False
    origin = typing.get_origin(hint)
    if origin in (list, tuple):
        args = [a for a in typing.get_args(hint) if a is not Ellipsis]
        if args and args[0] in _ARRAY_TYPES:
            return _ARRAY_TYPES[args[0]], True
    raise TypeError(f'unsupported parameter type {hint!r}')


def descriptor_for(field, hint):
    """Build the ParameterDescriptor of one dataclass field."""
    meta = field.metadata
    if 'description' not in meta:
        raise TypeError(f'parameter {field.name!r} has no description (use param(...))')
    ros_type, _ = _ros_type(hint)
    desc = ParameterDescriptor(name=field.name, type=ros_type, description=meta['description'],
                               read_only=bool(meta.get('read_only', True)))
    rng = meta.get('range')
    if rng is not None:
        low, high = rng[0], rng[1]
        step = rng[2] if len(rng) > 2 else 0
        if hint is float:
            desc.floating_point_range = [FloatingPointRange(
                from_value=float(low), to_value=float(high), step=float(step))]
        elif hint is int:
            desc.integer_range = [IntegerRange(from_value=int(low), to_value=int(high),
                                               step=int(step))]
    return desc


def _module_classes(node):
    """Return the dataclasses of the node module's ``PARAMS`` (None if it has none)."""
    module = sys.modules.get(type(node).__module__)
    params = getattr(module, 'PARAMS', None)
    if params is None:
        return None
    return params if isinstance(params, tuple) else (params,)


def unknown_parameters(node, classes):
    """Return [(name, suggestion or None)] for overrides declared by neither ``classes`` nor rclpy.

    The overrides are what the node was started with, from params files (its own section and
    ``/**``) and ``-p``.
    """
    known = {f.name for cls in classes for f in parameter_fields(cls)}
    overrides = getattr(node, '_parameter_overrides', None) or {}
    out = []
    for name in sorted(overrides):
        if name in known or node.has_parameter(name) or name.startswith(_BUILTIN_PREFIXES):
            continue
        close = difflib.get_close_matches(name, sorted(known), n=1, cutoff=0.6)
        out.append((name, close[0] if close else None))
    return out


def check_parameters(node, classes):
    """Raise StartupError naming every override that no field of ``classes`` declares."""
    unknown = unknown_parameters(node, classes)
    if unknown:
        parts = [f'unknown parameter {name!r}' + (f' (did you mean {hint!r}?)' if hint else '')
                 for name, hint in unknown]
        raise StartupError(f'{node.get_name()}: ' + ', '.join(parts))


def _float_override(node, name, is_array):
    """Turn an integer override of a float parameter into the float ROS users meant."""
    overrides = getattr(node, '_parameter_overrides', None)
    if not overrides or name not in overrides:
        return
    given = overrides[name]
    if not is_array and given.type_ == Parameter.Type.INTEGER:
        overrides[name] = Parameter(name, Parameter.Type.DOUBLE, float(given.value))
    elif is_array and given.type_ == Parameter.Type.INTEGER_ARRAY:
        overrides[name] = Parameter(name, Parameter.Type.DOUBLE_ARRAY,
                                    [float(v) for v in given.value])


def declare_params(node, cls):
    """Declare every field of dataclass ``cls`` on ``node`` and return the filled-in instance.

    A core's field marked ``configio.field_internal`` is no parameter: it keeps its default.
    The first call on a node whose module defines ``PARAMS`` first checks the node's overrides
    against all of them (``check_parameters``): a misspelt name fails start-up.
    """
    classes = _module_classes(node)
    if classes is not None and not getattr(node, '_monet_parameters_checked', False):
        node._monet_parameters_checked = True
        check_parameters(node, classes + (cls,))
    hints = typing.get_type_hints(cls)
    values = {}
    for f in parameter_fields(cls):
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        if isinstance(default, tuple):
            default = list(default)
        ros_type, is_array = _ros_type(hints[f.name])
        if ros_type in (ParameterType.PARAMETER_DOUBLE, ParameterType.PARAMETER_DOUBLE_ARRAY):
            _float_override(node, f.name, is_array)
        value = node.declare_parameter(f.name, default, descriptor_for(f, hints[f.name])).value
        _, is_array = _ros_type(hints[f.name])
        if is_array and typing.get_origin(hints[f.name]) is tuple:
            value = tuple(value)
        values[f.name] = value
    return cls(**values)
