"""Read a recording of a stack run back and report it: outcomes, command latency, Fig. 7.

ROS-free: the bag (written by the record node) is read with monet_ros.bags. Bag times are the
recorder's receive times, so a command's latency is its receive time minus its header stamp
(the stamp of the camera frame it was computed from): camera -> model -> DDS -> recorder.
"""
import dataclasses
import json

import numpy as np

from monet_ros import topics as stack_topics
from monet_ros.bags import messages as m
from monet_ros.bags.reader import open_bag

TOPICS = {role: stack_topics.absolute(name) for role, name in {
    'camera': stack_topics.CAMERA,
    'command': stack_topics.COMMAND,
    'saliency': stack_topics.SALIENCY,
    'probabilities': stack_topics.PROBABILITIES,
    'entropy': stack_topics.ENTROPY,
    'outcome': stack_topics.SIM_OUTCOME,
    # A hybrid run (up sim --hybrid, docs/hybrid.md): the arbiter's choice and what it drove.
    'source': stack_topics.HYBRID_SOURCE,
}.items()}


@dataclasses.dataclass
class RunRecord:
    """The decoded time series of one recorded run (times in seconds from the first message)."""

    t0_ns: int
    command_t: np.ndarray
    command_latency_ms: np.ndarray
    steering: np.ndarray
    throttle: np.ndarray
    prob_t: np.ndarray
    probabilities: np.ndarray
    class_names: list
    entropy_t: np.ndarray
    entropy: np.ndarray
    camera_frames: int
    saliency_stamps: list
    outcomes: list
    # The hybrid's hand-overs: (time_s, source) at every /hybrid/source message.
    sources: list = dataclasses.field(default_factory=list)


def load_run(bag_path, topics=None):
    """Decode the run's topics from the bag at ``bag_path`` into a RunRecord."""
    topics = dict(TOPICS, **(topics or {}))
    bag = open_bag(bag_path)
    wanted = [t for t in topics.values() if t in bag.topics]
    cmd_t, lat, steer, thr = [], [], [], []
    prob_t, probs, names = [], [], None
    ent_t, ent = [], []
    sal_stamps, outcomes, sources = [], [], []
    frames = 0
    t0 = bag.start_ns
    for msg in bag.messages(wanted):
        if msg.topic == topics['camera']:
            frames += 1
            continue
        decoded = msg.decode()
        t = (msg.stamp_ns - t0) / 1e9
        if msg.topic == topics['command']:
            s, th, stamp = m.msg_to_command(decoded)
            cmd_t.append(t)
            lat.append((msg.stamp_ns - stamp) / 1e6)
            steer.append(s)
            thr.append(th)
        elif msg.topic == topics['probabilities']:
            values, labels = m.float_array_values(decoded)
            names = names or labels
            prob_t.append(t)
            probs.append(values)
        elif msg.topic == topics['entropy']:
            ent_t.append(t)
            ent.append(float(decoded.data))
        elif msg.topic == topics['saliency']:
            sal_stamps.append((t, m.time_to_ns(decoded.header.stamp)))
        elif msg.topic == topics['outcome']:
            outcomes.append(json.loads(decoded.data))
        elif msg.topic == topics['source']:
            # The arbiter's text is '<source>: <reason>' (control/arbiter.py).
            sources.append((t, str(decoded.data).split(':', 1)[0].strip()))
    k = len(names) if names else 0
    return RunRecord(
        t0_ns=t0, command_t=np.asarray(cmd_t), command_latency_ms=np.asarray(lat),
        steering=np.asarray(steer), throttle=np.asarray(thr), prob_t=np.asarray(prob_t),
        probabilities=np.asarray(probs, dtype=np.float32).reshape(len(probs), k),
        class_names=list(names or []), entropy_t=np.asarray(ent_t), entropy=np.asarray(ent),
        camera_frames=frames, saliency_stamps=sal_stamps, outcomes=outcomes, sources=sources)


def latency_stats(latency_ms):
    """Median, 95th percentile and max of the command latencies (ms), and their count."""
    lat = np.asarray(latency_ms, dtype=float)
    if lat.size == 0:
        return {'count': 0}
    return {'count': int(lat.size), 'median_ms': float(np.median(lat)),
            'p95_ms': float(np.percentile(lat, 95)), 'max_ms': float(lat.max())}


def success_table(outcomes):
    """Per-task success counts of scenario outcomes: {task: {'success': n, 'total': n}}."""
    table = {}
    for o in outcomes:
        row = table.setdefault(o.get('task', '?'), {'success': 0, 'total': 0})
        row['total'] += 1
        row['success'] += int(o.get('outcome') == 'success')
    return table


def snapshots(bag_path, run, count=4, topics=None):
    """Return up to ``count`` (time_s, model-view image, saliency) triples spread over the run."""
    from monet_ros.sensors.preprocess import preprocess_image

    topics = dict(TOPICS, **(topics or {}))
    if not run.saliency_stamps:
        return []
    picks = np.linspace(0, len(run.saliency_stamps) - 1, min(count, len(run.saliency_stamps)))
    chosen = {run.saliency_stamps[int(i)][1]: run.saliency_stamps[int(i)][0] for i in picks}
    bag = open_bag(bag_path)
    frames, sal = {}, {}
    for msg in bag.messages([topics['camera'], topics['saliency']]):
        decoded = msg.decode()
        stamp = m.time_to_ns(decoded.header.stamp)
        if stamp not in chosen:
            continue
        pixels = m.image_to_numpy(decoded)
        if msg.topic == topics['camera']:
            frames[stamp] = preprocess_image(pixels)
        else:
            sal[stamp] = pixels.astype(np.float32) / 255.0
    return [(chosen[s], frames[s], sal[s]) for s in sorted(chosen) if s in frames and s in sal]


def write_report(bag_path, out_dir, *, title='MoNet on the held-out world (ROS stack)',
                 topics=None):
    """Write fig7.png and report.json for the run in ``bag_path``; return the report dict.

    ``topics`` overrides TOPICS entries: a hybrid run reports the command the bridge drove,
    ``{'command': '/hybrid/command'}``, and its hand-overs are marked on the figure.
    """
    import pathlib

    from monet_ros.interpret.figures import decision_timeline

    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    run = load_run(bag_path, topics)
    report = {
        'bag': str(bag_path),
        'camera_frames': run.camera_frames,
        'commands': int(run.command_t.size),
        'decisions': int(run.prob_t.size),
        'command_latency': latency_stats(run.command_latency_ms),
        'outcomes': run.outcomes,
        'success_per_task': success_table(run.outcomes),
        'classes': run.class_names,
        'entropy_log_base': 'e',
    }
    if run.sources:
        changes = [(t, name) for k, (t, name) in enumerate(run.sources)
                   if k and name != run.sources[k - 1][1]]
        report['handovers'] = {
            'switches': len(changes),
            'to_controller': sum(name == 'controller' for _, name in changes),
            'sources': [[round(t, 3), name] for t, name in run.sources]}
    if run.prob_t.size and run.class_names:
        n = min(run.prob_t.size, run.entropy.size)
        decision_timeline(out_dir / 'fig7.png', times_s=run.prob_t[:n],
                          probabilities=run.probabilities[:n], class_names=run.class_names,
                          entropy=run.entropy[:n], steering=(run.command_t, run.steering),
                          snapshots=snapshots(bag_path, run, topics=topics), title=title,
                          max_entropy=float(np.log(len(run.class_names))),
                          sources=run.sources)
        report['figure'] = str(out_dir / 'fig7.png')
    (out_dir / 'report.json').write_text(json.dumps(report, indent=2))
    return report
