"""collect: the recorded bag (topics, types, rates, QoS, stamps), determinism, routes, CLI."""
import hashlib
import pathlib

import numpy as np
import pytest
from rosbags.interfaces import QosReliability
import yaml

from monet_ros import cli, configio
from monet_ros.bags import messages as m
from monet_ros.bags.reader import open_bag
from monet_ros.sim import collect as col
from monet_ros.sim.world import load_world

ROOT = pathlib.Path(__file__).resolve().parents[1]
NS = 1_000_000_000
SECONDS = 6.0


def _cfg(seconds, **over):
    return col.load_collect_config(overrides={'minutes': seconds / 60.0, 'fsync': False,
                                              **over})


@pytest.fixture(scope='module')
def recording(tmp_path_factory):
    out = tmp_path_factory.mktemp('collect') / 'bag'
    cfg = _cfg(SECONDS, seed=5)
    summary = col.collect(cfg, out)
    print(f'collect: {summary.frames} frames in {summary.wall_s:.2f} s wall = '
          f'{summary.frames_per_wall_s:.1f} frames/s, {summary.bag_bytes / 1e6:.1f} MB')
    return out, cfg, summary


def _messages(path, topics=None):
    with open_bag(path) as bag:
        return [(msg.topic, msg.stamp_ns, msg.data) for msg in bag.messages(topics)]


