"""The replay section: reading and decoding a recorded MCAP bag, per message and vs real time."""
import dataclasses
import math
import pathlib
import tempfile

import numpy as np

from monet_ros import topics
from monet_ros.bench.harness import interleaved, row, summarise

# The bag's topics, as the stack records them in the root namespace.
CAMERA, SCAN = topics.absolute(topics.CAMERA), topics.absolute(topics.SCAN)


def replay_section(settings):
    """Write a short MCAP bag of camera frames and scans, then time reading it back."""
    from monet_ros.bags import messages as bagmsg
    from monet_ros.bags.reader import open_bag
    from monet_ros.bags.writer import BagWriter, WriterConfig
    from monet_ros.training.cli_export import sim_frames
    rng = np.random.default_rng(settings.seed)
    frames = sim_frames(8, worlds=('heldout',), seed=settings.seed)
    seconds = 4.0
    with tempfile.TemporaryDirectory(prefix='monet_bench_bag_') as tmp:
        path = pathlib.Path(tmp) / 'bag'
        writer = BagWriter(path, config=WriterConfig(storage='mcap', fsync=False))
        writer.open()
        try:
            writer.add_topic(CAMERA, bagmsg.IMAGE, topics.QOS[topics.CAMERA])
            writer.add_topic(SCAN, bagmsg.LASER_SCAN, topics.QOS[topics.SCAN])
            events = sorted([(int(k * 1e9 / 15), 'cam', k) for k in range(int(15 * seconds))]
                            + [(int(k * 1e9 / 40), 'scan', k)
                               for k in range(int(40 * seconds))])
            for stamp, kind, k in events:
                if kind == 'cam':
                    writer.write(CAMERA, stamp, bagmsg.numpy_to_image(
                        frames[k % len(frames)][0], stamp_ns=stamp, frame_id='camera'))
                else:
                    writer.write(SCAN, stamp, bagmsg.scan_to_msg(
                        rng.uniform(0.5, 10.0, 1081), angle_min=-2.356,
                        angle_increment=math.radians(0.25), range_min=0.02, range_max=20.0,
                        stamp_ns=stamp))
        finally:
            writer.close()
        size = sum(p.stat().st_size for p in path.iterdir() if p.is_file())
        count = len(events)

        def read_all(i):
            with_pixels = 0
            bag = open_bag(path)
            for msg in bag.messages():
                decoded = msg.decode()
                if msg.topic == CAMERA:
                    with_pixels += bagmsg.image_to_numpy(decoded).size
            return with_pixels

        per_pass = dataclasses.replace(settings, frames=max(1, settings.frames // 20),
                                       warmup=1, block=1)
        runs = interleaved({'pass': read_all}, per_pass)
    summary = summarise(runs['pass'])
    return {
        'title': f'replay: read + decode a {seconds:g} s MCAP bag ({count} messages: camera '
                 f'640x480 mono8 at 15 Hz, 1081-beam scans at 40 Hz, {size / 2**20:.1f} MiB)',
        'rows': [
            row('pass', 'whole bag: open, read, CDR decode, image pixels', runs['pass'],
                realtime_factor=seconds * 1e3 / summary['p50_ms'],
                mib_per_s=size / 2**20 / (summary['p50_ms'] / 1e3)),
            row('message', 'per message (whole-bag times / messages)',
                [r / count for r in runs['pass']])],
    }
