"""The flight recorder's core without ROS: ring bounds, trigger rules, merging, snapshot bags.

bags/flight_recorder.py and bags/snapshots.py (docs/flight_recorder.md): every message is fed as
raw CDR with a receive time, as the node feeds it; snapshots are written by the core's writer
thread into tmp_path and read back with the project's reader and `monet-ros snapshots`.
"""
import dataclasses
import math

import numpy as np
import pytest

from monet_ros import topics
from monet_ros.bags import messages as m
from monet_ros.bags import snapshots as fmt
from monet_ros.bags.cli_snapshots import format_line
from monet_ros.bags.flight_recorder import (EntropyRule, Entry, FlightRecorder,
                                            FlightRecorderConfig, handover, RingBuffer)
from monet_ros.bags.reader import open_bag

S = 1_000_000_000
T0 = 1_700_000_000 * S      # an epoch time, so snapshot names are real dates


def _bool(value):
    return m.serialize(m.typestore().types['std_msgs/msg/Bool'](data=value))


def _string(text):
    return m.serialize(m.string_to_msg(text))


def _entropy(value):
    return m.serialize(m.float32_to_msg(value))


def _image(t_ns):
    return m.serialize(m.numpy_to_image(np.zeros((48, 64), np.uint8), stamp_ns=t_ns,
                                        frame_id='camera'))


def _diag(stops, hardware_id='/controller'):
    status = m.Status(name='controller', hardware_id=hardware_id,
                      values=(('obstacle_stops', str(stops)),))
    return m.serialize(m.diagnostics_to_msg([status], stamp_ns=T0))


TYPES = {topics.CAMERA: 'sensor_msgs/msg/Image', topics.ENTROPY: 'std_msgs/msg/Float32',
         topics.HYBRID_SOURCE: 'std_msgs/msg/String', topics.VEHICLE_MODE: 'std_msgs/msg/String',
         topics.ARM: 'std_msgs/msg/Bool', topics.SIM_COLLISION: 'std_msgs/msg/Bool',
         topics.MODEL_SHA256: 'std_msgs/msg/String',
         topics.DIAGNOSTICS: 'diagnostic_msgs/msg/DiagnosticArray'}


