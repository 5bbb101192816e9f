"""build-dataset: frame/map/command matching, drop counts, time-block split, bad bags, car bags."""
import hashlib
import json
import math
import pathlib

import numpy as np
import pytest

from monet_ros import cli, configio
from monet_ros.bags import messages as m
from monet_ros.bags.reader import BagError
from monet_ros.bags.writer import BagWriter, WriterConfig
from monet_ros.navigation.road_graph import Route
from monet_ros.navigation.topology_map import render_topology_map
from monet_ros.sensors.preprocess import preprocess_image, PreprocessConfig, to_uint8
from monet_ros.sim.world import load_world
from monet_ros.training import build_dataset as bd
from monet_ros.training.data import TASK_NAMES
from monet_ros.training.shards import ShardDataset, ShardError

ROOT = pathlib.Path(__file__).resolve().parents[1]
NS = 1_000_000_000
MS = 1_000_000
CAMERA_HZ = 10
# Small model-input images keep the test fast; the crop and the raw size stay the car's.
SMALL = {'preprocess': {'output_size': 32}}


def _frame(k):
    """A raw 480x640 frame whose content encodes ``k`` (a gradient shifted by k)."""
    cols = (np.arange(640) + 7 * k) % 256
    return np.broadcast_to(cols.astype(np.uint8), (480, 640)).copy()


def _map(j):
    """A 64x64 rgb8 map whose red channel encodes its index ``j``."""
    out = np.zeros((64, 64, 3), np.uint8)
    out[..., 0] = j % 256
    out[..., 1] = 9
    return out


def _steer(i):
    return float(np.sin(0.05 * i))


