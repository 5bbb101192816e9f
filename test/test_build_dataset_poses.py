"""build-dataset takes the car's pose from every message kind a real recording carries it in.

The same drive along env1's south corridor is written with its pose as PoseStamped (the
project's own /localization/pose), PoseWithCovarianceStamped (AMCL's /amcl_pose), Odometry
(/odom) and TF (map -> odom -> base_footprint on /tf, base_footprint -> base_link on
/tf_static, a rotated odom frame): every form gives the same maps. A topic that carries no pose
is one line and exit 2.
"""
import json
import math

import numpy as np
import pytest

from monet_ros import cli
from monet_ros.bags import messages as m
from monet_ros.bags import poses as ps
from monet_ros.bags.writer import BagWriter, WriterConfig
from monet_ros.training.shards import ShardDataset

NS = 1_000_000_000
MS = 1_000_000
DRIVE_S, CAMERA_HZ, POSE_HZ = 15.0, 4, 40
CAMERA = '/camera/camera/infra1/image_rect_raw'
# map -> odom of the TF variant: the odom frame starts somewhere else, turned by 90 deg.
MAP_TO_ODOM = (2.0, 0.5, math.pi / 2)


def _types():
    return m.typestore().types


def _stamp(ns):
    return _types()['builtin_interfaces/msg/Time'](sec=ns // NS, nanosec=ns % NS)


def _header(ns, frame):
    return _types()['std_msgs/msg/Header'](stamp=_stamp(ns), frame_id=frame)


def _quat(yaw):
    quaternion = _types()['geometry_msgs/msg/Quaternion']
    return quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))


def _pose(x, y, yaw):
    t = _types()
    return t['geometry_msgs/msg/Pose'](position=t['geometry_msgs/msg/Point'](x=x, y=y, z=0.0),
                                       orientation=_quat(yaw))


def _transform(ns, parent, child, x, y, yaw):
    t = _types()
    tf = t['geometry_msgs/msg/Transform'](
        translation=t['geometry_msgs/msg/Vector3'](x=x, y=y, z=0.0), rotation=_quat(yaw))
    return t['geometry_msgs/msg/TransformStamped'](header=_header(ns, parent),
                                                   child_frame_id=child, transform=tf)


def _inverse(x, y, yaw):
    c, s = math.cos(yaw), math.sin(yaw)
    return (-(c * x + s * y), s * x - c * y, -yaw)


def _car(ns):
    """The car's map pose: east along y = 1 at 1 m/s from x = 3."""
    return 3.0 + (ns - NS) / NS, 1.0, 0.0