class Stream:
    """Feeds a FlightRecorder at a given time; camera frames every 0.1 s in between."""

    def __init__(self, tmp_path, **overrides):
        values = dict(output_dir=str(tmp_path / 'snapshots'), before_s=2.0, after_s=1.0,
                      max_window_s=5.0, fsync=False, max_pending=20)
        values.update(overrides)
        self.config = FlightRecorderConfig(**values)
        self.rec = FlightRecorder(self.config)
        self.t = T0

    def send(self, topic, raw, t=None):
        self.t = self.t if t is None else t
        return self.rec.on_message(topic, TYPES[topic], raw, self.t)

    def run_until(self, t_end, step=S // 10):
        while self.t + step <= t_end:
            self.t += step
            self.send(topics.CAMERA, _image(self.t))

    def close(self):
        assert self.rec.close(self.t + 60 * S, timeout=30.0)
        return fmt.list_snapshots(self.config.output_dir)


def test_ring_buffer_drops_the_oldest_past_bytes_or_seconds():
    ring = RingBuffer(max_bytes=100, keep_ns=2 * S)
    for k in range(10):
        ring.append(Entry('scan', 't', k * S // 2, b'x' * 10))
    # 2 s of 0.5 s steps keeps 5 entries (t = 2.5 .. 4.5 s) of 10 bytes.
    assert len(ring) == 5 and ring.bytes == 50
    assert [e.t_ns for e in ring.since(0)] == [k * S // 2 for k in range(5, 10)]
    ring.append(Entry('camera', 't', 5 * S, b'y' * 80))
    assert ring.bytes <= 100 and ring.since(0)[-1].topic == 'camera'
    ring.clear()
    assert len(ring) == 0 and ring.bytes == 0


def test_entropy_rule_fires_once_per_excursion_after_the_hold():
    rule = EntropyRule(1.0, 0.5)
    assert rule.update(1.2, 0) is None
    assert rule.update(1.3, S // 4) is None
    fired = rule.update(1.31, S // 2)
    assert fired.kind == 'entropy' and fired.detail == 'entropy 1.31 above 1.00 for 0.50 s'
    assert rule.update(1.4, S) is None                   # still the same excursion
    assert rule.update(0.9, 2 * S) is None               # re-armed
    assert rule.update(float('nan'), 3 * S) is None      # non-finite counts as above
    assert rule.update(1.1, 4 * S).kind == 'entropy'
    # A dip below the threshold restarts the hold.
    rule = EntropyRule(1.0, 0.5)
    for t, value in ((0, 1.5), (S // 4, 0.5), (S // 2, 1.5)):
        assert rule.update(value, t) is None


def test_handover_is_the_source_leaving_monet():
    assert handover(None, 'controller: entropy', 0) is None
    assert handover('none: waiting', 'monet: ready', 0) is None
    assert handover('controller: entropy', 'monet: handback', 0) is None
    fired = handover('monet: ready', 'controller: entropy 1.3 above 1.1', 7)
    assert fired.kind == 'handover' and fired.t_ns == 7
    assert fired.detail == 'monet -> controller: entropy 1.3 above 1.1'
    assert handover('monet: ready', 'none: controller silent', 0).kind == 'handover'


def test_each_rule_through_the_stream_and_the_snapshot_format(tmp_path):
    """One snapshot per trigger kind, each named, keyed and listed as the format says."""
    s = Stream(tmp_path)
    s.send(topics.MODEL_SHA256, _string('ab' * 32))
    s.send(topics.HYBRID_SOURCE, _string('monet: confident'))
    s.send(topics.VEHICLE_MODE, _string('armed'))
    s.send(topics.ARM, _bool(True))
    s.send(topics.SIM_COLLISION, _bool(False))
    s.send(topics.DIAGNOSTICS, _diag(0))
    s.send(topics.DIAGNOSTICS, _diag(5, hardware_id='/car2/controller'))   # another car's
    s.run_until(T0 + 3 * S)
    plan = [(topics.HYBRID_SOURCE, _string('controller: entropy high'), 'handover'),
            (topics.VEHICLE_MODE, _string('rc_override'), 'rc_override'),
            (topics.ARM, _bool(False), 'disarm'),
            (topics.SIM_COLLISION, _bool(True), 'collision'),
            (topics.DIAGNOSTICS, _diag(2), 'ttc_stop')]
    fired_at = {}
    for topic, raw, kind in plan:
        fired = s.send(topic, raw, s.t + S // 20)
        assert [f.kind for f in fired] == [kind]
        fired_at[kind] = s.t
        if kind == 'rc_override':    # given back at once (a longer override: the next test)
            s.send(topics.VEHICLE_MODE, _string('armed'), s.t)
        s.run_until(s.t + 3 * S)     # past after_s: the next trigger opens a new window
    manual = s.rec.trigger('manual', s.t, 'by hand')
    fired_at['manual'] = manual.t_ns
    s.run_until(s.t + 3 * S)
    for k in range(12):              # 1.2 s above 1.2 nats: one entropy trigger
        s.send(topics.ENTROPY, _entropy(1.5), s.t + S // 10)
    s.run_until(s.t + 3 * S)
    infos = s.close()
    assert [i.problem for i in infos] == [''] * 7
    assert sorted(i.triggers[0] for i in infos) == sorted(fmt.TRIGGERS)
    stats = s.rec.stats()
    assert stats['snapshots'] == 7 and stats['dropped'] == 0
    assert all(stats[f'triggers_{k}'] == 1 for k in fmt.TRIGGERS)
    for info in infos:
        kind = info.triggers[0]
        custom = fmt.read_custom_data(info.path)
        assert set(custom) == set(fmt.KEYS)
        t = int(custom[fmt.TRIGGER_TIME_NS])
        if kind != 'entropy':
            assert t == fired_at[kind]
        assert info.path.name == fmt.snapshot_name(t, kind, int(info.path.name[-3:]))
        assert info.path.name.startswith(fmt.utc_text(t)) and f'_{kind}_' in info.path.name
        assert custom[fmt.MODEL_SHA256] == 'ab' * 32 and custom[fmt.TRIGGERS_KEY] == kind
        assert (float(custom[fmt.BEFORE_S]), float(custom[fmt.AFTER_S])) == (2.0, 1.0)
        assert custom[fmt.DETAIL] and '\n' not in custom[fmt.DETAIL]
        with open_bag(info.path) as bag:
            assert bag.storage == 'mcap'
            # Root-namespace names; the camera frames of [t - 2 s, t + 1 s] at 10 Hz.
            assert '/camera/image_raw' in bag.topics and '/monet/model_sha256' in bag.topics
            frames = [msg.stamp_ns for msg in bag.messages('/camera/image_raw')]
            assert min(frames) >= t - 2 * S and max(frames) <= t + S
            # (No frames came while the entropy samples did.)
            assert kind == 'entropy' or 28 <= len(frames) <= 31, (kind, len(frames))
            # The latched state the window began in: the model hash at the window's start.
            sha = list(bag.messages('/monet/model_sha256'))
            assert len(sha) == 1 and bag.deserialize(sha[0]).data == 'ab' * 32
        line = format_line(info)
        assert kind in line and 'model abababababab' in line and ' 3.0 s' in line
    entropy = [i for i in infos if i.triggers == ('entropy',)][0]
    assert entropy.detail.startswith('entropy 1.50 above 1.20 for 0.')


def test_a_trigger_in_an_open_window_extends_it_up_to_max_window(tmp_path):
    s = Stream(tmp_path, before_s=1.0, after_s=1.0, max_window_s=2.5)
    s.send(topics.HYBRID_SOURCE, _string('monet: ok'))
    s.run_until(T0 + 2 * S)
    s.send(topics.HYBRID_SOURCE, _string('controller: ttc'), s.t)
    first = s.t
    s.send(topics.HYBRID_SOURCE, _string('monet: handback'), s.t + S // 2)
    s.run_until(first + S * 8 // 10)
    s.send(topics.VEHICLE_MODE, _string('rc_override'), s.t)          # merged
    s.run_until(first + S * 16 // 10)
    s.send(topics.HYBRID_SOURCE, _string('controller: entropy'), s.t)  # merged, capped
    s.run_until(first + 6 * S)
    infos = s.close()
    assert len(infos) == 1, [i.path.name for i in infos]
    info = infos[0]
    assert info.triggers == ('handover', 'rc_override', 'handover')
    assert info.path.name.endswith('_handover_001')
    assert info.after_s == pytest.approx(2.5) and info.duration_s == pytest.approx(3.5)
    with open_bag(info.path) as bag:
        assert bag.end_ns <= first + int(2.5 * S)


def test_a_trigger_soon_after_a_snapshot_starts_where_it_ended(tmp_path):
    """A trigger 2 s after a window closed (before_s 2, after_s 1): the second snapshot starts
    just after the first ended, so no message is in both; its before_s says how much it has.
    The board mode it began in is still at its start."""
    s = Stream(tmp_path)
    s.send(topics.VEHICLE_MODE, _string('armed'))
    s.run_until(T0 + 3 * S)
    s.send(topics.VEHICLE_MODE, _string('rc_override'), s.t)
    first = s.t
    s.send(topics.VEHICLE_MODE, _string('armed'), s.t + S // 5)
    s.run_until(first + 2 * S)
    s.send(topics.VEHICLE_MODE, _string('rc_override'), s.t)
    second = s.t
    s.run_until(second + 3 * S)
    infos = s.close()
    assert [i.triggers for i in infos] == [('rc_override',), ('rc_override',)]
    with open_bag(infos[0].path) as a, open_bag(infos[1].path) as b:
        stamps_a = [(m.topic, m.stamp_ns) for m in a.messages()]
        stamps_b = [(m.topic, m.stamp_ns) for m in b.messages()]
        mode_topic = topics.absolute(topics.VEHICLE_MODE)
        modes_b = [(m.stamp_ns, m.data) for m in b.messages([mode_topic])]
    end_a = max(t for _, t in stamps_a)
    assert end_a <= first + S and min(t for _, t in stamps_b) == first + S + 1
    assert not set(stamps_a) & set(stamps_b)
    assert infos[1].before_s == pytest.approx((second - first - S - 1) / S)
    assert modes_b[0][0] == first + S + 1 and b'armed' in bytes(modes_b[0][1])


def test_an_rc_override_window_lasts_as_long_as_the_override(tmp_path):
    """after_s 1, an override of 3 s: the snapshot runs to 1 s after the mode went back to
    armed, so every frame the person drove is in it; max_window_s still caps it."""
    s = Stream(tmp_path, max_window_s=10.0)
    s.send(topics.VEHICLE_MODE, _string('armed'))
    s.run_until(T0 + 3 * S)
    s.send(topics.VEHICLE_MODE, _string('rc_override'), s.t)
    start = s.t
    s.run_until(start + 3 * S)
    s.send(topics.VEHICLE_MODE, _string('armed'), s.t)
    back = s.t
    s.run_until(back + 4 * S)
    s.send(topics.VEHICLE_MODE, _string('rc_override'), s.t)
    long = s.t
    s.run_until(long + 20 * S)
    infos = s.close()
    assert [i.triggers for i in infos] == [('rc_override',), ('rc_override',)]
    with open_bag(infos[0].path) as bag:
        frames = [m.stamp_ns for m in bag.messages([topics.absolute(topics.CAMERA)])]
    assert min(frames) <= start and max(frames) == back + S     # the override, and 1 s more
    assert infos[1].duration_s == pytest.approx(infos[1].before_s + 10.0)   # capped


def test_a_writer_behind_drops_whole_snapshots_and_counts_them(tmp_path):
    """Callbacks never wait: with the writer stuck, a snapshot beyond max_pending is dropped."""
    import threading
    gate = threading.Event()
    s = Stream(tmp_path, before_s=0.5, after_s=0.2, max_pending=1)
    real_write = s.rec.writer.write

    def slow_write(window):
        gate.wait(30.0)
        return real_write(window)
    s.rec.writer.write = slow_write
    s.send(topics.HYBRID_SOURCE, _string('monet: ok'))
    for k in range(3):
        s.run_until(s.t + S)
        s.send(topics.HYBRID_SOURCE, _string('controller: x'), s.t)
        s.run_until(s.t + S)
        s.send(topics.HYBRID_SOURCE, _string('monet: back'), s.t)
    s.run_until(s.t + S)
    stats = s.rec.stats()
    assert stats['triggers_handover'] == 3
    assert stats['dropped_snapshots'] >= 1
    gate.set()
    infos = s.close()
    assert len(infos) == 3 - s.rec.stats()['dropped_snapshots'] and len(infos) >= 1


def test_disabled_triggers_and_config_checks(tmp_path):
    s = Stream(tmp_path, triggers='rc_override')
    s.send(topics.HYBRID_SOURCE, _string('monet: ok'))
    assert s.send(topics.HYBRID_SOURCE, _string('controller: x'), s.t + S) == []
    assert s.rec.trigger('manual', s.t, 'by hand') is None
    assert s.close() == []
    with pytest.raises(ValueError, match='unknown trigger'):
        FlightRecorderConfig(triggers='entropy,bogus')
    with pytest.raises(ValueError, match='max_window_s'):
        FlightRecorderConfig(after_s=10.0, max_window_s=5.0)
    assert FlightRecorderConfig().trigger_set == frozenset(fmt.TRIGGERS)
    assert all(t in topics.QOS for t in FlightRecorderConfig().topic_list)


def test_the_bytes_of_a_snapshot_are_bounded(tmp_path):
    s = Stream(tmp_path, max_snapshot_mb=1.0, before_s=1.0, after_s=3.0)
    s.send(topics.HYBRID_SOURCE, _string('monet: ok'))
    s.send(topics.HYBRID_SOURCE, _string('controller: x'), s.t + S)
    big = m.serialize(m.numpy_to_image(np.zeros((480, 640), np.uint8), stamp_ns=0,
                                       frame_id='camera'))
    for k in range(8):                                    # 8 x 300 KiB > 1 MiB
        s.send(topics.CAMERA, big, s.t + S // 10)
    infos = s.close()
    assert len(infos) == 1 and infos[0].size_bytes < 1.2 * 1024 * 1024
    assert s.rec.stats()['dropped_messages'] >= 4


def test_snapshots_lists_unfinished_corrupt_and_foreign_bags(tmp_path, capsys):
    from monet_ros.bags.writer import BagWriter
    from monet_ros import cli
    s = Stream(tmp_path)
    s.send(topics.HYBRID_SOURCE, _string('monet: ok'))
    s.run_until(T0 + S)
    s.send(topics.HYBRID_SOURCE, _string('controller: x'), s.t)
    s.run_until(T0 + 4 * S)
    good = s.close()[0]
    folder = pathlib_of(s.config.output_dir)
    # Unfinished: the writer was killed before metadata.yaml.
    bag = BagWriter(folder / '20240101T000000Z_manual_001').open()
    bag.add_topic('/scan', 'std_msgs/msg/String', 'sensor')
    bag.write('/scan', 5, m.string_to_msg('x'))
    bag.flush()
    # Corrupt: metadata.yaml that is not YAML; foreign: a bag without the keys.
    bad = folder / '20240101T000001Z_collision_001'
    bad.mkdir()
    (bad / 'metadata.yaml').write_text('{{{ not yaml')
    with BagWriter(folder / 'some_bag') as other:
        other.add_topic('/scan', 'std_msgs/msg/String', 'sensor')
    infos = fmt.list_snapshots(folder)
    problems = {i.path.name: i.problem for i in infos}
    assert problems[good.path.name] == ''
    assert problems['20240101T000000Z_manual_001'].startswith('unfinished')
    assert problems['20240101T000001Z_collision_001'].startswith('corrupt')
    assert problems['some_bag'].startswith('not a snapshot')
    assert cli.main(['snapshots', str(folder)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 5 and out[-1].endswith('3 unfinished or corrupt')
    assert any('handover' in line and 'model -' in line for line in out)
    assert cli.main(['snapshots', str(tmp_path / 'nothing')]) == 1
    bag.close()


def pathlib_of(text):
    import pathlib
    return pathlib.Path(text)


def test_clear_forgets_the_buffer_and_closes_the_window(tmp_path):
    s = Stream(tmp_path)
    s.send(topics.HYBRID_SOURCE, _string('monet: ok'))
    s.run_until(T0 + S)
    s.send(topics.HYBRID_SOURCE, _string('controller: x'), s.t)
    assert s.rec.clear().startswith('cleared ')
    assert s.rec.buffer.bytes == 0
    # After the jump the source is unknown again: no hand-over from the old timeline.
    assert s.send(topics.HYBRID_SOURCE, _string('none: x'), T0) == []
    assert len(s.close()) == 1


def test_config_fields_are_documented_parameters():
    for f in dataclasses.fields(FlightRecorderConfig):
        assert f.metadata['description'], f.name
    assert math.isfinite(FlightRecorderConfig().before_s)


def test_up_starts_it_only_when_asked_last_with_its_folder(tmp_path):
    """`up sim --flight-recorder DIR` appends the node with output_dir DIR; plain `up` has none."""
    from monet_ros.bringup.specs import stack_plan
    plain = stack_plan('sim', map_dir=str(tmp_path / 'maps'))
    assert 'flight_recorder' not in [p.name for p in plain.nodes]
    plan = stack_plan('sim', hybrid=True, map_dir=str(tmp_path / 'maps'),
                      flight_recorder=str(tmp_path / 'snaps'))
    assert plan.nodes[-1].name == 'flight_recorder'
    assert plan.nodes[-1].values == {'output_dir': str(tmp_path / 'snaps')}