@pytest.mark.slow
def test_bag_topics_types_counts_and_qos(recording):
    """Every topic with its type, a count fitting its rate, and its offered QoS recorded."""
    out, cfg, summary = recording
    frames = int(round(SECONDS * 12))
    assert summary.frames == frames and summary.complete
    with open_bag(out) as bag:
        assert bag.storage == 'mcap' and bag.complete
        topics = bag.topics
        expect = {'/camera/image_raw': m.IMAGE, '/scan': m.LASER_SCAN,
                  '/localization/pose': m.POSE_STAMPED, '/topology_map': m.IMAGE,
                  '/rc/command': m.TWIST_STAMPED, '/sim/task': m.STRING,
                  '/sim/perturbing': 'std_msgs/msg/Bool'}
        assert {k: t.msgtype for k, t in topics.items()} == expect
        for name in ('/camera/image_raw', '/topology_map', '/rc/command', '/sim/task',
                     '/sim/perturbing'):
            assert topics[name].count == frames, name
        # 40 Hz over 6 s; a re-plan may shift the scan phase by one tick.
        assert abs(topics['/scan'].count - 40 * SECONDS) <= 1 + summary.goals
        assert topics['/localization/pose'].count == topics['/scan'].count
        for t in topics.values():
            assert t.qos, f'{t.name} has no offered QoS'
        assert topics['/camera/image_raw'].qos[0].reliability == QosReliability.BEST_EFFORT
        assert topics['/rc/command'].qos[0].reliability == QosReliability.RELIABLE
        assert bag.end_ns - bag.start_ns <= SECONDS * NS
    meta = yaml.safe_load((out / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['version'] == 9 and meta['storage_identifier'] == 'mcap'


def test_messages_are_what_the_car_records(recording):
    """Images, stamps (sim time, header = bag), frames, commands and poses are well formed."""
    out, cfg, summary = recording
    world = load_world(cfg.world, cfg.seed)
    cams, scans, poses = [], [], []
    for topic, stamp, raw in _messages(out):
        msgtype = {'/camera/image_raw': m.IMAGE, '/topology_map': m.IMAGE,
                   '/rc/command': m.TWIST_STAMPED, '/localization/pose': m.POSE_STAMPED,
                   '/scan': m.LASER_SCAN}.get(topic)
        if msgtype is None:
            continue
        msg = m.deserialize(raw, msgtype)
        assert m.time_to_ns(msg.header.stamp) == stamp, topic
        if topic == '/camera/image_raw':
            assert m.image_to_numpy(msg, encoding='mono8', height=480, width=640).std() > 5
            assert msg.header.frame_id == 'camera'
            cams.append(stamp)
        elif topic == '/topology_map':
            pixels = m.image_to_numpy(msg, encoding='rgb8', height=64, width=64)
            assert (pixels[..., 0] > 200).any() and (pixels[..., 1] > 200).any()  # route, ego
        elif topic == '/rc/command':
            steering, throttle, _ = m.msg_to_command(msg)
            assert -1 <= steering <= 1 and 0 < throttle <= 1
        elif topic == '/localization/pose':
            x, y, _, _ = m.msg_to_pose(msg)
            assert msg.header.frame_id == 'map'
            poses.append((x, y))
        else:
            ranges, geometry, _ = m.msg_to_scan(msg)
            assert ranges.size == 1081 and msg.header.frame_id == 'laser'
            scans.append(stamp)
    # Camera frames every 1/12 s of sim time from 0 (no collision, so no gap).
    assert summary.collisions == 0
    np.testing.assert_allclose(np.diff(cams), NS / 12, atol=1)
    assert cams[0] == 0
    assert np.all(world.is_free(np.array(poses)))
    travelled = np.sum(np.hypot(*np.diff(np.array(poses), axis=0).T))
    assert 2.0 < travelled < 1.5 * SECONDS


def test_recording_file_reproduces_the_config(recording, tmp_path):
    """collect.yaml beside metadata.yaml holds world, seed, the resolved config and a summary."""
    out, cfg, summary = recording
    data = yaml.safe_load((out / col.RECORDING_FILE).read_text())
    assert data['world']['name'] == 'env1' and data['world']['seed'] == 5
    world_file = pathlib.Path(data['world']['file'])
    assert world_file.name == 'env1.yaml'
    assert data['world']['sha256'] == hashlib.sha256(world_file.read_bytes()).hexdigest()
    assert data['summary']['frames'] == summary.frames and data['summary']['complete']
    again = col.load_collect_config(out / col.RECORDING_FILE)
    assert configio.to_dict(again) == configio.to_dict(cfg)


@pytest.mark.slow
def test_seeded_determinism(tmp_path):
    """The same seed records the same bytes; another seed records something else."""
    runs = {}
    for name, seed in (('a', 11), ('b', 11), ('c', 12)):
        col.collect(_cfg(1.5, seed=seed), tmp_path / name)
        runs[name] = _messages(tmp_path / name)
    assert len(runs['a']) == len(runs['b']) > 0
    assert runs['a'] == runs['b']
    assert runs['a'] != runs['c']


def test_goal_chain_routes(tmp_path):
    """Legs >= min_leg_m, no dead-end goals, no U-turn; advancing keeps the route ahead."""
    world = load_world('env1')
    graph = world.road_graph()
    degree = np.bincount(graph.edges.ravel(), minlength=graph.num_nodes)
    for seed in range(4):
        chain = col.GoalChain(graph, np.random.default_rng(seed), min_leg_m=8.0,
                              horizon_m=40.0)
        pose = world.spawn_pose(sorted(world.spawns)[seed])
        route = chain.start(pose)
        for _ in range(5):
            assert all(degree[g] >= 2 for g in chain.goals)
            assert route.length - chain.goal_s[0] >= 40.0
            assert np.all(np.diff(chain.goal_s) >= 8.0 - 1e-9)
            d = np.diff(route.points, axis=0)
            d = d / np.hypot(*d.T)[:, None]
            assert np.all(np.einsum('ij,ij->i', d[:-1], d[1:]) > -0.99), 'U-turn'
            s = chain.goal_s[0] + 1.0
            ahead = route.between(s, s + 25.0)
            route = chain.advance(route, s)
            np.testing.assert_allclose(route.between(0.0, 25.0), ahead, atol=1e-9)


@pytest.mark.slow
def test_cli_collect_sqlite3_and_refuses_existing(tmp_path, capsys):
    """--storage sqlite3 writes a readable bag; an existing --out fails clearly, untouched."""
    out = tmp_path / 'bag'
    args = ['collect', '--out', str(out), '--minutes', str(1.0 / 60), '--seed', '2',
            '--storage', 'sqlite3', '-o', 'fsync=false', '--quiet']
    assert cli.main(args) == 0
    assert 'frames/s' in capsys.readouterr().out
    with open_bag(out) as bag:
        assert bag.storage == 'sqlite3'
        assert bag.topics['/camera/image_raw'].count == 12
    before = sorted(p.name for p in out.iterdir())
    assert cli.main(args) == 2
    assert 'exists already' in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == before
    assert cli.main(['collect', '--out', str(tmp_path / 'x'), '--world', 'nowhere']) == 2
    assert 'unknown world' in capsys.readouterr().err
    assert not (tmp_path / 'x').exists()


@pytest.mark.slow
def test_interrupted_collect_leaves_a_readable_bag(tmp_path, monkeypatch):
    """A failure mid-recording still closes the bag; collect.yaml says it is incomplete."""
    calls = {'n': 0}
    original = col._Recording.frame

    def failing(self, *args, **kwargs):
        calls['n'] += 1
        if calls['n'] > 5:
            raise KeyboardInterrupt
        return original(self, *args, **kwargs)
    monkeypatch.setattr(col._Recording, 'frame', failing)
    with pytest.raises(KeyboardInterrupt):
        col.collect(_cfg(2.0), tmp_path / 'bag')
    with open_bag(tmp_path / 'bag') as bag:
        assert bag.complete and bag.topics['/camera/image_raw'].count == 5
    data = yaml.safe_load((tmp_path / 'bag' / col.RECORDING_FILE).read_text())
    assert data['summary']['complete'] is False and data['summary']['frames'] == 5


def _commands(path, topic):
    return np.array([m.msg_to_command(m.deserialize(raw, m.TWIST_STAMPED))[:2]
                     for _, _, raw in _messages(path, [topic])])


class _Veering:
    """A driver that always steers half left: the expert's labels must steer back right."""

    def act(self, obs):
        return 0.5, 0.35


@pytest.mark.slow
def test_dagger_driver_drives_and_the_expert_labels(tmp_path, monkeypatch):
    """With a driver the car executes its commands; /rc/command holds the expert's."""
    monkeypatch.setattr(col, '_driver_factory', lambda cfg: lambda car, seed: _Veering())
    over = {'seed': 3, 'driver': 'controller',
            'expert': {'perturb_rate_hz': 0.0, 'steering_noise_std': 0.0}}
    summary = col.collect(_cfg(8.0, **over), tmp_path / 'dagger')
    assert summary.driver_frames == summary.frames == 96
    driven = _commands(tmp_path / 'dagger', '/sim/driven_command')
    labels = _commands(tmp_path / 'dagger', '/rc/command')
    assert driven.shape == labels.shape == (96, 2)
    np.testing.assert_allclose(driven, [[0.5, 0.35]] * 96, atol=1e-6)
    # The expert labels the state the veering driver left it in: the way back, to the right.
    assert np.mean(labels[12:, 0]) < -0.3
    # driver_mix 1: the expert drives every leg; executed and recorded commands agree.
    summary = col.collect(_cfg(2.0, **over, driver_mix=1.0), tmp_path / 'expert')
    assert summary.driver_frames == 0
    np.testing.assert_array_equal(_commands(tmp_path / 'expert', '/sim/driven_command'),
                                  _commands(tmp_path / 'expert', '/rc/command'))


@pytest.mark.slow
def test_dagger_with_the_reference_network(tmp_path):
    """A checkpoint drives through the car's inference path; frames and counts add up."""
    from monet_ros import reference
    cfg = _cfg(2.0, seed=4, driver=str(reference.CHECKPOINT),
               expert={'perturb_rate_hz': 0.0, 'steering_noise_std': 0.0})
    summary = col.collect(cfg, tmp_path / 'bag')
    assert summary.driver_frames == summary.frames == 24
    with open_bag(tmp_path / 'bag') as bag:
        assert bag.topics['/sim/driven_command'].count == 24
    driven = _commands(tmp_path / 'bag', '/sim/driven_command')
    assert np.all(np.isfinite(driven)) and np.all(np.abs(driven) <= 1)
    data = yaml.safe_load((tmp_path / 'bag' / col.RECORDING_FILE).read_text())
    assert data['config']['driver'] == str(reference.CHECKPOINT)


def test_dagger_settings_are_checked():
    """Perturbations with a driver, 'expert' as a driver and a mix outside [0, 1] are refused."""
    with pytest.raises(ValueError, match='perturb_rate_hz: 0'):
        col.load_collect_config(overrides={'driver': 'controller'})
    with pytest.raises(ValueError, match='leave driver unset'):
        col.load_collect_config(overrides={'driver': 'expert',
                                           'expert': {'perturb_rate_hz': 0.0}})
    with pytest.raises(ValueError, match='driver_mix'):
        col.load_collect_config(overrides={'driver_mix': 1.5})


def test_bad_settings_and_yaml_defaults():
    """Bad settings name the field; config/collect.yaml states the defaults."""
    with pytest.raises(ValueError, match='minutes'):
        col.load_collect_config(overrides={'minutes': 0})
    with pytest.raises(configio.ConfigError, match='unknown key'):
        col.load_collect_config(overrides={'minute': 1})
    cfg = col.load_collect_config(ROOT / 'config' / 'collect.yaml')
    assert configio.to_dict(cfg) == configio.to_dict(col.CollectConfig())
