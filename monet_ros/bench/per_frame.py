"""The per-message work of the car's nodes: localisation, topology map, decoder, camera.

Each against the period it must fit in (the 40 Hz scan, the camera rate).
"""
import dataclasses
import math

import numpy as np

from monet_ros.bench.harness import (CAMERA_PERIOD_MS, interleaved, ratio, row, SCAN_PERIOD_MS,
                                     summarise, with_budget)


# ----- CPU pieces ------------------------------------------------------------------------------
def localisation_section(settings):
    """Time ScanLocaliser.update per 1081-beam scan along the L corridor, two beam budgets."""
    from monet_ros.navigation.localisation import (between, box_world_grid, box_world_scan,
                                                   l_corridor_path, l_corridor_world,
                                                   LocalisationConfig, OccupancyMap, ScanLocaliser)
    rng = np.random.default_rng(settings.seed)
    boxes, bounds = l_corridor_world()
    grid, origin = box_world_grid(boxes, bounds, 0.05)
    occ = OccupancyMap(grid, origin, 0.05)
    angles = np.deg2rad(-135.0) + np.arange(1081) * np.deg2rad(0.25)
    needed = settings.warmup + settings.repeats * settings.frames + 1
    # The whole path is ~33 m; space the poses so one pass covers every timed scan.
    path = l_corridor_path(min(0.05, 33.0 / needed))
    scans = [box_world_scan(boxes, p, angles, 10.0) + rng.normal(0, 0.01, 1081) for p in path]
    hints = [None] + [between(a, b) for a, b in zip(path[:-1], path[1:])]
    default_beams = LocalisationConfig().max_beams
    localisers = {}
    for key, beams in (('default', default_beams), ('all_beams', 1081)):
        loc = ScanLocaliser(occ, config=LocalisationConfig(max_beams=beams),
                            initial_pose=path[0])
        localisers[key] = loc

    def update(loc):
        def fn(i):
            k = i % len(path)
            loc.update(scans[k], angles[0], angles[1] - angles[0], range_max=10.0,
                       motion=hints[k])
        return fn

    runs = interleaved({key: update(loc) for key, loc in localisers.items()}, settings)
    last = path[settings.warmup + settings.repeats * settings.frames - 1]
    err = [float(np.hypot(*(loc.pose[:2] - last[:2]))) for loc in localisers.values()]
    return {
        'title': 'localisation per 1081-beam scan (L corridor, 10 m range, 1 cm noise)',
        'rows': [
            with_budget(row('default', f'update, max_beams {default_beams} (default)',
                            runs['default']), SCAN_PERIOD_MS),
            with_budget(row('all_beams', 'update, all 1081 beams', runs['all_beams'],
                            ratios={'default': ratio(runs['default'], runs['all_beams'])}),
                        SCAN_PERIOD_MS)],
        'final_position_error_m': dict(zip(localisers, err)),
    }


def topology_map_section(settings):
    """Time render_topology_map per pose along the held-out world's scenario routes."""
    from monet_ros.navigation.topology_map import render_topology_map, TopologyMapConfig
    from monet_ros.sim.scenarios import load_scenarios
    from monet_ros.sim.world import load_world
    world = load_world('heldout', settings.seed)
    graph = world.road_graph()
    poses = []
    for sc in load_scenarios('heldout', world, settings.seed):
        for s in np.arange(0.0, sc.route.length, 0.25):
            p, q = sc.route.point_at(s), sc.route.point_at(s + 0.1)
            yaw = math.atan2(q[1] - p[1], q[0] - p[0])
            poses.append((sc.route, np.array([p[0], p[1], yaw])))
    cfg = TopologyMapConfig()

    def render(config):
        def fn(i):
            route, pose = poses[i % len(poses)]
            render_topology_map(pose, graph, route, config)
        return fn

    plain = dataclasses.replace(cfg, antialias=False)
    runs = interleaved({'default': render(cfg), 'no_antialias': render(plain)}, settings)
    return {
        'title': f'topology map render per pose ({cfg.output_size}x{cfg.output_size} rgb8, '
                 f'held-out routes, {len(poses)} poses)',
        'rows': [
            with_budget(row('default', 'render (default: antialiased)', runs['default']),
                        SCAN_PERIOD_MS),
            with_budget(row('no_antialias', 'render, antialias off', runs['no_antialias'],
                            ratios={'default': ratio(runs['default'], runs['no_antialias'])}),
                        SCAN_PERIOD_MS)],
    }


