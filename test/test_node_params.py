"""Every node's config/<name>.yaml equals its parameter dataclass defaults, and ROS reads it.

A node module opts in by defining ``PARAMS`` (its ``<Name>Params`` dataclass, or a tuple of
dataclasses when it also declares a core's config). Its file config/<name>.yaml must be a ROS 2
params file ``<node name>: {ros__parameters: {...}}`` (node name: the module's ``NODE_NAME``,
else the module name) holding every field, no other key, with the default value and a YAML type
ROS accepts for the field (a float field needs a float: ``1.0``, not ``1``).
"""
import dataclasses
import importlib
import pathlib
import typing

import pytest
import rclpy
import yaml

from monet_ros.configio import parameter_fields
from monet_ros.nodes.params import declare_params, param

ROOT = pathlib.Path(__file__).resolve().parents[1]
NODES = ROOT / 'monet_ros' / 'nodes'
CONFIG = ROOT / 'config'


def _node_modules():
    found = {}
    for path in sorted(NODES.glob('*.py')):
        if path.stem.startswith('_'):
            continue
        module = importlib.import_module(f'monet_ros.nodes.{path.stem}')
        if hasattr(module, 'PARAMS'):
            found[path.stem] = module
    return found


MODULES = _node_modules()


def _classes(module):
    params = module.PARAMS
    classes = params if isinstance(params, tuple) else (params,)
    assert classes and all(dataclasses.is_dataclass(c) for c in classes), \
        f'{module.__name__}.PARAMS must be a dataclass or a tuple of dataclasses'
    return classes


def _defaults(cls):
    out = {}
    for f in parameter_fields(cls):
        value = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        out[f.name] = list(value) if isinstance(value, tuple) else value
    return out


def _type_ok(hint, value):
    """Whether the YAML value has the type ROS needs for a field annotated ``hint``."""
    scalar = {bool: bool, int: int, float: float, str: str}
    if hint in scalar:
        # bool is an int in Python but not in ROS; an int is not a double in ROS.
        return type(value) is scalar[hint]
    origin = typing.get_origin(hint)
    if origin in (list, tuple):
        args = [a for a in typing.get_args(hint) if a is not Ellipsis]
        return isinstance(value, list) and all(_type_ok(args[0], v) for v in value)
    return False


def _load(name):
    path = CONFIG / f'{name}.yaml'
    data = yaml.safe_load(path.read_text())
    return path, data


def test_sensor_side_nodes_opt_in():
    """The check sees the nodes it is for (an empty parametrisation would pass silently)."""
    assert {'camera'} <= set(MODULES)


@pytest.mark.parametrize('name', sorted(MODULES))
def test_config_file_exists(name):
    """A node with PARAMS ships config/<name>.yaml."""
    assert (CONFIG / f'{name}.yaml').is_file(), f'config/{name}.yaml is missing'


@pytest.mark.parametrize('name', sorted(MODULES))
def test_yaml_equals_dataclass_defaults(name):
    """Same keys as the dataclass fields, default values, ROS-compatible YAML types."""
    module = MODULES[name]
    path, data = _load(name)
    node_name = getattr(module, 'NODE_NAME', name)
    assert isinstance(data, dict) and list(data) == [node_name], \
        f'{path}: top level must be the node name {node_name!r} only, got {list(data or {})}'
    assert list(data[node_name]) == ['ros__parameters'], f'{path}: expected ros__parameters'
    values = data[node_name]['ros__parameters']
    expected = {}
    hints = {}
    for cls in _classes(module):
        clash = set(expected) & {f.name for f in parameter_fields(cls)}
        assert not clash, f'{name}: parameters declared twice: {sorted(clash)}'
        expected.update(_defaults(cls))
        hints.update(typing.get_type_hints(cls))
    assert set(values) == set(expected), (
        f'{path}: missing {sorted(set(expected) - set(values))}, '
        f'unknown {sorted(set(values) - set(expected))}')
    wrong = {k: (values[k], expected[k]) for k in expected if values[k] != expected[k]}
    assert not wrong, f'{path}: values differ from the defaults (yaml, code): {wrong}'
    bad_types = {k: type(values[k]).__name__ for k in expected
                 if not _type_ok(hints[k], values[k])}
    assert not bad_types, f'{path}: YAML types ROS would refuse: {bad_types}'


@pytest.mark.parametrize('name', sorted(MODULES))
def test_ros_reads_the_file_as_the_defaults(name):
    """Declaring the parameters with the file loaded gives the dataclass defaults."""
    module = MODULES[name]
    path, _ = _load(name)
    node_name = getattr(module, 'NODE_NAME', name)
    context = rclpy.Context()
    rclpy.init(context=context, args=['--ros-args', '--params-file', str(path)])
    try:
        node = rclpy.create_node(node_name, context=context)
        try:
            for cls in _classes(module):
                assert declare_params(node, cls) == cls()
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


def test_type_check_itself():
    """The YAML type check refuses what ROS refuses."""
    assert _type_ok(float, 1.0) and not _type_ok(float, 1)
    assert _type_ok(int, 3) and not _type_ok(int, True) and not _type_ok(bool, 0)
    assert _type_ok(typing.Tuple[int, int, int], [1, 2, 3])
    assert not _type_ok(typing.List[float], [1.0, 2])