def _write_sim_bag(path, *, seconds=12.0, with_map=True, with_task=True, gaps=True,
                   perturbed=None):
    """A sim-style bag with known gaps; returns the truth each frame should produce.

    Camera at 10 Hz from t = 1 s (header = bag stamps); maps 3 ms after each frame except the
    ones in [4.0, 4.35) s (-> no_map); commands every 20 ms from 1.3 s (frames before: none yet),
    none in [7, 7.5) s (-> 4 stale), NaN steering at 9.0 s (the frame at 9.0 s -> bad_command).
    """
    n = int(seconds * CAMERA_HZ)
    cam = [NS + k * NS // CAMERA_HZ for k in range(n)]
    cmds = []
    t = 1_300 * MS
    while t <= cam[-1] + 10 * MS:
        if not (gaps and 7_000 * MS <= t < 7_500 * MS):
            cmds.append(t)
        t += 20 * MS
    maps = [c + 3 * MS for c in cam if not (gaps and 4_000 * MS <= c < 4_350 * MS)]
    cfg = WriterConfig(fsync=False)
    with BagWriter(path, config=cfg) as w:
        w.add_topic('/camera/image_raw', m.IMAGE, 'sensor')
        w.add_topic('/rc/command', m.TWIST_STAMPED, 'command')
        if with_map:
            w.add_topic('/topology_map', m.IMAGE, 'sensor')
        if with_task:
            w.add_topic('/sim/task', m.STRING, 'decision')
        if perturbed is not None:
            w.add_topic('/sim/perturbing', 'std_msgs/msg/Bool', 'decision')
            flag = m.typestore().types['std_msgs/msg/Bool']
        events = [(s, 0, k) for k, s in enumerate(cam)] + [(s, 1, i) for i, s in enumerate(cmds)]
        if with_map:
            events += [(s, 2, j) for j, s in enumerate(maps)]
        for stamp, kind, idx in sorted(events):
            if kind == 0:
                w.write('/camera/image_raw', stamp, m.numpy_to_image(
                    _frame(idx), stamp_ns=stamp, frame_id='camera'))
                if with_task:
                    w.write('/sim/task', stamp, m.string_to_msg(TASK_NAMES[idx % 5]))
                if perturbed is not None:
                    w.write('/sim/perturbing', stamp, flag(data=idx in perturbed))
            elif kind == 1:
                steer = math.nan if gaps and stamp == 9_000 * MS else _steer(idx)
                w.write('/rc/command', stamp, m.command_to_msg(steer, 0.5, stamp_ns=stamp))
            else:
                w.write('/topology_map', stamp, m.numpy_to_image(_map(idx), stamp_ns=stamp,
                                                                 frame_id='base_link'))
    truth = []
    cmd_arr = np.array(cmds)
    map_arr = np.array(maps)
    for k, c in enumerate(cam):
        j = int(np.argmin(np.abs(map_arr - c)))
        if abs(map_arr[j] - c) > 50 * MS:
            truth.append((k, 'no_map', None))
            continue
        before = np.flatnonzero(cmd_arr <= c)
        if not len(before):
            truth.append((k, 'no_command', None))
            continue
        i = int(before[-1])
        if c - cmd_arr[i] > 100 * MS:
            truth.append((k, 'stale_command', None))
        elif gaps and cmd_arr[i] == 9_000 * MS:
            truth.append((k, 'bad_command', None))
        else:
            truth.append((k, '', (i, j)))
    return cam, truth


@pytest.fixture(scope='module')
def sim_bag(tmp_path_factory):
    path = tmp_path_factory.mktemp('bags') / 'sim'
    cam, truth = _write_sim_bag(path)
    return path, cam, truth


# ---- pure matching -------------------------------------------------------------------------

def test_match_latest_known_answers():
    """Latest at or before, ties to the last one, too old and nothing-before are told apart."""
    stamps = [10, 20, 20, 40]
    index, reason = bd.match_latest([5, 10, 25, 34, 40, 100], stamps, tolerance_ns=15)
    assert index.tolist() == [-1, 0, 2, 2, 3, -1]
    assert reason.tolist() == [1, 0, 0, 0, 0, 2]
    index, reason = bd.match_latest([1], [], 10)
    assert index.tolist() == [-1] and reason.tolist() == [1]


def test_match_nearest_and_unsorted_stamps():
    """Nearest within the tolerance (earlier on a tie), indices into the unsorted input."""
    stamps = [30, 10, 20]
    assert bd.match_nearest([9, 15, 26, 31, 50], stamps, 5).tolist() == [1, 1, 0, 0, -1]
    assert bd.match_nearest([0], [], 5).tolist() == [-1]


def test_interpolate_poses_between_and_nearest():
    """Between two poses in tolerance: interpolated (yaw across +-pi the short way)."""
    stamps = [0, 100, 1000]
    poses = [(0, 0, 3.0), (10, 2, -3.0), (20, 0, 0)]
    out, ok = bd.interpolate_poses([50, 100, 990, 500], stamps, poses, tolerance_ns=60)
    assert ok.tolist() == [True, True, True, False]
    np.testing.assert_allclose(out[0, :2], [5, 1])
    # 3.0 -> -3.0 the short way passes through pi.
    assert abs(abs(out[0, 2]) - math.pi) < 1e-9
    np.testing.assert_allclose(out[1], poses[1])
    np.testing.assert_allclose(out[2], poses[2])


def test_header_stamp_read_from_raw_cdr():
    """The header stamp read from raw bytes equals the deserialised one (LE and BE)."""
    msg = m.command_to_msg(0.1, 0.2, stamp_ns=1_700_000_000_123_456_789)
    raw = m.serialize(msg)
    assert bd.header_stamp_ns(raw) == 1_700_000_000_123_456_789
    big = m.typestore().serialize_cdr(msg, m.TWIST_STAMPED, little_endian=False)
    assert bd.header_stamp_ns(bytes(big)) == 1_700_000_000_123_456_789
    with pytest.raises(BagError, match='no CDR header'):
        bd.header_stamp_ns(b'\x00\x01\x00')


def test_split_blocks_rule():
    """Whole blocks, seeded, near the fraction, at least one block on each side."""
    blocks = {(0, k): 100 for k in range(50)}
    a = bd.split_blocks(blocks, 0.2, seed=3)
    assert a == bd.split_blocks(blocks, 0.2, seed=3)
    assert a != bd.split_blocks(blocks, 0.2, seed=4)
    assert sum(v == 'val' for v in a.values()) == 10
    # Unequal blocks: the val share of frames is within half the largest block of the target.
    rng = np.random.default_rng(0)
    uneven = {(b, k): int(rng.integers(1, 200)) for b in range(2) for k in range(20)}
    total = sum(uneven.values())
    for seed in range(5):
        split = bd.split_blocks(uneven, 0.2, seed)
        val = sum(n for k, n in uneven.items() if split[k] == 'val')
        assert abs(val - 0.2 * total) <= 0.5 * max(uneven.values())
    two = bd.split_blocks({(0, 0): 5, (0, 1): 500}, 0.2, 0)
    assert sorted(two.values()) == ['train', 'val']
    assert set(bd.split_blocks({(0, 0): 5}, 0.2, 0).values()) == {'train'}
    assert set(bd.split_blocks(blocks, 0.0, 0).values()) == {'train'}


# ---- whole data sets -----------------------------------------------------------------------

def _read_split(out, split):
    ds = ShardDataset(out, split)
    return {k: np.asarray(v) for k, v in ds.arrays.items()}


@pytest.mark.slow
def test_counts_pairing_and_provenance(sim_bag, tmp_path):
    """Frames in = out + dropped per reason; each sample holds exactly its frame, map, command."""
    path, cam, truth = sim_bag
    out = tmp_path / 'ds'
    cfg = bd.load_dataset_config(overrides={**SMALL, 'split': {'block_s': 2.0}})
    meta = bd.build_dataset([path], out, cfg)
    expected = {r: sum(1 for _, why, _ in truth if why == r) for r in bd.DROP_REASONS}
    assert expected['no_map'] == 4 and expected['no_command'] == 3
    assert expected['stale_command'] == 4 and expected['bad_command'] == 1
    assert meta['dropped'] == expected
    kept = [(k, pair) for k, why, pair in truth if not why]
    manifest = json.loads((out / 'manifest.json').read_text())
    assert manifest['meta']['frames_in'] == len(cam)
    counts = manifest['splits']
    assert counts['train']['count'] + counts['val']['count'] == len(kept)
    assert len(cam) == len(kept) + sum(expected.values())

    by_stamp = {cam[k]: (k, pair) for k, pair in kept}
    pre = PreprocessConfig(output_size=32)
    seen = 0
    for split in ('train', 'val'):
        arrays = _read_split(out, split)
        for row in range(len(arrays['stamps'])):
            k, (i, j) = by_stamp[int(arrays['stamps'][row])]
            np.testing.assert_array_equal(arrays['images'][row],
                                          to_uint8(preprocess_image(_frame(k), pre)))
            np.testing.assert_array_equal(arrays['maps'][row], _map(j))
            np.testing.assert_allclose(arrays['actions'][row], [_steer(i), 0.5], atol=1e-6)
            assert arrays['tasks'][row] == k % 5
            seen += 1
        tasks = manifest['meta']['counts'][split]['tasks']
        assert sum(tasks.values()) == counts[split]['count']
        assert tasks['LT'] == int(np.sum(arrays['tasks'] == TASK_NAMES.index('LT')))
    assert seen == len(kept)
    source = manifest['meta']['sources'][0]
    mcap = path / 'sim.mcap'
    digest = hashlib.sha256(mcap.read_bytes()).hexdigest()
    assert {'name': 'sim.mcap', 'size': mcap.stat().st_size, 'sha256': digest} in source['files']
    assert source['frames_in'] == len(cam) and source['map_source'] == 'topic'
    assert manifest['meta']['config']['split']['block_s'] == 2.0


@pytest.mark.slow
def test_time_block_split_has_no_block_on_both_sides(sim_bag, tmp_path):
    """Every time block lies wholly in train or in val; the val share is near the target."""
    path, cam, truth = sim_bag
    for seed in (0, 1):
        out = tmp_path / f'ds{seed}'
        cfg = bd.load_dataset_config(overrides={**SMALL, 'split': {'block_s': 0.5,
                                                                   'seed': seed}})
        bd.build_dataset([path], out, cfg, log=None)
        block_ns = 0.5 * NS
        blocks = {s: set((_read_split(out, s)['stamps'] - cam[0]) // block_ns)
                  for s in ('train', 'val')}
        assert blocks['train'] and blocks['val']
        assert not blocks['train'] & blocks['val']
        n_train = len(_read_split(out, 'train')['stamps'])
        n_val = len(_read_split(out, 'val')['stamps'])
        # 5 frames per block: within half a block of 20 %.
        assert abs(n_val - 0.2 * (n_train + n_val)) <= 2.5
    assert not np.array_equal(_read_split(tmp_path / 'ds0', 'val')['stamps'],
                              _read_split(tmp_path / 'ds1', 'val')['stamps'])


def _bad_copy(src, dst, mutate):
    dst.mkdir()
    for f in src.iterdir():
        (dst / f.name).write_bytes(f.read_bytes())
    mcap = dst / f'{src.name}.mcap'
    mcap.rename(dst / f'{dst.name}.mcap')
    meta = (dst / 'metadata.yaml').read_text().replace(f'{src.name}.mcap', f'{dst.name}.mcap')
    (dst / 'metadata.yaml').write_text(meta)
    data = bytearray((dst / f'{dst.name}.mcap').read_bytes())
    (dst / f'{dst.name}.mcap').write_bytes(mutate(data))
    return dst


def _flip(data):
    data[len(data) // 2] ^= 0xFF
    return bytes(data)


@pytest.mark.slow
@pytest.mark.parametrize('name, mutate, expect', [
    ('truncated', lambda d: bytes(d[:len(d) // 2]), 'truncated|ends at|declares'),
    ('flipped', _flip, 'CRC mismatch|corrupt'),
])
def test_bad_bag_fails_clearly_and_leaves_nothing(sim_bag, tmp_path, name, mutate, expect):
    """A truncated or corrupt bag: an error naming it, no output dir, no complete-looking dir."""
    good, _, _ = sim_bag
    bad = _bad_copy(good, tmp_path / name, mutate)
    out = tmp_path / 'out' / 'ds'
    cfg = bd.load_dataset_config(overrides=SMALL)
    with pytest.raises(BagError, match=expect) as info:
        bd.build_dataset([good, bad], out, cfg)
    assert str(bad) in str(info.value)
    assert not out.exists()
    leftovers = list((tmp_path / 'out').iterdir()) if (tmp_path / 'out').exists() else []
    assert not any((p / 'manifest.json').exists() for p in leftovers)
    assert leftovers == []
    # The CLI says the same in one line and exits 2.
    code = cli.main(['build-dataset', str(bad), '--out', str(out), '--image-size', '32',
                     '--quiet'])
    assert code == 2 and not out.exists()


def test_failure_while_writing_leaves_nothing(sim_bag, tmp_path, monkeypatch):
    """An error after samples were written (disk full, say) removes the partial shards."""
    path, _, _ = sim_bag
    calls = {'n': 0}
    original = bd.preprocess_image

    def failing(frame, cfg):
        calls['n'] += 1
        if calls['n'] > 30:
            raise OSError(28, 'No space left on device')
        return original(frame, cfg)
    monkeypatch.setattr(bd, 'preprocess_image', failing)
    out = tmp_path / 'out' / 'ds'
    cfg = bd.load_dataset_config(overrides={**SMALL, 'write_batch': 8})
    with pytest.raises(OSError, match='No space'):
        bd.build_dataset([path], out, cfg)
    assert calls['n'] == 31
    assert list((tmp_path / 'out').iterdir()) == []


@pytest.mark.slow
def test_perturbed_frames_are_dropped_unless_asked_to_keep(tmp_path):
    """Frames flagged on /sim/perturbing go (counted); with drop_perturbed off they stay."""
    path = tmp_path / 'flagged'
    flagged = set(range(20, 32))
    _, truth = _write_sim_bag(path, seconds=4.0, gaps=False, perturbed=flagged)
    cfg = bd.load_dataset_config(overrides=SMALL)
    meta = bd.build_dataset([path], tmp_path / 'a', cfg)
    assert meta['dropped']['perturbation'] == len(flagged)
    assert meta['dropped']['no_command'] == 3 and sum(meta['dropped'].values()) == 15
    kept = _read_split(tmp_path / 'a', 'train')['stamps'].tolist() + \
        _read_split(tmp_path / 'a', 'val')['stamps'].tolist()
    assert not {NS + k * NS // CAMERA_HZ for k in flagged} & set(kept)
    cfg = bd.load_dataset_config(overrides={**SMALL, 'drop_perturbed': False})
    meta = bd.build_dataset([path], tmp_path / 'b', cfg)
    assert meta['dropped']['perturbation'] == 0
    assert meta['counts']['train']['total'] + meta['counts']['val']['total'] == 40 - 3


def test_existing_output_is_refused(sim_bag, tmp_path):
    """An existing --out is never touched without overwrite."""
    path, _, _ = sim_bag
    out = tmp_path / 'ds'
    out.mkdir()
    (out / 'keep').write_text('x')
    with pytest.raises(ShardError, match='already exists'):
        bd.build_dataset([path], out, bd.load_dataset_config(overrides=SMALL))
    assert (out / 'keep').read_text() == 'x'


CAR_S, CAR_HZ = 15.0, 4


def _car_x(stamp):
    return 3.0 + (stamp - NS) / NS


def _write_car_bag(path):
    """A car-style bag: camera, /rc/command, /localization/pose at 40 Hz, no map, no task.

    The car drives east along env1's south corridor (y = 1) at 1 m/s from x = 3 for 15 s,
    through the T junction at x = 15; the camera runs at 4 Hz (1 ms after the poses).
    """
    cfg = WriterConfig(fsync=False)
    with BagWriter(path, config=cfg) as w:
        w.add_topic('/camera/infra1/image_rect_raw', m.IMAGE, 'sensor')
        w.add_topic('/rc/command', m.TWIST_STAMPED, 'command')
        w.add_topic('/localization/pose', m.POSE_STAMPED, 'sensor')
        events = [(NS + k * NS // 40, 0, k) for k in range(int(CAR_S * 40))]
        events += [(NS + k * NS // CAR_HZ + MS, 1, k) for k in range(int(CAR_S * CAR_HZ))]
        events += [(NS + k * NS // 50, 2, k) for k in range(int(CAR_S * 50))]
        for stamp, kind, k in sorted(events):
            if kind == 0:
                w.write('/localization/pose', stamp, m.pose_to_msg(_car_x(stamp), 1.0, 0.0,
                                                                   stamp_ns=stamp))
            elif kind == 1:
                w.write('/camera/infra1/image_rect_raw', stamp, m.numpy_to_image(
                    _frame(k), stamp_ns=stamp, frame_id='camera'))
            else:
                w.write('/rc/command', stamp, m.command_to_msg(0.0, 0.4, stamp_ns=stamp))


@pytest.mark.slow
def test_car_bag_renders_maps_from_poses(tmp_path, capsys):
    """No /topology_map and no /sim/task: maps drawn from the poses along the driven route."""
    world = load_world('env1')
    bag = tmp_path / 'car'
    _write_car_bag(bag)
    out = tmp_path / 'ds'
    args = ['build-dataset', str(bag), '--out', str(out), '--image-size', '32',
            '--camera-topic', '/camera/infra1/image_rect_raw', '--block-s', '1', '--quiet']
    assert cli.main(args) == 2
    assert 'pass --world' in capsys.readouterr().err and not out.exists()
    assert cli.main(args + ['--world', 'env1']) == 0
    assert 'frames in' in capsys.readouterr().out
    manifest = json.loads((out / 'manifest.json').read_text())
    meta = manifest['meta']
    assert meta['sources'][0]['map_source'] == 'render'
    x_end = _car_x(NS + (CAR_S * 40 - 1) * NS // 40)
    frames = [NS + k * NS // CAR_HZ + MS for k in range(int(CAR_S * CAR_HZ))]
    # The driven route ahead of the last frames is too short to draw the map's window.
    short = sum(1 for f in frames if x_end - _car_x(f) < 12.0)
    assert abs(meta['dropped']['route_ends'] - short) <= 1
    assert sum(meta['dropped'].values()) == meta['dropped']['route_ends']
    graph = world.road_graph()
    total = 0
    for split in ('train', 'val'):
        arrays = _read_split(out, split)
        assert np.all(arrays['tasks'] == -1)
        for stamp, topology_map in zip(arrays['stamps'], arrays['maps']):
            x = _car_x(int(stamp))
            # The route the car went on to drive: along the corridor to where the bag ends.
            expected = render_topology_map((x, 1.0, 0.0), graph, Route([[x, 1.0], [x_end, 1.0]]))
            diff = np.abs(topology_map.astype(int) - expected.astype(int))
            assert diff.mean() < 1.0, diff.mean()
            red = (topology_map[..., 0] > 200) & (topology_map[..., 1] < 60)
            assert red[:30].any()  # the route ahead is drawn
            total += 1
    assert abs(total - (len(frames) - short)) <= 1
    assert meta['counts']['train']['tasks']['unknown'] == manifest['splits']['train']['count']


def test_missing_topic_and_bad_settings_are_clear(sim_bag, tmp_path):
    """A missing command topic names the bag and its topics; bad settings name the field."""
    path, _, _ = sim_bag
    cfg = bd.load_dataset_config(overrides={**SMALL, 'topics': {'command': '/nope'}})
    with pytest.raises(bd.DatasetError, match=r"no command topic '/nope'.*rc/command"):
        bd.build_dataset([path], tmp_path / 'ds', cfg)
    with pytest.raises(ValueError, match='val_fraction'):
        bd.load_dataset_config(overrides={'split': {'val_fraction': 1.5}})
    with pytest.raises(configio.ConfigError, match='unknown key'):
        bd.load_dataset_config(overrides={'topic': {}})
    assert not (tmp_path / 'ds').exists()


def test_yaml_equals_defaults():
    """config/dataset.yaml states the dataclass defaults."""
    cfg = bd.load_dataset_config(ROOT / 'config' / 'dataset.yaml')
    assert configio.to_dict(cfg) == configio.to_dict(bd.DatasetConfig())
