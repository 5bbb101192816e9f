"""Time the simulator camera's render per frame along a drive; optionally against a reference.

    .venv/bin/python tools/bench_camera_render.py [--world env1] [--world-seed 0]
        [--frames 200] [--repeats 3] [--reference OLD_CAMERA.py] [--only current|reference]
        [--set noise_std=4.0 ...] [--out bench_camera_render.json]

The drive is a seeded random walk from the world's first spawn (0.15 m steps, kept collision
free), so every run renders the same poses. With ``--reference`` (a copy of an earlier
monet_ros/sim/camera.py) both renderers draw every frame, in alternating order, each with its own
Camera of the same world and config; the frames are compared byte for byte and the noise streams'
states at the end, and the per-frame medians of both are printed (wall clock and thread CPU
time; quote medians, the machine may be shared). ``--only`` renders with one of them alone, to
time whole processes from outside. ``--set`` overrides CameraConfig fields.
"""
import argparse
import importlib.util
import json
import platform
import time

import numpy as np

from monet_ros.sim import camera as current
from monet_ros.sim.world import load_world


def drive(world, frames, seed=0):
    """Return ``frames`` collision-free poses (x, y, yaw) of a seeded random walk."""
    rng = np.random.default_rng(seed)
    x, y, yaw = (float(v) for v in next(iter(world.spawns.values())))
    poses = []
    while len(poses) < frames:
        new_yaw = yaw + rng.normal(0.0, 0.1)
        pose = (x + 0.15 * np.cos(new_yaw), y + 0.15 * np.sin(new_yaw), new_yaw)
        if world.collides(pose):
            yaw += rng.uniform(0.5, 2.5)
            continue
        x, y, yaw = pose
        poses.append(pose)
    return poses


def load_module(path):
    """Import a camera module from a file path."""
    spec = importlib.util.spec_from_file_location('reference_camera', path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def parse_value(text):
    """A --set value: bool, int, float or string."""
    if text in ('true', 'false'):
        return text == 'true'
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def timed(camera, pose):
    """Render one frame; return it with its wall and thread-CPU seconds."""
    wall, cpu = time.perf_counter(), time.thread_time()
    frame = camera.render(pose)
    return frame, time.perf_counter() - wall, time.thread_time() - cpu


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--world', default='env1')
    parser.add_argument('--world-seed', type=int, default=0)
    parser.add_argument('--frames', type=int, default=200)
    parser.add_argument('--repeats', type=int, default=3, help='passes over the drive')
    parser.add_argument('--reference', help='a camera.py to compare with')
    parser.add_argument('--only', choices=('current', 'reference'))
    parser.add_argument('--set', nargs='*', default=[], metavar='FIELD=VALUE')
    parser.add_argument('--out', help='write the figures as JSON')
    args = parser.parse_args()
    overrides = {k: parse_value(v) for k, v in (item.split('=', 1) for item in args.set)}
    world = load_world(args.world, args.world_seed)
    poses = drive(world, args.frames)
    modules = {'current': current}
    if args.reference:
        modules['reference'] = load_module(args.reference)
    if args.only:
        modules = {args.only: modules[args.only]}
    times = {name: {'wall': [], 'cpu': []} for name in modules}
    mismatched = 0
    for repeat in range(args.repeats):
        cameras = {name: m.Camera(world, m.CameraConfig(**overrides))
                   for name, m in modules.items()}
        for i, pose in enumerate(poses):
            order = list(cameras) if (i + repeat) % 2 == 0 else list(cameras)[::-1]
            frames = {}
            for name in order:
                frames[name], wall, cpu = timed(cameras[name], pose)
                times[name]['wall'].append(wall)
                times[name]['cpu'].append(cpu)
            if len(frames) == 2 and frames['current'].tobytes() != frames['reference'].tobytes():
                mismatched += 1
        if len(cameras) == 2:
            states = [c._rng.bit_generator.state for c in cameras.values()]
            mismatched += states[0] != states[1]
    report = {'world': args.world, 'world_seed': args.world_seed, 'frames': args.frames,
              'repeats': args.repeats, 'config': overrides, 'machine': platform.processor()
              or platform.machine(), 'numpy': np.__version__}
    for name, t in times.items():
        report[name] = {k: round(1e3 * float(np.median(v)), 3) for k, v in t.items()}
        print(f'{name:9s} median per frame: {report[name]["wall"]:7.3f} ms wall, '
              f'{report[name]["cpu"]:7.3f} ms thread CPU')
    if len(times) == 2:
        ratio = {k: float(np.median(np.array(times['reference'][k])
                                    / np.array(times['current'][k]))) for k in ('wall', 'cpu')}
        report['speedup'] = {k: round(v, 2) for k, v in ratio.items()}
        report['mismatched'] = mismatched
        print(f'speed-up (median of per-frame reference / current): {ratio["wall"]:.2f} wall, '
              f'{ratio["cpu"]:.2f} CPU; frames or noise streams differing: {mismatched}')
    if args.out:
        with open(args.out, 'w') as f:
            json.dump(report, f, indent=2)
    return 1 if mismatched else 0


if __name__ == '__main__':
    raise SystemExit(main())
