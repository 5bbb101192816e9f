"""The fast camera renderer draws exactly the frames of the plain per-pixel one (issue 23).

monet_ros/sim/camera.py tabulates the floor and ceiling and paints walls and boxes per column;
datasets, goldens and tests depend on its exact pixels, so every frame here must match, byte for
byte, the SHA-256 digest of the frame the earlier per-pixel renderer drew for the same world,
config, seed and pose sequence (with noise and brightness jitter, the noise stream too). The
digests were computed with that renderer (numpy 2.4, x86-64). A mismatch means the pixels
changed: re-deriving the digests is a deliberate change of every recorded frame. Timing is
measured by tools/bench_camera_render.py, not asserted here.
"""
import hashlib

import numpy as np
import pytest

from monet_ros.sim.camera import Camera, CameraConfig
from monet_ros.sim.world import load_world

WORLDS = {
    'env1': ('env1', 0),
    'env1_boxes': ('tools/reference_worlds/env1_boxes.yaml', 53),
}
# Collision-free vehicle poses (x, y, yaw): along the first corridor, facing boxes, into a turn.
POSES = {
    'env1': [(3.15, 1.0, 0.01), (6.03, 0.66, -0.38), (8.14, 1.4, -1.49), (1.3, 5.6, 1.9)],
    'env1_boxes': [(3.15, 1.0, 0.01), (8.94, 1.3, 3.64), (8.55, 1.73, 2.92),
                   (15.38, 1.41, 0.02)],
}
NOISY = CameraConfig(noise_std=4.0, brightness_jitter=0.2, seed=3)
FLAT = CameraConfig(texture=False, brightness_gain=0.8, brightness_offset=5.0)
DIGESTS = {
    'env1': {
        'default': ['dbb120fd01fbdd1544a65b3ac5b3e6da7e2743ad1bf9492e30b06c1d09b4a865',
                    '964034408f8897c211aa9f87854a12db98c598d079c2ac60fdce3a9a197dc08b',
                    '9d12e01484362872473a7539f5a8ae98b951ac5d7670c870a0bced34b4ebe60e',
                    'd5cb82fb1a5421c3c0020029b4608768d89db0f646d760b67bfc7a7c8f5a9438'],
        'noisy': ['b7bf319214ced0d1c4c5a56fb94930b1408ca8b7307c4c870010e8bd3044d438',
                  'b9e883838637a1e89a8e3bc1be5e55b61a1b5d71d0412f3ee4be6ca64b062144'],
        'flat': ['54c8e466e8f38e8bbdd59619d0e2f08ef480be210f5081157bd6bfdd52cc31ff'],
    },
    'env1_boxes': {
        'default': ['974b40af1133cf824cd68f28fde73c9b90e70976ad3a8b7e83ff2c8a26311fb7',
                    'e6ebc5fafb7856e72407cf479dba9bbbe40f2f140df30d83f6f43a5cc7643a61',
                    '667768b5b109159cd582de6c351be3ee2c4bca7d0d40ca1938322f77e7c49796',
                    '8eeaa509a259d244c8b619b23dc69e9900e41bc9e1c05d4c8dd586ef893fa4d3'],
        'noisy': ['134a579b8a511d6056ad1c5102b6e613dc954325dd968ad58d2c970961a96de3',
                  'c113c19f599aa200c48771468770aedec0b6eb643ec5b804c5b45e38f4942cf6'],
        'flat': ['ade5ba376538003cdadc1827190c11ee47d389a636475ac19082c7962ccdb01e'],
    },
}


def digests(camera, poses):
    frames = [camera.render(pose) for pose in poses]
    for frame in frames:
        assert frame.shape == (camera.cfg.height, camera.cfg.width)
        assert frame.dtype == np.uint8
    return [hashlib.sha256(frame.tobytes()).hexdigest() for frame in frames]


@pytest.mark.parametrize('world_key', sorted(WORLDS))
def test_frames_match_the_per_pixel_renderer_byte_for_byte(world_key):
    world = load_world(*WORLDS[world_key])
    poses, expected = POSES[world_key], DIGESTS[world_key]
    assert not any(world.collides(pose) for pose in poses)
    assert digests(Camera(world), poses) == expected['default']
    # Jitter and noise are drawn per frame in order: two frames check the stream as well.
    noisy = Camera(world, NOISY)
    assert digests(noisy, poses[:2]) == expected['noisy']
    assert noisy._rng.bit_generator.state != Camera(world, NOISY)._rng.bit_generator.state
    assert digests(Camera(world, FLAT), poses[1:2]) == expected['flat']


def test_the_renderer_keeps_no_state_between_frames():
    # Rendering in another order (and twice) gives the same frames: only the noise stream moves.
    world = load_world(*WORLDS['env1_boxes'])
    camera = Camera(world)
    poses = POSES['env1_boxes']
    shuffled = [poses[2], poses[0], poses[3], poses[1], poses[2]]
    by_pose = dict(zip(poses, DIGESTS['env1_boxes']['default']))
    assert digests(camera, shuffled) == [by_pose[p] for p in shuffled]
