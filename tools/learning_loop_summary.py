"""Summarise a run of tools/learning_loop.sh: print its loop.json (the figures of study/loop/).

    .venv/bin/python tools/learning_loop_summary.py WORK > WORK/loop.json

What each step kept and what each round did, from the files the steps wrote: the drives'
collect.yaml, the flight recorder's flight_record.json, the data sets' manifest.json, the
rounds' metrics.csv and config.yaml, the gate's promote.json.
"""
import csv
import json
import pathlib
import sys

import yaml

ROUNDS = ('interventions', 'uniform')


def _drive(folder):
    data = yaml.safe_load((folder / 'collect.yaml').read_text())
    s = data['summary']
    keep = ('frames', 'sim_s', 'wall_s', 'distance_m', 'collisions', 'driver_collisions',
            'box_spawns', 'respawns', 'driver_frames', 'takeovers', 'takeover_reasons',
            'takeover_frames', 'bag_bytes')
    return {'world': data['config']['world'], 'seed': data['config']['seed'],
            'driver': data['config']['driver'], 'safety': data['config']['safety'],
            **{k: s[k] for k in keep}}


def _record(folder):
    data = json.loads((folder / 'flight_record.json').read_text())
    keep = ('bag_bytes', 'bag_camera_frames', 'snapshot_count', 'snapshot_bytes',
            'kept_camera_frames', 'kept_share_bytes', 'kept_share_camera_frames',
            'snapshots_by_trigger')
    return {k: data.get(k) for k in keep}


def _dataset(folder):
    m = json.loads((folder / 'manifest.json').read_text())
    meta = m['meta']
    return {'train': m['splits']['train']['count'], 'val': m['splits']['val']['count'],
            'frames_in': meta['frames_in'], 'dropped': meta['dropped'],
            'counts': meta['counts'], 'label': meta['config']['label'],
            'sample_frames': meta['config'].get('sample_frames', 0)}


def _round(folder):
    rows = list(csv.DictReader((folder / 'metrics.csv').open()))
    cfg = yaml.safe_load((folder / 'config.yaml').read_text())
    last = rows[-1] if rows else {}
    return {'steps': int(last.get('step', 0)), 'val_l1_first': float(rows[0]['val_l1']),
            'val_l1_last': float(last['val_l1']),
            'init_checkpoint': cfg.get('init_checkpoint'), 'max_steps': cfg.get('max_steps'),
            'lr': cfg['optim']['lr'], 'seed': cfg['seed'], 'precision': cfg.get('precision')}


def _gate(folder):
    data = json.loads((folder / 'promote.json').read_text())
    return {'verdict': data['verdict'], 'losses': data['losses'], 'per_task': data['per_task'],
            'worlds': data['worlds'], 'seeds': data['seeds'], 'wall_s': data['wall_s'],
            'candidate_sha256': data['candidate']['sha256'],
            'baseline_sha256': data['baseline']['sha256']}


def summary(work):
    """Return the loop's figures as a dict."""
    work = pathlib.Path(work)
    drives = {p.name: _drive(p) for p in sorted((work / 'drives').iterdir()) if p.is_dir()}
    records = {p.name: _record(p) for p in sorted((work / 'snapshots').iterdir())
               if (p / 'flight_record.json').is_file()}
    everything = sum(d['bag_bytes'] for d in drives.values())
    kept = sum(r['snapshot_bytes'] for r in records.values())
    out = {'drives': drives, 'flight_recorder': records,
           'data': {'record_everything_bytes': everything, 'snapshot_bytes': kept,
                    'kept_share_bytes': kept / everything if everything else None,
                    'frames': sum(d['frames'] for d in drives.values()),
                    'takeover_frames': sum(d['takeover_frames'] for d in drives.values())},
           'datasets': {}, 'rounds': {}, 'gate': {}}
    for name in ROUNDS:
        if (work / f'ds_{name}' / 'manifest.json').is_file():
            out['datasets'][name] = _dataset(work / f'ds_{name}')
        if (work / 'rounds' / name / 'metrics.csv').is_file():
            out['rounds'][name] = _round(work / 'rounds' / name)
        if (work / 'promote' / name / 'promote.json').is_file():
            out['gate'][name] = _gate(work / 'promote' / name)
    return out


if __name__ == '__main__':
    if len(sys.argv) != 2:
        sys.exit('usage: tools/learning_loop_summary.py WORK')
    json.dump(summary(sys.argv[1]), sys.stdout, indent=1, sort_keys=True)
    print()
