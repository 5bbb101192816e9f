"""build-dataset reads the camera as a D435i records it, through the one camera rule.

One drive along env1's south corridor is rendered twice: by the training camera (640x480 mono8,
the simulator's own) and by a D435i colour-like camera (1280x720 at 69 deg, principal point at
the centre) recorded under realsense-ros's names, as rgb8 with its CameraInfo, and as
image_transport's jpeg ``.../image_raw/compressed``. Every form gives the training camera's
shard images within a few grey levels.
"""
import cv2
import numpy as np
import pytest

from monet_ros import cli
from monet_ros.bags import messages as m
from monet_ros.bags.writer import BagWriter, WriterConfig
from monet_ros.sensors import camera_input as ci
from monet_ros.sim.camera import Camera, CameraConfig
from monet_ros.sim.world import load_world
from monet_ros.training.shards import ShardDataset

NS = 1_000_000_000
MS = 1_000_000
DRIVE_S, CAMERA_HZ, POSE_HZ = 15.0, 2, 20
COLOUR = '/camera/camera/color/image_raw'
COLOUR_CFG = CameraConfig(width=1280, height=720, hfov_deg=69.0, horizon_row=360.0,
                          texture=False)


def _car(ns):
    return 3.0 + (ns - NS) / NS, 1.0, 0.0


def _camera_info(ns, cfg):
    t = m.typestore().types
    f = 0.5 * cfg.width / np.tan(0.5 * np.deg2rad(cfg.hfov_deg))
    roi = t['sensor_msgs/msg/RegionOfInterest'](x_offset=0, y_offset=0, height=0, width=0,
                                                do_rectify=False)
    return t[ci.CAMERA_INFO](
        header=m.header(ns, 'camera_color_optical_frame'), height=cfg.height, width=cfg.width,
        distortion_model='plumb_bob', d=np.zeros(5),
        k=np.array([f, 0, cfg.width / 2, 0, f, cfg.horizon_row, 0, 0, 1], dtype=np.float64),
        r=np.eye(3).ravel(), p=np.array([f, 0, cfg.width / 2, 0, 0, f, cfg.horizon_row, 0, 0,
                                         0, 1, 0], dtype=np.float64),
        binning_x=0, binning_y=0, roi=roi)


def _write(path, form):
    """form: 'train' (640x480 mono8), 'rgb8' (1280x720 + CameraInfo), 'jpeg' (compressed)."""
    cfg = CameraConfig(texture=False) if form == 'train' else COLOUR_CFG
    camera = Camera(load_world('env1'), cfg)
    topic = {'train': '/camera/image_raw', 'rgb8': COLOUR, 'jpeg': COLOUR + '/compressed'}[form]
    t = m.typestore().types
    with BagWriter(path, config=WriterConfig(fsync=False)) as w:
        w.add_topic(topic, ci.COMPRESSED_IMAGE if form == 'jpeg' else m.IMAGE, 'sensor')
        w.add_topic('/rc/command', m.TWIST_STAMPED, 'command')
        w.add_topic('/localization/pose', m.POSE_STAMPED, 'sensor')
        if form != 'train':
            w.add_topic(ci.camera_info_topic(topic), ci.CAMERA_INFO, 'sensor')
        events = [(NS + k * NS // POSE_HZ, 0) for k in range(int(DRIVE_S * POSE_HZ))]
        events += [(NS + k * NS // CAMERA_HZ + MS, 1) for k in range(int(DRIVE_S * CAMERA_HZ))]
        for ns, what in sorted(events):
            if what == 0:
                w.write('/localization/pose', ns, m.pose_to_msg(*_car(ns), stamp_ns=ns))
                continue
            grey = camera.render(_car(ns))
            w.write('/rc/command', ns, m.command_to_msg(0.0, 0.4, stamp_ns=ns))
            if form == 'train':
                w.write(topic, ns, m.numpy_to_image(grey, stamp_ns=ns, frame_id='camera'))
                continue
            w.write(ci.camera_info_topic(topic), ns, _camera_info(ns, cfg))
            rgb = np.ascontiguousarray(np.repeat(grey[:, :, None], 3, axis=2))
            if form == 'rgb8':
                w.write(topic, ns, m.numpy_to_image(rgb, stamp_ns=ns,
                                                    frame_id='camera_color_optical_frame'))
            else:
                jpeg = cv2.imencode('.jpg', rgb[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 90])[1]
                w.write(topic, ns, t[ci.COMPRESSED_IMAGE](
                    header=m.header(ns, 'camera_color_optical_frame'),
                    format='rgb8; jpeg compressed bgr8', data=jpeg.ravel()))
    return topic


def _images(tmp_path, form):
    bag = tmp_path / form
    topic = _write(bag, form)
    out = tmp_path / f'ds_{form}'
    assert cli.main(['build-dataset', str(bag), '--out', str(out), '--image-size', '64',
                     '--world', 'env1', '--camera-topic', topic, '--block-s', '1',
                     '--quiet']) == 0
    return {s: np.asarray(ShardDataset(out, s).arrays['images']) for s in ('train', 'val')}


@pytest.fixture(scope='module')
def trained_view(tmp_path_factory):
    return _images(tmp_path_factory.mktemp('train'), 'train')


@pytest.mark.slow
@pytest.mark.parametrize('form', ['rgb8', 'jpeg'])
def test_d435i_colour_raw_and_compressed_give_the_training_images(trained_view, tmp_path,
                                                                  form):
    """rgb8 1280x720 with CameraInfo, and its jpeg under /compressed: the same shard images."""
    got = _images(tmp_path, form)
    for split in ('train', 'val'):
        assert got[split].shape == trained_view[split].shape and got[split].shape[0] > 0
        err = np.abs(got[split].astype(int) - trained_view[split].astype(int)).mean()
        assert err < 1.0, (form, split, err)  # measured 0.08-0.09


@pytest.mark.slow
def test_a_camera_topic_that_is_no_image_is_one_line(tmp_path, capsys):
    """A camera topic of another type is refused naming it."""
    bag = tmp_path / 'train'
    _write(bag, 'train')
    rc = cli.main(['build-dataset', str(bag), '--out', str(tmp_path / 'o'), '--world', 'env1',
                   '--camera-topic', '/rc/command', '--quiet'])
    err = capsys.readouterr().err
    assert rc == 2 and err.count('\n') == 1
    assert 'camera topic /rc/command is geometry_msgs/msg/TwistStamped, not an Image' in err
