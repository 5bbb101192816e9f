"""The camera rule straight to the model's crop: one resize, the same view as the two steps.

``to_model_crop`` (the monet node's path, direct_crop) must give the training camera's crop
exactly as preprocess_image does, and a D435i stream's crop within resampling of the two-step
rule (training view, then the crop); a JPEG is decoded at a reduced scale only while the crop
window stays at least the model's input.
"""
import cv2
import numpy as np

from monet_ros.sensors import camera_input as ci
from monet_ros.sensors.preprocess import preprocess_image, PreprocessConfig, to_model_range
from monet_ros.sim.camera import Camera, CameraConfig
from monet_ros.sim.world import load_world


def _render(width, height, hfov):
    world = load_world('heldout', 0)
    pose = world.spawn_pose(sorted(world.spawns)[0])
    cfg = CameraConfig(width=width, height=height, hfov_deg=hfov, horizon_row=height / 2)
    return Camera(world, cfg).render(pose)


def _two_step(cam, grey):
    return preprocess_image(cam(grey))


def test_the_training_camera_is_cropped_exactly_as_preprocess_image():
    frame = _render(640, 480, 87.0)
    crop = ci.CameraInput().model_crop_from_image('mono8', 480, 640, 640, frame.tobytes())
    assert crop.dtype == np.uint8 and crop.shape == (224, 224)
    np.testing.assert_array_equal(to_model_range(crop), preprocess_image(frame))


def test_d435i_streams_match_the_two_step_rule_within_resampling():
    infra = _render(848, 480, 87.0)
    grey = _render(1280, 720, 69.0)
    rgb = np.ascontiguousarray(np.repeat(grey[:, :, None], 3, axis=2))
    jpeg = cv2.imencode('.jpg', cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR),
                        [cv2.IMWRITE_JPEG_QUALITY, 95])[1].tobytes()
    cam = ci.CameraInput()
    cases = [
        (cam.model_crop_from_image('mono8', 480, 848, 848, infra.tobytes()),
         preprocess_image(cam.from_image('mono8', 480, 848, 848, infra.tobytes()))),
        (cam.model_crop_from_image('rgb8', 720, 1280, 3840, rgb.tobytes()),
         preprocess_image(cam.from_image('rgb8', 720, 1280, 3840, rgb.tobytes()))),
        (cam.model_crop_from_compressed('rgb8; jpeg compressed bgr8', jpeg),
         preprocess_image(cam.from_compressed('rgb8; jpeg compressed bgr8', jpeg))),
    ]
    for crop, two_step in cases:
        assert crop.shape == (224, 224)
        diff = np.abs(to_model_range(crop) - two_step) * 127.5     # grey levels
        assert diff.mean() < 1.5, diff.mean()


def test_jpeg_size_and_the_reduced_scale():
    grey = _render(1280, 720, 69.0)
    jpeg = cv2.imencode('.jpg', grey, [cv2.IMWRITE_JPEG_QUALITY, 90])[1]
    assert ci._jpeg_size(jpeg) == (1280, 720)
    assert ci._jpeg_size(np.frombuffer(b'not a jpeg', np.uint8)) is None
    # A model input of 400 px leaves no room to halve the 1216 x 662 px window: full decode,
    # and still the right crop size.
    big = PreprocessConfig(output_size=400)
    crop = ci.CameraInput().model_crop_from_compressed(
        'rgb8; jpeg compressed bgr8', jpeg.tobytes(), big)
    assert crop.shape == (400, 400)


def test_a_source_that_covers_less_than_the_crop_takes_the_two_step_rule():
    # 30 deg sees only the middle of the model's 66 deg crop: repeated edges, as before.
    narrow = _render(640, 480, 30.0)
    source = ci.Intrinsics.from_hfov(640, 480, 30.0)
    vmap = ci.view_map(source)
    assert vmap.coverage < 0.999
    crop = ci.to_model_crop(narrow, 'mono8', vmap)
    expected = preprocess_image(ci.to_training_view(narrow, vmap))
    np.testing.assert_array_equal(to_model_range(crop), expected)
