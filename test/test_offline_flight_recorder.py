"""monet-ros flight-record: a recorded drive through the flight recorder's core, offline.

The bags are written with the project's BagWriter, as test_build_dataset_interventions.py
writes its drives: camera and topology map at 10 Hz, MoNet's and the RC's commands,
/vehicle/mode with two RC-override episodes and nothing else that triggers, the model's hash,
and one topic the recorder does not keep (docs/flight_recorder.md, "Offline: a recorded drive
through the recorder").
"""
import json

import numpy as np
import pytest

from monet_ros import cli
from monet_ros.bags import messages as m
from monet_ros.bags import snapshots as fmt
from monet_ros.bags.flight_recorder import FlightRecorderConfig
from monet_ros.bags.offline_recorder import bag_topic, flight_record, SUMMARY_FILE
from monet_ros.bags.reader import open_bag
from monet_ros.bags.writer import BagWriter, WriterConfig

NS = 1_000_000_000
MS = 1_000_000
T0 = 1_767_225_600 * NS           # 2026-01-01 00:00:00 UTC
DURATION_S = 30
OVERRIDES = (8, 22)               # s after T0: /vehicle/mode enters rc_override (for 2 s)
SHA = 'cd' * 32
TYPES = {'camera/image_raw': (m.IMAGE, 'sensor'), 'topology_map': (m.IMAGE, 'sensor'),
         'monet/command': (m.TWIST_STAMPED, 'command'),
         'rc/command': (m.TWIST_STAMPED, 'command'),
         'vehicle/mode': (m.STRING, 'latched'), 'monet/model_sha256': (m.STRING, 'latched'),
         'sim/task': (m.STRING, 'decision')}   # not one of the recorder's topics
ARGS = ['--before-s', '2', '--after-s', '1', '-o', 'fsync=false']


def _events(duration_s=DURATION_S, overrides=OVERRIDES):
    """(bag stamp, stack topic, kind, payload) of a drive, camera at 10 Hz from T0."""
    out = []
    for k in range(duration_s * 10):
        t = T0 + k * 100 * MS
        out.append((t, 'camera/image_raw', 'image', k))
        out.append((t + 3 * MS, 'topology_map', 'map', t))
        out.append((t + 20 * MS, 'monet/command', 'command', (0.2, 0.3, t)))
        out.append((t + 40 * MS, 'sim/task', 'string', 'ST'))
    for t in range(T0, T0 + duration_s * NS, 50 * MS):
        out.append((t + 1, 'rc/command', 'command', (-0.5, 0.1, t)))
    out.append((T0 + 200 * MS, 'monet/model_sha256', 'string', SHA))
    out.append((T0 + 500 * MS, 'vehicle/mode', 'string', 'armed'))
    for s in overrides:
        out.append((T0 + s * NS, 'vehicle/mode', 'string', 'rc_override'))
        out.append((T0 + (s + 2) * NS, 'vehicle/mode', 'string', 'armed'))
    return sorted(out, key=lambda e: (e[0], e[1]))


def write_drive(path, *, storage='mcap', namespace='/', **kw):
    """Write the drive of ``_events(**kw)`` as a bag recorded in ``namespace``."""
    events = _events(**kw)
    with BagWriter(path, config=WriterConfig(storage=storage, fsync=False)) as w:
        for name in sorted({e[1] for e in events}):
            w.add_topic(bag_topic(name, namespace), *TYPES[name])
        for stamp, name, kind, payload in events:
            if kind == 'image':
                cols = ((np.arange(64) + 7 * payload) % 256).astype(np.uint8)
                msg = m.numpy_to_image(np.broadcast_to(cols, (48, 64)).copy(), stamp_ns=stamp,
                                       frame_id='camera')
            elif kind == 'map':
                msg = m.numpy_to_image(np.full((64, 64, 3), 9, np.uint8), stamp_ns=payload,
                                       frame_id='base_link')
            elif kind == 'command':
                steer, throttle, t = payload
                msg = m.command_to_msg(steer, throttle, stamp_ns=t)
            else:
                msg = m.string_to_msg(payload)
            w.write(bag_topic(name, namespace), stamp, msg)
    return path


