"""One home per parameter and one command-validity rule (project issue 23).

The serial bridge declares its cores' dataclasses (BridgeConfig, LinkConfig) as they are, so
each of its parameters has one default, the core's; a node's own dataclass repeats no field of
a core it declares. A normalised command is judged valid by one rule (vehicle/command.py),
which the bridge, the arbiter and the nodes all use.
"""
import ast
import dataclasses
import math
import pathlib

import numpy as np
import pytest
import rclpy
import yaml

from monet_ros.configio import parameter_fields
from monet_ros.control import arbiter
from monet_ros.nodes import config_files
from monet_ros.nodes import conversions as conv
from monet_ros.nodes import serial_bridge
from monet_ros.nodes.params import declare_params
from monet_ros.vehicle import bridge_core, command
from monet_ros.vehicle.bridge_core import BridgeConfig
from monet_ros.vehicle.link import LinkConfig

ROOT = pathlib.Path(__file__).resolve().parents[1]
PKG = ROOT / 'monet_ros'
CORES = (BridgeConfig, LinkConfig)


def _core_names(classes):
    return {f.name for cls in classes for f in dataclasses.fields(cls)}


def test_the_serial_bridge_declares_its_cores_dataclasses():
    """PARAMS is the node's own dataclass and the cores' as they are; no name is repeated."""
    assert serial_bridge.PARAMS == (serial_bridge.SerialBridgeParams,) + CORES
    own = {f.name for f in dataclasses.fields(serial_bridge.SerialBridgeParams)}
    assert own == {'port_topic', 'frame_id', 'trace_file', 'realtime_priority'}
    assert not own & _core_names(CORES)


def test_no_class_of_the_node_module_redefines_a_core_field():
    """An ast check: nodes/serial_bridge.py defines no field (or default) a core already has."""
    tree = ast.parse((PKG / 'nodes' / 'serial_bridge.py').read_text())
    names = _core_names(CORES)
    repeated = [(node.name, item.target.id) for node in ast.walk(tree)
                if isinstance(node, ast.ClassDef) for item in node.body
                if isinstance(item, ast.AnnAssign) and isinstance(item.target, ast.Name)
                and item.target.id in names]
    assert not repeated, f'core fields defined again in nodes/serial_bridge.py: {repeated}'


@pytest.mark.parametrize('module', sorted(config_files.node_modules()))
def test_a_node_dataclass_repeats_no_field_of_its_cores(module):
    """Every node: its own dataclass and the core ones it declares share no field name."""
    mod = config_files.node_modules()[module]
    classes = mod.PARAMS if isinstance(mod.PARAMS, tuple) else (mod.PARAMS,)
    own = [c for c in classes if c.__module__ == mod.__name__]
    cores = [c for c in classes if c.__module__ != mod.__name__]
    for cls in own:
        clash = {f.name for f in dataclasses.fields(cls)} & _core_names(cores)
        assert not clash, f'{module}: {cls.__name__} repeats core fields {sorted(clash)}'


def test_each_bridge_parameter_has_the_cores_default():
    """The declared default (ROS, no overrides) and config/serial_bridge.yaml are the core's."""
    yaml_values = yaml.safe_load((ROOT / 'config' / 'serial_bridge.yaml').read_text())
    yaml_values = yaml_values['serial_bridge']['ros__parameters']
    context = rclpy.Context()
    rclpy.init(context=context, args=[])
    try:
        node = rclpy.create_node('serial_bridge', context=context)
        try:
            for cls in CORES:
                assert declare_params(node, cls) == cls()
            declared = {f.name: node.get_parameter(f.name).value
                        for cls in CORES for f in parameter_fields(cls)}
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
    defaults = {f.name: getattr(cls(), f.name) for cls in CORES for f in parameter_fields(cls)}
    assert declared == defaults
    assert {k: yaml_values[k] for k in defaults} == defaults
    assert declared['max_command_age_s'] == BridgeConfig().max_command_age_s == 0.5
    # The internal fields are no parameters (and not in the file).
    assert not {'link', 'read_timeout_s', 'write_timeout_s', 'seq_window'} & set(yaml_values)


def test_the_stamp_rule_and_its_limit_live_in_bridge_config():
    """The node's arrival verdict and the core's tick verdict are BridgeConfig.stamp_verdict."""
    cfg = BridgeConfig(max_command_age_s=0.3)
    assert cfg.stamp_verdict(0.31) == 'stale_stamp' and cfg.stamp_verdict(-0.31) == 'future_stamp'
    assert cfg.stamp_verdict(0.29) == 'ok' and cfg.stamp_verdict(None) == 'ok'
    core = bridge_core.BridgeCore(dataclasses.replace(cfg, dry_run=True), link=None)
    assert core.stamp_verdict(0.31) == 'stale_stamp'
    source = (PKG / 'nodes' / 'serial_bridge.py').read_text()
    assert 'stamp_verdict(stamp_age_s, ' not in source and 'self.params.max_command_age_s' \
        not in source


@pytest.mark.slow
def test_one_command_validity_rule():
    """conversions, the arbiter and the bridge use vehicle/command.py's rule, defined once."""
    assert conv.command_is_valid is command.command_is_valid
    assert arbiter.command_is_valid is command.command_is_valid
    assert bridge_core.classify_values is command.classify_values
    defined = []
    for path in sorted(PKG.rglob('*.py')):
        for node in ast.walk(ast.parse(path.read_text())):
            if (isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))
                    and node.name in ('command_is_valid', 'classify_values')):
                defined.append(f'{path.relative_to(ROOT)}:{node.name}')
    assert defined == ['monet_ros/vehicle/command.py:classify_values',
                       'monet_ros/vehicle/command.py:command_is_valid']


@pytest.mark.parametrize('steering, throttle, verdict', [
    (0.0, 0.0, 'ok'), (1.0, -1.0, 'ok'), (1, 0, 'ok'), (np.float32(0.5), np.float64(-0.5), 'ok'),
    (math.nextafter(1.0, 2.0), 0.0, 'out_of_range'), (0.0, -1.5, 'out_of_range'),
    (math.nan, 0.0, 'non_finite'), (0.0, math.inf, 'non_finite'), (None, 0.0, 'non_finite'),
    (True, 0.0, 'non_finite'), ('0.5', 0.0, 'non_finite'), (0.0, np.bool_(True), 'non_finite'),
])
def test_the_rule(steering, throttle, verdict):
    """Real (not bool), finite, in [-1, 1]; nothing is clipped and nothing raises."""
    assert command.classify_values(steering, throttle) == verdict
    assert command.command_is_valid(steering, throttle) is (verdict == 'ok')
    c = arbiter.Command(steering, throttle, 0)
    assert arbiter._valid(c) is (verdict == 'ok')
