"""build-dataset --label executed: interventions as labels, snapshot triggers, their sampling.

Snapshots are written twice: with the project's BagWriter, and with the rosbags library's own
writer and typestore (a stand-in for the flight recorder), in the format bags/snapshots.py
names: a rosbag2 MCAP directory with the snapshot keys in metadata.yaml's custom_data.
"""
import json

import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import get_typestore, Stores

from monet_ros import cli
from monet_ros.bags import messages as m
from monet_ros.bags import snapshots
from monet_ros.bags.writer import BagWriter, WriterConfig
from monet_ros.training import build_dataset as bd
from monet_ros.training.shards import ShardDataset, ShardWriter

NS = 1_000_000_000
MS = 1_000_000
SMALL = {'preprocess': {'output_size': 32}, 'split': {'val_fraction': 0.0}}
# What each source commands (steering, throttle): the labels tell the sources apart.
MONET, RC, CONTROLLER = (0.2, 0.3), (-0.5, 0.1), (0.7, 0.4)
CAMERA = 'camera/image_raw'


def _k(stamp):
    """Frame number of a camera stamp (10 Hz from 1 s)."""
    return int(round((stamp - NS) / (100 * MS)))


def _events(*, hybrid):
    """(bag stamp, topic, kind, payload) of a 6 s snapshot, camera at 10 Hz from 1.0 s.

    /vehicle/mode: armed at 1.15 s (so frames 0-1 have no mode), rc_override from 3.0 s,
    armed from 4.5 s, disarmed from 6.0 s. /rc/command every 50 ms but none in (3.45, 3.8):
    the override's frames at 3.6 and 3.7 s have a stale label. MoNet commands every frame
    (header stamp = the frame's, received 20 ms later). With ``hybrid`` /hybrid/source is the
    controller from 2.0 s to 3.0 s and /controller/command runs every 50 ms.
    """
    out = []
    cam = [NS + k * 100 * MS for k in range(60)]
    for k, t in enumerate(cam):
        out.append((t, '/camera/image_raw', 'image', k))
        out.append((t + 3 * MS, '/topology_map', 'map', t + 3 * MS))
        out.append((t + 20 * MS, '/monet/command', 'command', (MONET, t)))
    for t in range(NS, 7 * NS, 50 * MS):
        if not 3_450 * MS < t < 3_800 * MS:
            out.append((t, '/rc/command', 'command', (RC, t)))
        if hybrid:
            out.append((t + 1, '/controller/command', 'command', (CONTROLLER, t)))
    for t, mode in ((1_150 * MS, 'armed'), (3_000 * MS, 'rc_override'), (4_500 * MS, 'armed'),
                    (6_000 * MS, 'disarmed')):
        out.append((t, '/vehicle/mode', 'string', mode))
    if hybrid:
        for t, text in ((900 * MS, 'monet: start'), (2_000 * MS, 'controller: entropy'),
                        (3_000 * MS, 'monet: entropy')):
            out.append((t, '/hybrid/source', 'string', text))
    return sorted(out, key=lambda e: (e[0], e[1]))


def _custom(trigger, triggers=None):
    return {snapshots.TRIGGER: trigger, snapshots.TRIGGER_TIME_NS: str(3 * NS),
            snapshots.BEFORE_S: '2.0', snapshots.AFTER_S: '4.0',
            snapshots.MODEL_SHA256: 'ab' * 32, snapshots.DETAIL: 'test',
            snapshots.TRIGGERS_KEY: triggers or trigger}


def _pixels(k):
    cols = (np.arange(640) + 7 * k) % 256
    return np.broadcast_to(cols.astype(np.uint8), (480, 640)).copy()


TOPICS = {'/camera/image_raw': (m.IMAGE, 'sensor'), '/topology_map': (m.IMAGE, 'sensor'),
          '/monet/command': (m.TWIST_STAMPED, 'command'),
          '/rc/command': (m.TWIST_STAMPED, 'command'),
          '/controller/command': (m.TWIST_STAMPED, 'command'),
          '/vehicle/mode': (m.STRING, 'latched'), '/hybrid/source': (m.STRING, 'latched')}