def _fatal_one_line(node, expect):
    fatal = [line for line in node.output.splitlines() if line.startswith('[FATAL]')]
    assert len(fatal) == 1 and expect in fatal[0], node.output
    assert 'Traceback' not in node.output, node.output


@pytest.mark.slow
@pytest.mark.parametrize('case', ['dash_p', 'params_file', 'wildcard', 'two', 'sibling_class'])
def test_a_misspelt_parameter_fails_start_up_naming_it(tmp_path, case):
    """rclpy would ignore it; the node exits 1 with one line naming it and the closest name."""
    from ros_harness import NodeProcess
    name, params, params_file = 'interpreter', None, None
    expect = "interpreter: unknown parameter 'decoder_pth' (did you mean 'decoder_path'?)"
    if case == 'dash_p':
        params = {'decoder_pth': 'x.json'}
    elif case in ('params_file', 'wildcard'):
        params_file = tmp_path / 'p.yaml'
        section = 'interpreter' if case == 'params_file' else '/**'
        params_file.write_text(f'{section}:\n  ros__parameters:\n    decoder_pth: x.json\n')
    elif case == 'two':
        params = {'decoder_pth': 'x.json', 'zzz': 1}
        expect = "(did you mean 'decoder_path'?), unknown parameter 'zzz'"
    else:
        # topology_map declares three dataclasses: a field of the third is known from the first
        # declare_params on, a misspelling of it is not.
        last = _classes(MODULES['topology_map'])[-1]
        field = dataclasses.fields(last)[0]
        name, params = 'topology_map', {field.name: _defaults(last)[field.name],
                                        'grahp_file': 'x'}
        expect = "topology_map: unknown parameter 'grahp_file' (did you mean 'graph_file'?)"
    with NodeProcess(name, params=params, params_file=params_file) as node:
        assert node.wait(timeout=60.0) == 1
    _fatal_one_line(node, expect)
    assert node.output.count('unknown parameter') == (2 if case == 'two' else 1), node.output


@pytest.mark.slow
@pytest.mark.parametrize('case', ['missing', 'broken'])
def test_a_missing_or_broken_params_file_is_one_line(tmp_path, case):
    """rcl's own error, without its traceback and C source locations, in one [FATAL] line."""
    from ros_harness import NodeProcess
    path = tmp_path / 'p.yaml'
    if case == 'broken':
        path.write_text('interpreter:\n  ros__parameters:\n    a: [1, "x"\n')
    with NodeProcess('interpreter', params_file=path) as node:
        assert node.wait(timeout=60.0) == 1
    _fatal_one_line(node, str(path))
    assert '.c:' not in node.output


def test_config_files_are_generated_from_the_dataclasses(tmp_path):
    """config/<node>.yaml is exactly what `monet-ros write-config` writes (one home a default)."""
    from monet_ros import cli
    from monet_ros.nodes.config_files import write_all
    assert write_all(check=True) == [], 'run `monet-ros write-config` and commit config/'
    # The check can fail: a hand-edited default is found, and writing repairs it.
    for path in CONFIG.glob('*.yaml'):
        (tmp_path / path.name).write_text(path.read_text())
    edited = tmp_path / 'camera.yaml'
    edited.write_text(edited.read_text().replace('rate_hz: 15.0', 'rate_hz: 20.0'))
    assert cli.main(['write-config', '--check', '--config-dir', str(tmp_path)]) == 1
    assert write_all(tmp_path, check=True) == [edited]
    assert cli.main(['write-config', '--config-dir', str(tmp_path)]) == 0
    assert write_all(tmp_path, check=True) == []


@dataclasses.dataclass
class _RateParams:
    rate: float = dataclasses.field(default=1.0, metadata=param('Rate factor', range=(0.0, 100.0)))
    gains: typing.Tuple[float, ...] = dataclasses.field(
        default=(1.0, 2.0), metadata=param('Gains'))
    count: int = dataclasses.field(default=3, metadata=param('Count'))


@pytest.mark.parametrize('args,expect', [
    (['-p', 'rate:=0'], {'rate': 0.0}), (['-p', 'rate:=2'], {'rate': 2.0}),
    (['-p', 'rate:=2.5'], {'rate': 2.5}), (['-p', 'gains:=[1, 3]'], {'gains': (1.0, 3.0)}),
    (['-p', 'count:=4'], {'count': 4})])
def test_a_whole_number_for_a_float_is_that_float(args, expect):
    """The README's ``-p rate:=0``: rclpy alone refuses it (expecting type 'DOUBLE')."""
    context = rclpy.Context()
    rclpy.init(context=context, args=['--ros-args', *args])
    try:
        node = rclpy.create_node('t_params', context=context)
        try:
            got = declare_params(node, _RateParams)
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
    for key, value in expect.items():
        assert getattr(got, key) == value and type(getattr(got, key)) is type(value)


def test_a_whole_number_out_of_range_is_still_refused():
    """The range check applies to the converted float."""
    from rclpy.exceptions import InvalidParameterValueException
    context = rclpy.Context()
    rclpy.init(context=context, args=['--ros-args', '-p', 'rate:=200'])
    try:
        node = rclpy.create_node('t_params', context=context)
        try:
            with pytest.raises(InvalidParameterValueException):
                declare_params(node, _RateParams)
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
