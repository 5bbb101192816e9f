"""One description of the stack: `up`, the launch file and setup.py's console scripts agree.

The launch file runs against stand-ins for launch, launch_ros and ament_index_python (they are
not on the package index; test_bringup._launch_module): each Node action it builds is turned
back into the command line it stands for and compared with what ``monet-ros up MODE --print``
prints for the same arguments, temporary folders aside.
"""
import ast
import pathlib
import re

import pytest
import test_bringup

from monet_ros.bringup import stack
from monet_ros.bringup.specs import NodePlan

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _console_scripts():
    tree = ast.parse((ROOT / 'setup.py').read_text(encoding='utf-8'))
    for node in ast.walk(tree):
        if isinstance(node, ast.Assign) and any(getattr(t, 'id', '') == 'console_scripts'
                                                for t in node.targets):
            entries = ast.literal_eval(node.value)
            return dict(tuple(part.strip() for part in e.split('=', 1)) for e in entries)
    raise AssertionError('setup.py has no console_scripts list')


def test_console_scripts_are_the_nodes_of_the_stack_description():
    """setup.py names exactly stack.NODES (and the monet-ros command), each its module's main."""
    scripts = _console_scripts()
    assert scripts.pop('monet-ros') == 'monet_ros.cli:main'
    assert scripts == {name: f'monet_ros.nodes.{name}:main' for name in stack.NODES}


def test_every_node_module_is_in_the_stack_description():
    """A module of nodes/ with a PARAMS dataclass and a main() is a node: it must be listed."""
    found = set()
    for path in (ROOT / 'monet_ros' / 'nodes').glob('*.py'):
        tree = ast.parse(path.read_text(encoding='utf-8'))
        names = {getattr(n, 'name', None) for n in tree.body}
        names |= {t.id for n in tree.body if isinstance(n, ast.Assign) for t in n.targets
                  if isinstance(t, ast.Name)}
        if {'main', 'PARAMS'} <= names:
            found.add(path.stem)
    assert found == set(stack.NODES)
    assert set(stack.CAR_NODES) == set(stack.NODES) - {'sim'}


def _plan_of(node):
    """The NodePlan a launch_ros Node action (stand-in) stands for."""
    k = node.kwargs
    assert k['package'] == 'monet_ros' and k['executable'] == k['name']
    *files, values = k['parameters']
    return NodePlan(name=k['name'], namespace=k['namespace'], params_files=tuple(files),
                    values=values, remaps=tuple(k['remappings']))


def _normalised(lines, folders):
    out = []
    for line in lines:
        for folder in folders:
            line = line.replace(str(folder), '<DIR>')
        out.append(re.sub(r'/tmp/monet-ros-up-\w+-\w+', '<DIR>', line))
    return out


def _up_lines(capsys, argv):
    from monet_ros import cli
    assert cli.main(['up', *argv, '--print']) == 0, capsys.readouterr().err
    out = capsys.readouterr()
    kept = re.search(r'kept in (\S+)', out.err)
    if kept:
        import shutil
        shutil.rmtree(kept.group(1), ignore_errors=True)
    return [line.split(' ', 2)[0].rstrip(':') + ' ' + line.split(' -m ', 1)[1]
            for line in out.out.splitlines() if ' -m monet_ros.nodes.' in line]


def _launch_lines(monkeypatch, tmp_path, args):
    launch = test_bringup._launch_module(monkeypatch)
    folder = tmp_path / 'launch'
    folder.mkdir()
    nodes = launch._mode_nodes(args, str(folder))
    lines = [f'{n.kwargs["name"]} ' + ' '.join(_plan_of(n).command('python')[2:])
             for n in nodes]
    return lines, folder, nodes


def _bag(tmp_path):
    bag = test_bringup._bag(tmp_path / 'bag', [stack.CAMERA, stack.SCAN, stack.POSE])
    return test_bringup._recording(bag)


CASES = {
    'sim': ({'mode': 'sim'}, ['sim']),
    'sim hybrid foxglove': ({'mode': 'sim', 'hybrid': 'true', 'foxglove': 'true'},
                            ['sim', '--hybrid', '--foxglove']),
    'sim namespace': ({'mode': 'sim', 'namespace': 'car1'}, ['sim', '--namespace', 'car1']),
    'sim hybrid flight recorder': (
        {'mode': 'sim', 'hybrid': 'true', 'flight_recorder': '/data/snapshots'},
        ['sim', '--hybrid', '--flight-recorder', '/data/snapshots']),
    'robot with drivers': (
        {'mode': 'robot', 'map_file': '/maps/track.yaml', 'graph_file': '/maps/track.geojson',
         'overlay': f'{ROOT}/config/realsense_d435i.yaml {ROOT}/config/hokuyo_ust20lx.yaml'},
        ['robot', '--param', 'pose.map_file=/maps/track.yaml', '--param',
         'topology_map.graph_file=/maps/track.geojson', '--overlay',
         f'{ROOT}/config/realsense_d435i.yaml', '--overlay',
         f'{ROOT}/config/hokuyo_ust20lx.yaml']),
}


@pytest.mark.slow
@pytest.mark.parametrize('case', sorted(CASES))
def test_the_launch_file_starts_what_up_starts(case, monkeypatch, tmp_path, capsys):
    """Same nodes, order, namespace, params files, values and remaps as `up ... --print`."""
    args, argv = CASES[case]
    lines, folder, nodes = _launch_lines(monkeypatch, tmp_path, args)
    up = _up_lines(capsys, argv)
    assert _normalised(lines, [folder]) == _normalised(up, [])
    expected = stack.mode_nodes(args['mode'], hybrid='hybrid' in args,
                                foxglove='foxglove' in args,
                                flight_recorder='flight_recorder' in args)
    if 'overlay' in args:       # the RealSense driver publishes the camera: no camera node
        expected = tuple(n for n in expected if n != 'camera')
    assert [n.kwargs['name'] for n in nodes] == list(expected)


@pytest.mark.slow
def test_the_launch_file_replays_as_up_does(monkeypatch, tmp_path, capsys):
    """A collect bag: the same replay plan (nodes, remaps, /clock, maps of its world)."""
    bag = _bag(tmp_path)
    lines, folder, nodes = _launch_lines(monkeypatch, tmp_path, {'mode': 'replay',
                                                                 'bag': str(bag)})
    up = _up_lines(capsys, ['replay', str(bag)])
    assert _normalised(lines, [folder]) == _normalised(up, [])
    assert 'serial_bridge' not in [n.kwargs['name'] for n in nodes]


@pytest.mark.parametrize('args, words', [
    ({'mode': 'sim', 'map_file': '/maps/x.yaml'}, 'pose.map_file is set by mode'),
    ({'mode': 'robot'}, 'robot mode needs the car map and road graph'),
    ({'mode': 'replay'}, 'replay mode needs bag:=PATH'),
    ({'mode': 'sim', 'camera_topic': '/camera/camera/color/image_raw'}, 'camera_topic:='),
    ({'mode': 'sim', 'namespace': '1car'}, 'namespace'),
])
def test_the_launch_file_refuses_what_up_refuses(args, words, monkeypatch, tmp_path):
    """Locked settings, missing maps and a bad namespace stop the launch in one line."""
    launch = test_bringup._launch_module(monkeypatch)
    with pytest.raises(RuntimeError, match=re.escape(words)):
        launch._mode_nodes(args, str(tmp_path))