def _pose_messages(kind, ns):
    """Return [(topic, msgtype, message)] carrying the car's pose at ``ns`` as ``kind``."""
    t = _types()
    x, y, yaw = _car(ns)
    cov = np.zeros(36, dtype=np.float64)
    if kind == 'pose':
        return [('/localization/pose', m.POSE_STAMPED, m.pose_to_msg(x, y, yaw, stamp_ns=ns))]
    if kind == 'amcl':
        pwc = t['geometry_msgs/msg/PoseWithCovariance'](pose=_pose(x, y, yaw), covariance=cov)
        return [('/amcl_pose', ps.POSE_WITH_COVARIANCE_STAMPED,
                 t[ps.POSE_WITH_COVARIANCE_STAMPED](header=_header(ns, 'map'), pose=pwc))]
    if kind == 'odom':
        pwc = t['geometry_msgs/msg/PoseWithCovariance'](pose=_pose(x, y, yaw), covariance=cov)
        vec = t['geometry_msgs/msg/Vector3']
        twist = t['geometry_msgs/msg/TwistWithCovariance'](
            twist=t['geometry_msgs/msg/Twist'](linear=vec(x=1.0, y=0.0, z=0.0),
                                               angular=vec(x=0.0, y=0.0, z=0.0)),
            covariance=cov)
        odom = t[ps.ODOMETRY](header=_header(ns, 'map'), child_frame_id='base_link', pose=pwc,
                              twist=twist)
        return [('/odom', ps.ODOMETRY, odom)]
    assert kind == 'tf'
    # odom -> base_footprint = inverse(map -> odom) * (map -> base_link), base_link = footprint.
    odom_base = ps.compose(_inverse(*MAP_TO_ODOM), (x, y, yaw))
    out = [('/tf', ps.TF_MESSAGE, t[ps.TF_MESSAGE](transforms=[
        _transform(ns, 'odom', 'base_footprint', *odom_base)]))]
    if (ns - NS) % (NS // 2) == 0:  # the localiser's map -> odom, at 2 Hz
        out.append(('/tf', ps.TF_MESSAGE, t[ps.TF_MESSAGE](transforms=[
            _transform(ns, 'map', 'odom', *MAP_TO_ODOM)])))
    return out


def _write_bag(path, kind):
    with BagWriter(path, config=WriterConfig(fsync=False)) as w:
        w.add_topic(CAMERA, m.IMAGE, 'sensor')
        w.add_topic('/rc/command', m.TWIST_STAMPED, 'command')
        for topic, msgtype in {(tp, mt) for tp, mt, _ in _pose_messages(kind, NS)}:
            w.add_topic(topic, msgtype, 'sensor')
        if kind == 'tf':
            w.add_topic('/tf_static', ps.TF_MESSAGE, 'latched')
            w.write('/tf_static', NS - MS, _types()[ps.TF_MESSAGE](transforms=[
                _transform(NS - MS, 'base_footprint', 'base_link', 0.0, 0.0, 0.0)]))
        events = [(NS + k * NS // POSE_HZ, 0) for k in range(int(DRIVE_S * POSE_HZ))]
        events += [(NS + k * NS // CAMERA_HZ + MS, 1) for k in range(int(DRIVE_S * CAMERA_HZ))]
        for ns, what in sorted(events):
            if what == 0:
                for topic, _, msg in _pose_messages(kind, ns):
                    w.write(topic, ns, msg)
            else:
                frame = np.full((480, 640), (ns // MS) % 251, dtype=np.uint8)
                w.write(CAMERA, ns, m.numpy_to_image(frame, stamp_ns=ns, frame_id='camera'))
                w.write('/rc/command', ns, m.command_to_msg(0.0, 0.4, stamp_ns=ns))


def _build(tmp_path, kind, topic, extra=()):
    bag = tmp_path / f'bag_{kind}'
    _write_bag(bag, kind)
    out = tmp_path / f'ds_{kind}'
    args = ['build-dataset', str(bag), '--out', str(out), '--image-size', '32', '--world',
            'env1', '--camera-topic', CAMERA, '--pose-topic', topic, '--block-s', '1',
            '--quiet', *extra]
    return cli.main(args), out


def _read(out):
    return json.loads((out / 'manifest.json').read_text())


@pytest.fixture(scope='module')
def reference(tmp_path_factory):
    tmp = tmp_path_factory.mktemp('ref')
    rc, out = _build(tmp, 'pose', '/localization/pose')
    assert rc == 0
    return out


def _split_arrays(out):
    return {split: {k: np.asarray(v) for k, v in ShardDataset(out, split).arrays.items()}
            for split in ('train', 'val')}


@pytest.mark.slow
@pytest.mark.parametrize('kind,topic', [('amcl', '/amcl_pose'), ('odom', '/odom'),
                                        ('tf', '/tf')])
def test_every_pose_form_gives_the_same_maps(reference, tmp_path, capsys, kind, topic):
    """PoseWithCovarianceStamped, Odometry and a TF chain give the PoseStamped bag's maps."""
    rc, out = _build(tmp_path, kind, topic)
    assert rc == 0, capsys.readouterr().err
    want, got = _split_arrays(reference), _split_arrays(out)
    for split in ('train', 'val'):
        np.testing.assert_array_equal(got[split]['stamps'], want[split]['stamps'])
        diff = np.abs(got[split]['maps'].astype(int) - want[split]['maps'].astype(int))
        assert diff.mean() < 0.5, (split, diff.mean())
    assert _read(out)['meta']['dropped'] == _read(reference)['meta']['dropped']


def test_tf_chain_composes_a_rotated_odom_frame():
    """map -> odom (turned 90 deg) then odom -> base_footprint -> base_link is the map pose."""
    source = ps.PoseSource(ps.TF_MESSAGE, topic='/tf')
    t = _types()
    static = t[ps.TF_MESSAGE](transforms=[_transform(0, 'base_footprint', '/base_link',
                                                     0.1, 0.0, 0.0)])
    assert source.poses(static, static=True) == []
    odom_base = ps.compose(_inverse(*MAP_TO_ODOM), (5.0, 1.0, 0.3))
    first = t[ps.TF_MESSAGE](transforms=[_transform(NS, 'odom', 'base_footprint', *odom_base)])
    assert source.poses(first) == []  # map -> odom not seen yet
    odom = t[ps.TF_MESSAGE](transforms=[_transform(2 * NS, 'map', 'odom', *MAP_TO_ODOM)])
    (x, y, yaw, stamp), = source.poses(odom)
    assert stamp == 2 * NS
    assert (x, y, yaw) == pytest.approx((5.0 + 0.1 * math.cos(0.3), 1.0 + 0.1 * math.sin(0.3),
                                         0.3), abs=1e-9)


@pytest.mark.slow
def test_a_topic_without_a_pose_or_chain_is_one_line(tmp_path, capsys):
    """A String pose topic, or a TF tree without map -> base_link, is refused in one line."""
    rc, out = _build(tmp_path, 'tf', '/tf', ('-o', 'topics.map_frame=earth'))
    err = capsys.readouterr().err
    assert rc == 2 and not out.exists()
    assert err.count('\n') == 1 and 'no transform chain earth -> base_link' in err
    assert 'base_footprint' in err and 'Traceback' not in err
    rc, out = _build(tmp_path, 'pose', '/rc/command')
    err = capsys.readouterr().err
    assert rc == 2 and err.count('\n') == 1
    assert 'TwistStamped, which carries no pose' in err and 'Odometry' in err