def write_with_bagwriter(path, events, custom):
    """The snapshot through monet_ros.bags.writer.BagWriter."""
    with BagWriter(path, config=WriterConfig(fsync=False)) as w:
        for topic in sorted({e[1] for e in events}):
            w.add_topic(topic, *TOPICS[topic])
        for key, value in custom.items():
            w.set_custom_data(key, value)
        for stamp, topic, kind, payload in events:
            if kind == 'image':
                msg = m.numpy_to_image(_pixels(payload), stamp_ns=stamp, frame_id='camera')
            elif kind == 'map':
                msg = m.numpy_to_image(np.full((64, 64, 3), 9, np.uint8), stamp_ns=payload,
                                       frame_id='base_link')
            elif kind == 'command':
                (steer, throttle), t = payload
                msg = m.command_to_msg(steer, throttle, stamp_ns=t)
            else:
                msg = m.string_to_msg(payload)
            w.write(topic, stamp, msg)
    return path


def write_with_rosbags(path, events, custom):
    """The snapshot through the rosbags library alone (its Writer, typestore and CDR)."""
    store = get_typestore(Stores.ROS2_JAZZY)
    t = store.types
    header = t['std_msgs/msg/Header']
    stamp_of = t['builtin_interfaces/msg/Time']
    vector = t['geometry_msgs/msg/Vector3']

    def head(ns, frame):
        return header(stamp=stamp_of(sec=ns // NS, nanosec=ns % NS), frame_id=frame)

    def image(pixels, ns, encoding):
        flat = np.ascontiguousarray(pixels).reshape(-1)
        return t[m.IMAGE](header=head(ns, 'camera'), height=pixels.shape[0],
                          width=pixels.shape[1], encoding=encoding, is_bigendian=0,
                          step=flat.size // pixels.shape[0], data=flat)
    writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    conns = {topic: writer.add_connection(topic, TOPICS[topic][0], typestore=store)
             for topic in sorted({e[1] for e in events})}
    for key, value in custom.items():
        writer.set_custom_data(key, value)
    for stamp, topic, kind, payload in events:
        if kind == 'image':
            msg = image(_pixels(payload), stamp, 'mono8')
        elif kind == 'map':
            msg = image(np.full((64, 64, 3), 9, np.uint8), payload, 'rgb8')
        elif kind == 'command':
            (steer, throttle), ns = payload
            msg = t[m.TWIST_STAMPED](header=head(ns, 'base_link'), twist=t[
                'geometry_msgs/msg/Twist'](linear=vector(x=throttle, y=0.0, z=0.0),
                                           angular=vector(x=0.0, y=0.0, z=steer)))
        else:
            msg = t[m.STRING](data=payload)
        writer.write(conns[topic], stamp, store.serialize_cdr(msg, TOPICS[topic][0]))
    writer.close()
    return path


def _labels(out):
    """{frame number: (action, intervention, trigger)} over both splits of a data set."""
    rows = {}
    for split in ('train', 'val'):
        ds = ShardDataset(out, split)
        for i, stamp in enumerate(np.asarray(ds.arrays['stamps'])):
            rows[_k(int(stamp))] = (tuple(np.round(ds.arrays['actions'][i], 6)),
                                    bool(ds.interventions[i]), ds.triggers[i])
    return rows


def _cfg(**label):
    return bd.load_dataset_config(overrides={**SMALL, 'label': label})


# ---- pure rules ------------------------------------------------------------------------------

def test_label_roles_follow_the_mode_and_the_hand_over():
    """RC override -> the person; armed -> MoNet, or the controller in a hand-over if asked."""
    modes = [None, 'rc_override', 'armed', 'armed', 'armed', 'disarmed', 'failsafe', 'armed']
    sources = ['monet', 'controller', 'controller', 'monet', None, 'monet', 'monet', 'none']
    assert bd.label_roles(modes, sources, 'controller') == [
        ('', 'no_mode'), ('rc', ''), ('controller', ''), ('monet', ''), ('', 'no_source'),
        ('', 'not_driven'), ('', 'not_driven'), ('monet', '')]
    assert [r for r, _ in bd.label_roles(modes, sources, 'monet')][2:5] == [
        'monet', 'monet', 'monet']
    assert bd.label_roles(modes, sources, 'drop')[2] == ('', 'handover')
    # No arbiter in the bag: MoNet drives whenever the car is armed.
    assert [r for r, _ in bd.label_roles(['armed', 'rc_override'], None, 'controller')] == [
        'monet', 'rc']


def test_folders_of_snapshots_expand_to_their_bags(tmp_path):
    """A folder that is no bag stands for its bags, in name order; a bag stays itself."""
    folder = tmp_path / 'snapshots'
    names = ['20260101T000002Z_manual_001', '20260101T000001Z_rc_override_000']
    for name in names:
        (folder / name).mkdir(parents=True)
        (folder / name / f'{name}.mcap').write_bytes(b'')
    (folder / 'notes').mkdir()
    single = folder / names[0]
    assert bd.expand_bags([folder]) == [folder / n for n in sorted(names)]
    assert bd.expand_bags([single]) == [single]
    with pytest.raises(ValueError, match='label.handover'):
        _cfg(source='executed', handover='person')


def test_shards_of_version_1_still_load(tmp_path):
    """A data set written before interventions existed reads as no interventions, no trigger."""
    with ShardWriter(tmp_path / 'ds', image_size=8) as w:
        w.append('train', image=np.zeros((8, 8), np.uint8),
                 topology_map=np.zeros((64, 64, 3), np.uint8), action=(0, 0), stamp=1)
    manifest = json.loads((tmp_path / 'ds' / 'manifest.json').read_text())
    assert manifest['version'] == 2 and manifest['trigger_names'][0] == ''
    for name in ('interventions', 'triggers'):
        (tmp_path / 'ds' / 'train' / f'{name}.npy').unlink()
    manifest.update(version=1)
    manifest.pop('trigger_names')
    (tmp_path / 'ds' / 'manifest.json').write_text(json.dumps(manifest))
    ds = ShardDataset(tmp_path / 'ds', 'train')
    assert ds.interventions.tolist() == [0] and ds.triggers.tolist() == ['']


# ---- whole snapshots -------------------------------------------------------------------------

@pytest.fixture(scope='module')
def override_snapshots(tmp_path_factory):
    """One RC-override snapshot written by each writer (the same messages)."""
    root = tmp_path_factory.mktemp('snapshots')
    events, custom = _events(hybrid=False), _custom('rc_override', 'rc_override,entropy')
    return (write_with_bagwriter(root / 'a' / '20260101T000003Z_rc_override_000', events,
                                 custom),
            write_with_rosbags(root / 'b' / '20260101T000003Z_rc_override_000', events,
                               custom))


@pytest.mark.slow
@pytest.mark.parametrize('writer', [0, 1], ids=['BagWriter', 'rosbags'])
def test_rc_override_frames_take_the_persons_command(override_snapshots, tmp_path, writer):
    """Inside the override the label is /rc/command, outside MoNet's; misses are counted."""
    bag = override_snapshots[writer]
    meta = bd.build_dataset([bag], tmp_path / 'ds', _cfg(source='executed'))
    rows = _labels(tmp_path / 'ds')
    override = {k for k in range(60) if 20 <= k < 35}
    stale = {26, 27}   # 3.6 and 3.7 s: the last RC command is 150 and 250 ms old
    assert set(rows) == set(range(2, 50)) - stale
    for k, (action, intervention, trigger) in rows.items():
        assert action == pytest.approx(RC if k in override else MONET), k
        assert intervention == (k in override)
        assert trigger == 'rc_override'
    assert meta['dropped']['no_mode'] == 2 and meta['dropped']['not_driven'] == 10
    assert meta['dropped']['stale_command'] == 2
    assert meta['counts']['train']['interventions'] == 13
    assert meta['counts']['train']['triggers'] == {'rc_override': len(rows)}
    source = meta['sources'][0]
    assert source['trigger'] == 'rc_override' and source['interventions'] == 13
    assert source['snapshot'][snapshots.TRIGGERS_KEY] == 'rc_override,entropy'


@pytest.mark.slow
def test_default_label_is_the_command_topic_with_the_trigger_kept(override_snapshots, tmp_path):
    """Without --label executed every frame keeps today's label (/rc/command), no intervention."""
    meta = bd.build_dataset([override_snapshots[1]], tmp_path / 'ds', _cfg())
    rows = _labels(tmp_path / 'ds')
    assert len(rows) == 60 - 2  # the frames of the RC gap are stale, as before
    assert all(a == pytest.approx(RC) and not i and t == 'rc_override'
               for a, i, t in rows.values())
    assert meta['counts']['train']['interventions'] == 0
    assert meta['dropped']['stale_command'] == 2 and meta['dropped']['no_mode'] == 0


@pytest.mark.slow
def test_hand_over_frames_take_the_controllers_command_when_asked(tmp_path):
    """hybrid/source = controller: MoNet's label by default, the controller's if asked, or drop."""
    bag = write_with_rosbags(tmp_path / '20260101T000002Z_handover_000',
                             _events(hybrid=True), _custom('handover'))
    handover, override = set(range(10, 20)), set(range(20, 35)) - {26, 27}
    built = {}
    for choice in ('monet', 'controller', 'drop'):
        meta = bd.build_dataset([bag], tmp_path / choice,
                                _cfg(source='executed', handover=choice))
        built[choice] = (meta, _labels(tmp_path / choice))
    rows = built['controller'][1]
    for k, (action, intervention, trigger) in rows.items():
        want = CONTROLLER if k in handover else RC if k in override else MONET
        assert action == pytest.approx(want), k
        assert intervention == (k in handover or k in override) and trigger == 'handover'
    assert all(built['monet'][1][k][0] == pytest.approx(MONET) for k in handover)
    assert built['monet'][0]['counts']['train']['interventions'] == len(override)
    assert set(built['drop'][1]) == set(rows) - handover
    assert built['drop'][0]['dropped']['handover'] == len(handover)


@pytest.mark.slow
def test_cli_reads_a_folder_of_snapshots(override_snapshots, tmp_path, capsys):
    """build-dataset FOLDER --label executed: every snapshot in it, the trigger per frame."""
    folder = override_snapshots[0].parent
    plain = tmp_path / 'plain'
    write_with_bagwriter(plain, _events(hybrid=False), {})
    out = tmp_path / 'ds'
    assert cli.main(['build-dataset', str(folder), str(plain), '--out', str(out),
                     '--label', 'executed', '--val-fraction', '0', '--image-size', '32',
                     '--quiet']) == 0
    assert 'interventions' in capsys.readouterr().out
    manifest = json.loads((out / 'manifest.json').read_text())
    assert [s['trigger'] for s in manifest['meta']['sources']] == ['rc_override', '']
    triggers = ShardDataset(out, 'train').triggers
    assert set(triggers) == {'rc_override', ''}
    assert manifest['trigger_names'][:2] == ['', 'entropy']


# ---- sampling --------------------------------------------------------------------------------

def test_intervention_weight_draws_interventions_more_often_within_each_task(tmp_path):
    """data.intervention_weight: interventions w times as likely; the task shares unchanged."""
    from test_trainer import tiny_cfg

    from monet_ros.training.trainer import Trainer, TrainingError
    rng = np.random.default_rng(0)
    n = 400
    tasks = np.where(np.arange(n) < 300, 0, 4).astype(np.int8)        # 300 ST, 100 CA
    flags = (np.arange(n) % 10 == 0)                                  # 10% interventions
    with ShardWriter(tmp_path / 'ds', image_size=64) as w:
        w.append_batch('train', images=rng.integers(0, 256, (n, 64, 64), dtype=np.uint8),
                       maps=np.zeros((n, 64, 64, 3), np.uint8), actions=np.zeros((n, 2)),
                       stamps=np.arange(n), tasks=tasks, interventions=flags)
    data = ShardDataset(tmp_path / 'ds', 'train')

    def draw(*extra):
        cfg = tiny_cfg('batch_size=10', 'max_steps=2', *extra)
        return np.asarray(Trainer(cfg, train_set=data, val_set=data,
                                  out_dir=tmp_path / 'run')._balanced(0))
    plain = draw('data.balance_tasks=true')
    weighted = draw('data.balance_tasks=true', 'data.intervention_weight=9')
    # 10% of the frames at weight 9 against 90% at 1: half of each task's draws.
    assert 0.4 < flags[weighted].mean() < 0.6 and flags[plain].mean() < 0.2
    assert 0.4 < np.mean(tasks[weighted] == 4) < 0.6  # still balanced
    unbalanced = draw('data.intervention_weight=9')
    assert 0.4 < flags[unbalanced].mean() < 0.6
    assert 0.15 < np.mean(tasks[unbalanced] == 4) < 0.35  # the set's own 25% CA
    assert np.array_equal(plain, draw('data.balance_tasks=true', 'data.intervention_weight=1'))
    with pytest.raises(ValueError, match='intervention_weight'):
        tiny_cfg('data.intervention_weight=0')
    from monet_ros.training.data import SyntheticDataset
    synthetic = SyntheticDataset(16, seed=0, image_size=64)
    cfg = tiny_cfg('batch_size=8', 'max_steps=1', 'data.intervention_weight=2')
    with pytest.raises(TrainingError, match='intervention flags'):
        Trainer(cfg, train_set=synthetic, val_set=synthetic, out_dir=tmp_path / 's').fit()


# ---- keeping only the interventions ----------------------------------------------------------

@pytest.mark.slow
def test_keep_interventions_leaves_only_the_override_frames(override_snapshots, tmp_path):
    """label.keep interventions: MoNet's frames go (not_intervention); the person's all stay."""
    meta = bd.build_dataset([override_snapshots[0]], tmp_path / 'ds',
                            _cfg(source='executed', keep='interventions'))
    rows = _labels(tmp_path / 'ds')
    override = set(range(20, 35)) - {26, 27}   # the RC gap's frames stay stale_command
    assert set(rows) == override
    assert all(a == pytest.approx(RC) and i and t == 'rc_override' for a, i, t in rows.values())
    # The frames labelled MoNet's (2-19 and 35-49); the other reasons as with keep all.
    assert meta['dropped']['not_intervention'] == 18 + 15
    assert meta['dropped']['no_mode'] == 2 and meta['dropped']['not_driven'] == 10
    assert meta['dropped']['stale_command'] == 2
    assert meta['counts']['train']['interventions'] == meta['counts']['train']['total'] == 13
    assert meta['config']['label']['keep'] == 'interventions'
    assert 'not_intervention' in bd.DROP_REASONS


def test_keep_interventions_needs_the_executed_label():
    """keep interventions with label.source command (or an unknown keep) is refused."""
    with pytest.raises(ValueError, match='label.keep interventions needs label.source executed'):
        _cfg(keep='interventions')
    with pytest.raises(ValueError, match="label.keep 'some'"):
        _cfg(source='executed', keep='some')
    assert _cfg().label.keep == 'all'
    assert _cfg(source='executed', keep='interventions').label.keep == 'interventions'


@pytest.mark.slow
def test_cli_interventions_only(override_snapshots, tmp_path, capsys):
    """--interventions-only with --label executed; without it, one error line and status 2."""
    folder = override_snapshots[0].parent
    common = ['--val-fraction', '0', '--image-size', '32', '--quiet', '--interventions-only']
    assert cli.main(['build-dataset', str(folder), '--out', str(tmp_path / 'bad'),
                     *common]) == 2
    err = capsys.readouterr().err
    assert 'label.source executed' in err and len(err.splitlines()) == 1
    assert not (tmp_path / 'bad').exists()
    out = tmp_path / 'ds'
    assert cli.main(['build-dataset', str(folder), '--out', str(out), '--label', 'executed',
                     *common]) == 0
    assert 'not_intervention 33' in capsys.readouterr().out
    data = ShardDataset(out, 'train')
    assert len(data) == 13 and bool(np.all(data.interventions))
