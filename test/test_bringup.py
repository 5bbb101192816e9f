"""monet-ros up's supervisor: command lines per mode, and how a run ends and is reported."""
import io
import sys

import pytest

from monet_ros import bringup


def _spec(name, code, finite=False):
    return bringup.NodeSpec(name=name, cmd=[sys.executable, '-c', code], finite=finite)


SLEEPER = 'import time\nwhile True: time.sleep(0.1)'


def test_a_dying_node_stops_the_others_and_is_named():
    """When one node exits with an error, the rest are stopped and the message names it."""
    out = io.StringIO()
    specs = [_spec('alpha', SLEEPER),
             _spec('beta', 'import sys, time; time.sleep(0.5); print("model file missing");'
                           ' sys.exit(3)')]
    sup = bringup.Supervisor(specs, out=out, env={'PATH': ''})
    sup.start()
    status = sup.wait(timeout_s=30)
    text = out.getvalue()
    assert status == 1
    assert sup.ended == ('beta', 3)
    assert 'node beta exited with status 3' in text and 'model file missing' in text
    assert all(p.poll() is not None for p in sup.procs.values())


def test_finite_node_finishing_is_a_clean_end():
    """Replay reaching the end of its bag ends the run with status 0."""
    out = io.StringIO()
    sup = bringup.Supervisor([_spec('replay', 'print("done")', finite=True),
                              _spec('pose', SLEEPER)], out=out, env={})
    sup.start()
    assert sup.wait(timeout_s=30) == 0
    assert 'replay finished' in out.getvalue()
    assert all(p.poll() is not None for p in sup.procs.values())


def test_time_limit_stops_everything_even_a_node_ignoring_sigint():
    """A node that ignores SIGINT is killed after the stop timeout."""
    stubborn = ('import signal, time\nsignal.signal(signal.SIGINT, signal.SIG_IGN)\n'
                'while True: time.sleep(0.1)')
    out = io.StringIO()
    sup = bringup.Supervisor([_spec('stubborn', stubborn)], out=out, env={},
                             stop_timeout_s=1.0)
    sup.start()
    assert sup.wait(timeout_s=1.0) == 0
    assert 'killing it' in out.getvalue()
    assert sup.procs['stubborn'].poll() is not None


def test_environment_is_loopback_with_a_domain_id():
    """DDS stays on loopback; an existing domain id is kept, a missing one is chosen."""
    env = bringup.ros_environment({'ROS_DOMAIN_ID': '42'})
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST' and env['ROS_DOMAIN_ID'] == '42'
    assert 0 <= int(bringup.ros_environment({})['ROS_DOMAIN_ID']) <= 101


def test_node_specs_per_mode(tmp_path):
    """Each mode runs its nodes with their params files; replay mode has no serial bridge."""
    for name in ('sim', 'pose', 'serial_bridge', 'replay'):
        (tmp_path / f'{name}.yaml').write_text(f'{name}:\n  ros__parameters: {{}}\n')
    specs = bringup.node_specs('sim', params={'sim': {'world': 'heldout', 'seed': 3}},
                               cfg_dir=tmp_path)
    names = [s.name for s in specs]
    assert names == list(bringup.MODES['sim'])
    sim = specs[0].cmd
    assert sim[1:3] == ['-m', 'monet_ros.nodes.sim']
    assert ['--params-file', str(tmp_path / 'sim.yaml')] == sim[4:6]
    assert 'world:=heldout' in sim and 'seed:=3' in sim
    assert 'serial_bridge' not in [s.name for s in bringup.node_specs('replay', cfg_dir=tmp_path)]
    with pytest.raises(ValueError, match='serial_bridge'):
        bringup.node_specs('replay', params={'serial_bridge': {'dry_run': False}},
                           cfg_dir=tmp_path)
    with pytest.raises(ValueError, match='unknown mode'):
        bringup.node_specs('car', cfg_dir=tmp_path)


def test_parse_param():
    """node.key=value parses the value as YAML."""
    assert bringup.parse_param('sim.seed=3') == ('sim', 'seed', 3)
    assert bringup.parse_param('monet.model=/a/b.pt') == ('monet', 'model', '/a/b.pt')
    with pytest.raises(ValueError):
        bringup.parse_param('seed=3')


def test_replay_mode_plays_sensors_only_by_default(tmp_path, capsys):
    """up replay BAG passes the bag and replays camera, scan and goal unless told otherwise."""
    from monet_ros import cli
    bag = tmp_path / 'bag'
    bag.mkdir()
    assert cli.main(['up', 'replay', str(bag), '--print']) == 0
    out = capsys.readouterr().out
    replay = [line for line in out.splitlines() if line.startswith('replay:')][0]
    assert f'bag:={bag}' in replay and f'topics:={bringup.REPLAY_TOPICS}' in replay
    assert 'serial_bridge' not in out
    assert cli.main(['up', 'replay', str(bag), '--print',
                     '--param', 'replay.topics=/scan']) == 0
    assert 'topics:=/scan' in capsys.readouterr().out
    assert cli.main(['up', 'replay', str(tmp_path / 'absent')]) == 2
    assert cli.main(['up', 'replay']) == 2