def interpreter_section(settings):
    """Time the shipped decoder on latent decisions of the shipped model."""
    from monet_ros import reference
    from monet_ros.interpret.decoder import load_decoder
    from monet_ros.model.inference import Policy
    from monet_ros.training.cli_export import sim_frames
    files = reference.verify(['decoder.json', 'monet_ref.onnx'])
    decoder = load_decoder(files['decoder.json'])
    policy = Policy.load(files['monet_ref.onnx'], num_threads=settings.threads)
    latents = [policy(frame, tmap).latent_decision
               for frame, tmap in sim_frames(16, worlds=('heldout',), seed=settings.seed)]

    def decode(i):
        p = decoder.predict_proba(latents[i % len(latents)])
        decoder.entropy(p)

    batch = np.stack(latents)
    runs = interleaved({'single': decode,
                        'batch': lambda i: decoder.predict_proba(batch)}, settings)
    return {
        'title': f'interpreter decoder (reference decoder.json, {decoder.num_classes} classes, '
                 f'{decoder.feature_dim}-d latent decision)',
        'rows': [
            with_budget(row('single', 'predict_proba + entropy, one decision', runs['single']),
                        CAMERA_PERIOD_MS),
            row('batch', f'predict_proba, {len(latents)} decisions at once', runs['batch'],
                per_decision_ms=summarise(runs['batch'])['p50_ms'] / len(latents))],
    }


def camera_section(settings):
    """Time the camera rule (sensors/camera_input.py) per frame for the D435i's streams.

    Each row is the frame message's fields -> the training view -> the model input
    (preprocess_image), beside the training camera's own mono8 640x480 (the baseline: the rule
    passes it through), on one sim render per camera, so the pixels are a real scene's.
    """
    import cv2
    from monet_ros.sensors import camera_input as ci
    from monet_ros.sensors.preprocess import preprocess_image
    from monet_ros.sim.camera import Camera, CameraConfig
    from monet_ros.sim.world import load_world
    world = load_world('heldout', settings.seed)
    pose = world.spawn_pose(sorted(world.spawns)[0])

    def render(width, height, hfov):
        cfg = CameraConfig(width=width, height=height, hfov_deg=hfov, horizon_row=height / 2)
        return Camera(world, cfg).render(pose)
    train = Camera(world, CameraConfig()).render(pose)
    infra = render(848, 480, 87.0)
    colour = np.ascontiguousarray(np.repeat(render(1280, 720, 69.0)[:, :, None], 3, axis=2))
    jpeg = cv2.imencode('.jpg', colour[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes()
    cases = {
        'mono8_640x480': lambda cam: cam.from_image('mono8', 480, 640, 640, train.tobytes()),
        'mono8_848x480': lambda cam: cam.from_image('mono8', 480, 848, 848, infra.tobytes()),
        'rgb8_1280x720': lambda cam: cam.from_image('rgb8', 720, 1280, 3840, colour.tobytes()),
        'jpeg_1280x720': lambda cam: cam.from_compressed('rgb8; jpeg compressed bgr8', jpeg),
    }
    cameras = {'mono8_640x480': ci.CameraInput(),
               'mono8_848x480': ci.CameraInput(),
               'rgb8_1280x720': ci.CameraInput(ci.Intrinsics.from_hfov(1280, 720, 69.0)),
               'jpeg_1280x720': ci.CameraInput(ci.Intrinsics.from_hfov(1280, 720, 69.0))}

    def convert(key):
        return lambda i: preprocess_image(cases[key](cameras[key]))
    runs = interleaved({key: convert(key) for key in cases}, settings)
    base = runs['mono8_640x480']
    labels = {'mono8_640x480': 'mono8 640x480 (the training camera: passed through)',
              'mono8_848x480': 'mono8 848x480 (D435i infra1, 87 deg)',
              'rgb8_1280x720': 'rgb8 1280x720 (D435i colour, 69 deg)',
              'jpeg_1280x720': 'jpeg 1280x720 (colour, image_transport compressed)'}
    rows = []
    for key in cases:
        extra = {} if key == 'mono8_640x480' else {'ratios': {'mono8_640x480': ratio(
            base, runs[key])}}
        rows.append(with_budget(row(key, labels[key] + ' -> model input', runs[key], **extra),
                                1000.0 / 30.0))
    return {'title': 'camera rule per frame: message fields -> training view -> preprocess '
                     '(sensors/camera_input.py), against the 30 Hz frame period',
            'rows': rows}