@pytest.fixture(scope='module')
def drive(tmp_path_factory):
    """The 30 s drive as an MCAP bag in the root namespace."""
    return write_drive(tmp_path_factory.mktemp('drive') / 'drive')


def _messages(path, start=None, stop=None, skip=()):
    with open_bag(path) as bag:
        return [(x.topic, x.stamp_ns, bytes(x.data)) for x in bag.messages()
                if x.topic not in skip and (start is None or start <= x.stamp_ns <= stop)]


def test_two_overrides_make_two_snapshots_of_their_windows(drive, tmp_path, capsys):
    """Each RC override (2 s): one snapshot of [t - 2 s, t + 2 s + 1 s] (the window lasts as
    long as the override, and after_s more), named and keyed as the node's."""
    out = tmp_path / 'out'
    assert cli.main(['flight-record', str(drive), str(out), *ARGS]) == 0
    printed = capsys.readouterr()
    assert len(printed.out.splitlines()) == 1 and '2 snapshot(s) (rc_override 2)' in printed.out
    sha = [x for x in _messages(drive) if x[0] == '/monet/model_sha256']
    names = sorted(p.name for p in out.iterdir() if p.is_dir())
    assert names == [fmt.snapshot_name(T0 + s * NS, 'rc_override', k + 1)
                     for k, s in enumerate(OVERRIDES)]
    for name, s in zip(names, OVERRIDES):
        snap = out / name
        t = T0 + s * NS
        custom = fmt.read_custom_data(snap)
        assert custom[fmt.TRIGGER] == 'rc_override' and custom[fmt.TRIGGERS_KEY] == 'rc_override'
        assert int(custom[fmt.TRIGGER_TIME_NS]) == t and custom[fmt.MODEL_SHA256] == SHA
        assert (custom[fmt.BEFORE_S], custom[fmt.AFTER_S]) == ('2', '3')   # to the window's end
        assert custom[fmt.DETAIL] == 'vehicle mode armed -> rc_override'
        start, end = t - 2 * NS, t + 3 * NS
        got = _messages(snap)
        # Every kept topic's messages of the window, as recorded (bytes and receive times) ...
        want = _messages(drive, start, end, skip={'/sim/task'})
        window = [x for x in got if x[1] != start or x in want]
        assert window == want and len([x for x in want if x[0] == '/camera/image_raw']) == 51
        # ... and the latched state it began in, at its start: the model's hash of 0.2 s and
        # the board mode before the override (armed), whose own message is in the window.
        modes = [x for x in _messages(drive, 0, start - 1) if x[0] == '/vehicle/mode']
        assert sorted(x for x in got if x not in want) == [
            ('/monet/model_sha256', start, sha[0][2]), ('/vehicle/mode', start, modes[-1][2])]
        assert b'armed' in modes[-1][2]
    summary = json.loads((out / SUMMARY_FILE).read_text())
    assert summary['snapshot_count'] == 2 and summary['snapshots_by_trigger'] == {
        'rc_override': 2}
    assert summary['triggers'] == {'rc_override': 2}
    assert summary['bag_camera_frames'] == 300 and summary['kept_camera_frames'] == 102
    assert summary['kept_share_camera_frames'] == pytest.approx(102 / 300)
    assert 0 < summary['kept_share_bytes'] < 1
    assert summary['snapshot_bytes'] == sum(p.stat().st_size for p in out.rglob('*')
                                            if p.is_file() and p.name != SUMMARY_FILE)
    assert summary['bag_bytes'] == sum(p.stat().st_size for p in drive.glob('*.mcap'))
    assert summary['config']['triggers'] == FlightRecorderConfig().triggers
    assert summary['config']['before_s'] == 2.0 and summary['config']['output_dir'] == str(out)
    assert '/sim/task' not in summary['topics_kept'] and '/vehicle/mode' in summary['topics_kept']
    # monet-ros snapshots lists both.
    assert cli.main(['snapshots', str(out)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[-1] == f'2 snapshot(s) in {out}'
    assert len([line for line in lines if 'rc_override' in line and 'model cdcdcdcdcdcd' in line
                and ' 5.0 s ' in line]) == 2


def test_bad_input_is_one_line_and_status_2(drive, tmp_path, capsys):
    """No bag, an OUT that is not empty, an unknown trigger or key: one line, exit 2."""
    full = tmp_path / 'full'
    full.mkdir()
    (full / 'notes.txt').write_text('x')
    cases = [([str(tmp_path / 'nothing'), str(tmp_path / 'a')], 'no such bag'),
             ([str(drive), str(full)], 'not empty'),
             ([str(drive), str(tmp_path / 'b'), '--triggers', 'rc_override,bogus'], 'bogus'),
             ([str(drive), str(tmp_path / 'c'), '-o', 'no_such_key=1'], 'no_such_key'),
             ([str(drive), str(tmp_path / 'd'), '-o', 'output_dir=/tmp/x'], 'output_dir')]
    for argv, why in cases:
        assert cli.main(['flight-record', *argv, *ARGS]) == 2, argv
        printed = capsys.readouterr()
        assert printed.out == '' and len(printed.err.splitlines()) == 1, printed.err
        assert printed.err.startswith('monet-ros flight-record: error: ') and why in printed.err
    assert [p.name for p in full.iterdir()] == ['notes.txt']
    assert not any((tmp_path / n).exists() for n in 'abcd')


def test_sqlite3_bags_and_the_trigger_choice(tmp_path):
    """A sqlite3 bag reads alike; triggers that never fire in it write no snapshot."""
    bag = write_drive(tmp_path / 'drive', storage='sqlite3', duration_s=12, overrides=(8,))
    base = FlightRecorderConfig(before_s=2.0, after_s=1.0, fsync=False)
    summary = flight_record(bag, tmp_path / 'all', base)
    assert summary['storage'] == 'sqlite3' and summary['snapshot_count'] == 1
    assert summary['snapshots'][0]['camera_frames'] == 51
    other = FlightRecorderConfig(before_s=2.0, after_s=1.0, fsync=False,
                                 triggers='handover,entropy,disarm')
    summary = flight_record(bag, tmp_path / 'none', other)
    assert summary['snapshot_count'] == 0 and summary['kept_share_bytes'] == 0
    assert summary['triggers'] == {} and (tmp_path / 'none' / SUMMARY_FILE).is_file()
    assert [p.name for p in (tmp_path / 'none').iterdir()] == [SUMMARY_FILE]


def test_a_namespaced_recording_reads_as_the_node_in_that_namespace(tmp_path):
    """Bag topics /car1/...: read with --namespace /car1, written under root names."""
    bag = write_drive(tmp_path / 'drive', namespace='/car1', duration_s=12, overrides=(8,))
    out = tmp_path / 'car1'
    assert cli.main(['flight-record', str(bag), str(out), '--namespace', 'car1', *ARGS]) == 2
    assert cli.main(['flight-record', str(bag), str(out), '--namespace', '/car1', *ARGS]) == 0
    summary = json.loads((out / SUMMARY_FILE).read_text())
    assert summary['snapshot_count'] == 1 and summary['namespace'] == '/car1'
    assert summary['kept_share_camera_frames'] == pytest.approx(51 / 120)
    with open_bag(out / summary['snapshots'][0]['name']) as snap:
        assert '/vehicle/mode' in snap.topics and '/camera/image_raw' in snap.topics
        assert not any(t.startswith('/car1') for t in snap.topics)
    # Read as the root namespace's recorder, the bag has none of its topics.
    root = flight_record(bag, tmp_path / 'root', FlightRecorderConfig(fsync=False))
    assert root['snapshot_count'] == 0 and root['fed_messages'] == 0
