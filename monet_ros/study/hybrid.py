"""``monet-ros study hybrid``: MoNet alone, the controller alone and the hybrid, held-out world.

Issue 12's measurements (docs/hybrid.md): closed-loop success per task on the 35 held-out
scenarios for the three drivers, with counts; and whether the decoded decision warns before
trouble: the AUROC of the entropy (and of P(CA)) for "a collision, or a deviation above
``deviation_limit_m``, within the next ``horizon_s``", over MoNet's own drives, and how much
earlier than the steering the entropy rises in the turns (paper section 5). The deviation is
measured two ways, one trouble label each (LABELS): from the route (``route``), and from the
privileged expert's own path through the same scenario (``expert_path``), so that a wide pass
around a box that the expert makes too is no trouble.

Every driver runs through the offline evaluator (sim/evaluate.py) on the car's own inference
path: the MoNet ONNX model with its decoder, the controller localising itself from the scan
(sim/evaluate.ControllerDriver), the arbiter core of the arbiter node (control/arbiter.py) with
the node's default rules. The expert (sim/expert.py) drives each scenario first, only to record
its path. The labels of the AUROC (deviation, collision) are the simulator's ground truth; no
driver reads them. Results go to ``study/hybrid/`` (``result.json``,
``config.json``, figures); ``monet-ros study report`` adds them to study/REPORT.md.
"""
from dataclasses import asdict, dataclass, field
import json
import math
import pathlib
import time

import numpy as np

from monet_ros.control.arbiter import (Arbiter, ArbiterConfig, Command, command_ttc, Timed,
                                       TtcConfig)
from monet_ros.sim.tasks import TASKS

DRIVERS = ('monet', 'controller', 'hybrid')
TURNS = ('LT', 'RT')
# The trouble labels, and the trace key of the deviation each one thresholds.
LABELS = ('route', 'expert_path')
LABEL_DEVIATION = {'route': 'deviation_m', 'expert_path': 'deviation_from_expert_m'}
LABEL_TEXT = {'route': 'the route', 'expert_path': "the expert's own path"}


@dataclass
class HybridStudyConfig:
    """What the hybrid study runs: world, model, decoder, and the trouble label's rule."""

    world: str = 'heldout'
    seed: int = 0
    model_path: str = 'reference'
    decoder_path: str = 'reference'
    threads: int = 1
    tasks: tuple = ()
    names: tuple = ()      # only these scenarios (all of the tasks' when empty)
    # "Trouble" within the next horizon_s: a collision, or a deviation above this from the route
    # (label 'route') or from the expert's own path through the scenario (label 'expert_path').
    horizon_s: float = 1.0
    deviation_limit_m: float = 0.3
    # A signal has "risen" when it leaves its value at the start of the run by this much.
    entropy_rise: float = 0.25
    steering_rise: float = 0.25
    baseline_s: float = 1.0
    out: str = 'study/hybrid'
    arbiter: dict = field(default_factory=dict)

    def __post_init__(self):
        if not (self.horizon_s > 0 and self.deviation_limit_m > 0 and self.baseline_s > 0):
            raise ValueError('horizon_s, deviation_limit_m and baseline_s must be > 0')


# ---- drivers ----------------------------------------------------------------------------------
class _Decoded:
    """MoNet's output on one observation with its decoded decision."""

    def __init__(self, policy, decoder, obs):
        out = policy(obs.camera, obs.topology_map)
        self.steering, self.throttle = float(out.steering), float(out.throttle)
        p = decoder.predict_proba(np.asarray(out.latent_decision, dtype=np.float64)[None])[0]
        self.probabilities = p
        self.entropy = float(decoder.entropy(p[None])[0])


def _deviation(obs):
    """Distance (m) of the true pose from the route at its anchor: a label, not an input."""
    return float(np.hypot(*(obs.pose[:2] - obs.route.point_at(obs.route_s))))


def _where(obs):
    """Return the true (x, y) and route deviation of a step: for the labels, not an input."""
    return {'x': float(obs.pose[0]), 'y': float(obs.pose[1]), 'deviation_m': _deviation(obs)}


class ExpertTracer:
    """The privileged expert (sim/expert.py) driving, keeping the car's true (x, y): its path.

    ``path`` gets the pose of every step; ``finish()`` adds the car's pose where the run ended.
    """

    def __init__(self, expert, car):
        self.expert, self.car = expert, car
        self.path = []

    def act(self, obs):
        """Drive with the expert's command."""
        self.path.append((float(obs.pose[0]), float(obs.pose[1])))
        return self.expert.act(obs)

    def finish(self):
        """Add the pose the run ended at."""
        pose = self.car.pose
        self.path.append((float(pose[0]), float(pose[1])))


class MonetDriver:
    """MoNet alone, keeping per step its decision, steering and (for the labels) deviation."""

    def __init__(self, policy, decoder):
        self.policy, self.decoder = policy, decoder
        self.trace = []

    def act(self, obs):
        """Drive with MoNet's command."""
        d = _Decoded(self.policy, self.decoder, obs)
        self.trace.append({'time_s': obs.stamp_ns * 1e-9, 'entropy': d.entropy,
                           'probabilities': d.probabilities.tolist(), 'steering': d.steering,
                           'task': obs.task, **_where(obs)})
        return d.steering, d.throttle


class HybridDriver:
    """The arbiter choosing between MoNet and the controller each step, as the node does.

    All inputs arrive together once per camera frame here (the node sees the scan at 40 Hz);
    the time to collision is that of MoNet's commanded arc, as the node computes it.
    """

    def __init__(self, policy, decoder, controller, *, arbiter=None, ttc=None):
        self.policy, self.decoder, self.controller = policy, decoder, controller
        self.arbiter = Arbiter(arbiter)
        self.ttc = ttc or TtcConfig()
        self.classes = list(decoder.classes)
        self.trace = []

    def act(self, obs):
        """Run both drivers and the arbiter; drive the command it chooses."""
        now = obs.stamp_ns * 1e-9
        d = _Decoded(self.policy, self.decoder, obs)
        steer_c, throttle_c = self.controller.act(obs)
        scan = obs.scan
        ttc = command_ttc(scan.ranges, scan.angles, steering=d.steering, throttle=d.throttle,
                          config=self.ttc, measured_speed_mps=obs.speed,
                          range_min=scan.range_min, range_max=scan.range_max)
        result = self.arbiter.update(
            now, monet=Timed(Command(d.steering, d.throttle, obs.stamp_ns), now),
            probabilities=Timed(dict(zip(self.classes, d.probabilities.tolist())), now),
            entropy=Timed(d.entropy, now),
            controller=Timed(Command(float(steer_c), float(throttle_c), obs.stamp_ns), now),
            ttc=Timed(ttc, now))
        # The controller's localiser dead-reckons from the command that drove the car.
        self.controller.driven(result.command.steering, result.command.throttle)
        self.trace.append({'time_s': now, 'entropy': d.entropy,
                           'probabilities': d.probabilities.tolist(),
                           'steering': float(result.command.steering), 'source': result.source,
                           'switched': bool(result.switched), 'reason': result.reason,
                           'ttc_s': None if math.isinf(ttc) else float(ttc), **_where(obs)})
        return result.command.steering, result.command.throttle


# ---- the warning analysis ---------------------------------------------------------------------
def polyline_distance(points, path):
    """Distance (m) from each of ``points`` (N, 2) to the polyline ``path`` (M, 2).

    The distance to the nearest point on any segment (not the nearest vertex); past either end
    that is the distance to the end point. A path of one point is that point.
    """
    q = np.asarray(points, dtype=float).reshape(-1, 2)
    v = np.asarray(path, dtype=float).reshape(-1, 2)
    if not len(v):
        raise ValueError('polyline_distance needs a path of at least one point')
    if len(v) == 1:
        return np.hypot(q[:, 0] - v[0, 0], q[:, 1] - v[0, 1])
    a, d = v[:-1], np.diff(v, axis=0)                  # segment starts and directions
    length2 = np.maximum((d * d).sum(axis=1), 1e-18)   # a car standing still: w . d = 0
    out = np.empty(len(q))
    for lo in range(0, len(q), 256):                   # (256, M - 1, 2) at a time
        w = q[lo:lo + 256, None, :] - a[None]
        t = np.clip((w * d).sum(axis=-1) / length2, 0.0, 1.0)
        gap = w - t[..., None] * d
        out[lo:lo + 256] = np.sqrt((gap * gap).sum(axis=-1).min(axis=1))
    return out


def add_expert_deviation(rows, expert_paths):
    """Set ``deviation_from_expert_m`` on every trace step of ``rows`` [(result, trace)].

    ``expert_paths`` maps a scenario name to the expert's (x, y) path through it; steps of a
    scenario without one are left without the key (the 'expert_path' label skips them).
    """
    for result, trace in rows:
        path = expert_paths.get(result.name)
        if path is None or not len(path) or not trace:
            continue
        dev = polyline_distance([(row['x'], row['y']) for row in trace], path)
        for row, value in zip(trace, dev):
            row['deviation_from_expert_m'] = float(value)


def trouble_labels(times_s, deviation_m, *, collided_at=None, horizon_s=1.0, limit_m=0.3):
    """Return a bool per step: whether trouble happens within (t, t + horizon_s].

    Trouble is a step whose deviation exceeds ``limit_m``, or the collision at ``collided_at``
    (s, the run's end) when the run ended in one.
    """
    t = np.asarray(times_s, dtype=float)
    events = list(t[np.asarray(deviation_m, dtype=float) > limit_m])
    if collided_at is not None:
        events.append(float(collided_at))
    events = np.sort(np.asarray(events, dtype=float))
    if not len(events):
        return np.zeros(len(t), dtype=bool)
    # The first event after t, and whether it comes within the horizon.
    k = np.searchsorted(events, t, side='right')
    nxt = np.where(k < len(events), events[np.minimum(k, len(events) - 1)], np.inf)
    return nxt - t <= horizon_s


def auroc(scores, labels):
    """Area under the ROC curve of ``scores`` for ``labels`` (None without both classes)."""
    from sklearn.metrics import roc_auc_score
    labels = np.asarray(labels, dtype=bool)
    if labels.all() or not labels.any():
        return None
    return float(roc_auc_score(labels, np.asarray(scores, dtype=float)))


def rise_time(times_s, values, *, by, baseline_s):
    """First time (s) ``values`` leaves its median over the first ``baseline_s`` by ``by``."""
    t = np.asarray(times_s, dtype=float)
    v = np.asarray(values, dtype=float)
    if not len(t):
        return None
    base = float(np.median(v[t <= t[0] + baseline_s]))
    out = np.nonzero((np.abs(v - base) > by) & (t > t[0] + baseline_s))[0]
    return float(t[out[0]] - t[0]) if len(out) else None


def warning_analysis(runs, cfg):
    """AUROC of entropy and P(CA) for trouble ahead, per label, and the entropy's lead in turns.

    ``runs`` is [(ScenarioResult, MonetDriver.trace)] of MoNet alone; the CA class index comes
    from ``cfg['classes']``. Each label in LABELS thresholds its own deviation of the trace
    (LABEL_DEVIATION); a run whose trace lacks it (no expert path) is left out of that label.
    The top-level ``frames``, ``positive_frames``, ``auroc_entropy`` and ``auroc_p_ca`` are the
    'route' label's, as before the labels existed; ``labels`` holds every label's. Returns
    (summary, {label: (entropy, P(CA), labels)} as arrays for the figure).
    """
    ca = cfg['classes'].index('CA') if 'CA' in cfg['classes'] else None
    per = {name: ([], [], []) for name in LABELS}      # entropy, P(CA), labels
    leads, deviations = [], []
    for result, trace in runs:
        if not trace:
            continue
        t = np.array([row['time_s'] for row in trace])
        t = t - t[0]
        end = result.time_s if result.outcome == 'collision' else None
        entropy = [row['entropy'] for row in trace]
        p_ca = [row['probabilities'][ca] for row in trace] if ca is not None else None
        worst = {'scenario': result.name, 'task': result.task, 'outcome': result.outcome}
        for name in LABELS:
            dev = [row.get(LABEL_DEVIATION[name]) for row in trace]
            if any(d is None for d in dev):
                worst[name] = None
                continue
            worst[name] = round(float(max(dev)), 3)
            ent_l, pca_l, y_l = per[name]
            y_l.append(trouble_labels(t, dev, collided_at=end, horizon_s=cfg['horizon_s'],
                                      limit_m=cfg['deviation_limit_m']))
            ent_l.append(entropy)
            if p_ca is not None:
                pca_l.append(p_ca)
        deviations.append(worst)
        if result.task in TURNS:
            t_h = rise_time(t, entropy, by=cfg['entropy_rise'], baseline_s=cfg['baseline_s'])
            t_s = rise_time(t, [row['steering'] for row in trace], by=cfg['steering_rise'],
                            baseline_s=cfg['baseline_s'])
            leads.append({'scenario': result.name, 'task': result.task,
                          'entropy_rise_s': t_h, 'steering_rise_s': t_s,
                          'lead_s': None if t_h is None or t_s is None else t_s - t_h})
    arrays, labels = {}, {}
    for name, (ent_l, pca_l, y_l) in per.items():
        y = np.concatenate(y_l) if y_l else np.zeros(0, dtype=bool)
        ent = np.concatenate(ent_l) if ent_l else None
        pca = np.concatenate(pca_l) if pca_l else None
        arrays[name] = (ent, pca, y)
        labels[name] = {'deviation_from': LABEL_TEXT[name], 'runs': len(y_l),
                        'frames': int(len(y)), 'positive_frames': int(y.sum()),
                        'auroc_entropy': auroc(ent, y) if ent is not None else None,
                        'auroc_p_ca': auroc(pca, y) if pca is not None else None}
    route = labels['route']
    out = {'frames': route['frames'], 'positive_frames': route['positive_frames'],
           'auroc_entropy': route['auroc_entropy'], 'auroc_p_ca': route['auroc_p_ca'],
           'horizon_s': cfg['horizon_s'], 'deviation_limit_m': cfg['deviation_limit_m'],
           'labels': labels, 'max_deviation_m': deviations, 'turn_leads': leads}
    known = [row['lead_s'] for row in leads if row['lead_s'] is not None]
    out['median_lead_s'] = float(np.median(known)) if known else None
    out['leads_measured'] = len(known)
    return out, arrays


# ---- figures ----------------------------------------------------------------------------------
def _pyplot():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def roc_figure(path, scores, labels=None):
    """ROC curves of the entropy and P(CA) for trouble within the horizon, a panel per label.

    ``scores`` is {label: (entropy, P(CA), labels)} as warning_analysis returns it, or (the
    single-label form) {curve name: scores} with ``labels`` the bool array they all score.
    """
    from sklearn.metrics import roc_curve
    if labels is not None:
        panels = {'route': (scores, np.asarray(labels, dtype=bool))}
    else:
        panels = {name: ({'entropy': ent, 'P(CA)': pca}, np.asarray(y, dtype=bool))
                  for name, (ent, pca, y) in scores.items()}
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(panels), figsize=(4.6 * len(panels), 4.2), squeeze=False)
    for ax, (name, (curves, y)) in zip(axes[0], panels.items()):
        for curve, s in curves.items():
            if s is None or not len(y) or y.all() or not y.any():
                continue
            fpr, tpr, _ = roc_curve(y, s)
            ax.plot(fpr, tpr, label=f'{curve} (AUROC {auroc(s, y):.2f})')
        if not len(y) or y.all() or not y.any():
            ax.text(0.5, 0.5, 'not measured\n(needs frames with and without trouble)',
                    ha='center', va='center', fontsize=8, transform=ax.transAxes)
        ax.plot([0, 1], [0, 1], color='grey', linestyle=':', linewidth=0.8)
        ax.set_xlabel('false positive rate')
        ax.set_ylabel('true positive rate')
        ax.set_title(f'Trouble within the next second\n(label {name}: deviation from '
                     f'{LABEL_TEXT.get(name, name)})', fontsize=9)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8, loc='lower right')
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def handover_figure(path, timelines, classes):
    """Fig. 7 style timelines of hybrid runs, with the controller's spans shaded."""
    plt = _pyplot()
    names = list(timelines)
    fig, axes = plt.subplots(3, len(names), figsize=(4.2 * len(names), 6.5), squeeze=False,
                             sharex='col')
    for col, name in enumerate(names):
        entry = timelines[name]
        t = np.asarray(entry['time_s'])
        p = np.asarray(entry['probabilities'])
        ax_p, ax_e, ax_s = axes[:, col]
        for k, cls in enumerate(classes):
            ax_p.plot(t, p[:, k], label=cls, linewidth=1.0)
        ax_e.plot(t, entry['entropy'], color='k', linewidth=1.0)
        ax_s.plot(t, entry['steering'], color='tab:purple', linewidth=1.0)
        on = np.asarray([s == 'controller' for s in entry['source']])
        for ax in (ax_p, ax_e, ax_s):
            ax.fill_between(t, 0, 1, where=on, transform=ax.get_xaxis_transform(),
                            color='tab:orange', alpha=0.25, linewidth=0,
                            label='controller' if ax is ax_s else None)
            for ts in entry['switch_times_s']:
                ax.axvline(ts, color='tab:red', linewidth=0.8, linestyle='--')
        ax_p.set_ylim(-0.02, 1.02)
        ax_s.set_ylim(-1.05, 1.05)
        ax_p.set_title(f'{name} ({entry["outcome"]})', fontsize=9)
        ax_s.set_xlabel('time (s)')
        if col == 0:
            ax_p.set_ylabel('probability')
            ax_e.set_ylabel('entropy (nats)')
            ax_s.set_ylabel('steering driven (+ left)')
            ax_p.legend(fontsize=7, ncol=2)
            ax_s.legend(fontsize=7, loc='lower left')
    fig.suptitle('Hybrid: decoded decision, entropy and hand-overs (shaded: controller)')
    fig.tight_layout()
    fig.savefig(path, dpi=70)
    plt.close(fig)


# ---- the study --------------------------------------------------------------------------------
def _paths(cfg):
    from monet_ros import reference
    refs = {}
    if 'reference' in (cfg.model_path, cfg.decoder_path):
        refs = reference.verify(['monet_ref.onnx', 'decoder.json'])
    model = refs['monet_ref.onnx'] if cfg.model_path == 'reference' else cfg.model_path
    decoder = refs['decoder.json'] if cfg.decoder_path == 'reference' else cfg.decoder_path
    return pathlib.Path(model), pathlib.Path(decoder)


def _log(message):
    print(f'[study hybrid] {message}', flush=True)


def run_hybrid_study(cfg, *, repo=None):
    """Run the expert, the three drivers and the warning analysis; write ``result.json``.

    The expert drives first, only for its path through each scenario (the 'expert_path'
    label's reference); returns the dict written to ``result.json``.
    """
    from monet_ros.hashing import file_sha256
    from monet_ros.interpret.decoder import load_decoder
    from monet_ros.sim.evaluate import controller_factory, evaluate, load_policy
    from monet_ros.sim.expert import expert_factory
    from monet_ros.sim.scenarios import load_scenarios
    from monet_ros.sim.world import load_world

    out = pathlib.Path(cfg.out)
    if repo is not None and not out.is_absolute():
        out = pathlib.Path(repo) / out
    out.mkdir(parents=True, exist_ok=True)
    model_path, decoder_path = _paths(cfg)
    policy = load_policy(model_path, num_threads=cfg.threads)
    decoder = load_decoder(decoder_path)
    world = load_world(cfg.world, cfg.seed)
    scenarios = load_scenarios(world.name, world, cfg.seed, tasks=list(cfg.tasks) or None)
    if cfg.names:
        scenarios = [sc for sc in scenarios if sc.name in cfg.names]
        missing = set(cfg.names) - {sc.name for sc in scenarios}
        if missing:
            raise ValueError(f'no scenario {", ".join(sorted(missing))} in {world.name}')
    arbiter_cfg = ArbiterConfig(**cfg.arbiter)
    controllers = controller_factory()
    experts = expert_factory()
    results, traces, timings, expert_paths = {}, {}, {}, {}
    for name in ('expert', *DRIVERS):
        drivers = []

        def factory(car, seed, name=name):
            if name == 'expert':
                driver = ExpertTracer(experts(car, seed), car)
            elif name == 'monet':
                driver = MonetDriver(policy, decoder)
            elif name == 'controller':
                return controllers(car, seed)
            else:
                driver = HybridDriver(policy, decoder, controllers(car, seed),
                                      arbiter=arbiter_cfg)
            drivers.append(driver)
            return driver

        rows = []

        def progress(result, name=name, drivers=drivers, rows=rows):
            if name == 'expert':
                drivers[-1].finish()
                expert_paths[result.name] = np.asarray(drivers[-1].path)
                trace = []
            else:
                trace = drivers[-1].trace if drivers and name != 'controller' else []
            rows.append((result, trace))
            _log(f'{name:<10} {result.name:<28} {result.outcome:<10} {result.time_s:6.1f} s')

        t0 = time.perf_counter()
        res = evaluate(factory, world, scenarios, cfg.seed, policy_name=name, progress=progress)
        timings[name] = time.perf_counter() - t0
        results[name] = res.to_dict()
        traces[name] = rows
    classes = list(decoder.classes)
    acfg = asdict(cfg) | {'classes': classes, 'labels': list(LABELS)}
    for name in ('monet', 'hybrid'):
        add_expert_deviation(traces[name], expert_paths)
    warning, arrays = warning_analysis(traces['monet'], acfg)
    switches = _switches(traces['hybrid'])
    result = {'format': 'monet_ros.study.hybrid', 'world': world.name, 'seed': cfg.seed,
              'model': {'path': str(model_path), 'sha256': file_sha256(model_path)},
              'decoder': {'path': str(decoder_path), 'sha256': file_sha256(decoder_path)},
              'arbiter': asdict(arbiter_cfg), 'classes': classes,
              'per_task': {n: results[n]['per_task'] for n in DRIVERS},
              'outcomes': {n: results[n]['outcomes'] for n in DRIVERS},
              'scenarios': {n: [{'name': s['name'], 'task': s['task'], 'outcome': s['outcome'],
                                 'time_s': round(s['time_s'], 2)}
                                for s in results[n]['scenarios']] for n in DRIVERS},
              'expert': {'per_task': results['expert']['per_task'],
                         'outcomes': results['expert']['outcomes'],
                         'scenarios': [{'name': s['name'], 'task': s['task'],
                                        'outcome': s['outcome'], 'time_s': round(s['time_s'], 2),
                                        'path_points': len(expert_paths.get(s['name'], ()))}
                                       for s in results['expert']['scenarios']]},
              'switches': switches, 'warning': warning,
              'timing_s': {k: round(v, 1) for k, v in timings.items()}}
    roc_figure(out / 'roc.png', arrays)
    timelines = _timelines(traces['hybrid'])
    if timelines:
        handover_figure(out / 'handovers.png', timelines, classes)
    (out / 'config.json').write_text(json.dumps(acfg, indent=2, default=list) + '\n',
                                     encoding='utf-8')
    (out / 'result.json').write_text(json.dumps(result, indent=2) + '\n', encoding='utf-8')
    return result


def _switches(rows):
    """Hand-overs of the hybrid: total, per reason, and the controller's share of the steps."""
    per_reason, per_task, steps, on_controller = {}, {}, 0, 0
    for result, trace in rows:
        for row in trace:
            steps += 1
            on_controller += row['source'] == 'controller'
            if row['switched']:
                per_reason[row['reason']] = per_reason.get(row['reason'], 0) + 1
                per_task[result.task] = per_task.get(result.task, 0) + 1
    return {'total': sum(per_reason.values()), 'per_reason': per_reason, 'per_task': per_task,
            'controller_share': on_controller / steps if steps else None}


def _timelines(rows):
    """Return the first hybrid run per task with a hand-over, for the figure."""
    chosen = {}
    for result, trace in rows:
        if not trace or result.task in chosen:
            continue
        if any(row['source'] == 'controller' for row in trace):
            chosen[result.task] = (result, trace)
    out = {}
    for task in TASKS:
        if task not in chosen:
            continue
        result, trace = chosen[task]
        t = np.array([row['time_s'] for row in trace])
        out[f'{task}: {result.name}'] = {
            'outcome': result.outcome, 'time_s': t - t[0],
            'probabilities': [row['probabilities'] for row in trace],
            'entropy': [row['entropy'] for row in trace],
            'steering': [row['steering'] for row in trace],
            'source': [row['source'] for row in trace],
            'switch_times_s': [float(row['time_s'] - t[0]) for row in trace
                               if row['switched']]}
    return out


def report_lines(result):
    """Markdown lines of the hybrid study for study/REPORT.md."""
    lines = ['## The hybrid (issue 12): MoNet, the controller and the arbiter', '',
             f'The shipped reference model and decoder on the 35 `{result["world"]}` scenarios '
             '(`monet-ros study hybrid`; rules in docs/hybrid.md, results in '
             '`study/hybrid/`).', '',
             '| driver | ' + ' | '.join(TASKS) + ' | all | outcomes |',
             '| --- |' + ' --- |' * (len(TASKS) + 2)]
    for name in DRIVERS:
        pt = result['per_task'][name]
        outcomes = ', '.join(f'{k} {v}' for k, v in result['outcomes'][name].items() if v)
        lines.append(f'| {name} | ' + ' | '.join(
            f'{pt[t]["success"]}/{pt[t]["total"]}' for t in (*TASKS, 'all')) +
            f' | {outcomes} |')
    sw = result['switches']
    reasons = ', '.join(f'{k} {v}' for k, v in sw['per_reason'].items()) or 'none'
    share = '-' if sw['controller_share'] is None else f'{sw["controller_share"]:.0%}'
    lines += ['', f'Hand-overs in the hybrid runs: {sw["total"]} switches ({reasons}); the '
              f'controller drove {share} of the steps.', '']
    lines += _warning_lines(result)
    return lines


def _warning_lines(result):
    """Return the warning analysis's lines: a table row per trouble label, the turns' leads.

    A result written before the labels existed has only the route label (its top-level
    figures); the other labels' rows then say they are not measured in that file.
    """
    w = result['warning']
    limit = w.get('deviation_limit_m', 0.3)
    horizon = w.get('horizon_s', 1.0)
    labels = dict(w.get('labels') or {})
    labels.setdefault('route', {'frames': w['frames'], 'positive_frames': w['positive_frames'],
                                'auroc_entropy': w['auroc_entropy'],
                                'auroc_p_ca': w['auroc_p_ca']})
    lines = ['Does the entropy warn? The AUROC of the entropy and of P(CA) for trouble ahead '
             "over MoNet's own drives: a frame is positive when a collision, or a deviation "
             f'above {limit:g} m, comes within the next {horizon:g} s. The deviation is measured '
             "from the route (label `route`) or from the expert's own path through the same "
             'scenario (label `expert_path`), so that a wide pass around a box that the expert '
             'makes too is not trouble.', '',
             '| trouble label | deviation from | frames | with trouble | AUROC entropy | '
             'AUROC P(CA) |', '| --- | --- | --- | --- | --- | --- |']
    for name in LABELS:
        row = labels.get(name)
        if row is None:
            lines.append(f'| {name} | {LABEL_TEXT[name]} | not measured in this result file '
                         '(written before the label existed) | - | - | - |')
            continue
        lines.append(f'| {name} | {LABEL_TEXT[name]} | {row["frames"]} | '
                     f'{row["positive_frames"]} | {_f(row["auroc_entropy"])} | '
                     f'{_f(row["auroc_p_ca"])} |')
    expert = result.get('expert')
    if expert is not None:
        pt = expert['per_task']['all']
        lines += ['', "The expert's paths: the privileged expert (sim/expert.py) drove each "
                  f'scenario once, {pt["success"]}/{pt["total"]} successfully.']
    lines += ['', f'In the turns the entropy rises a median {_f(w["median_lead_s"], 1)} s before '
              f'the steering does ({w["leads_measured"]} of {len(w["turn_leads"])} turns with '
              'both rises).', '',
              '![ROC](hybrid/roc.png)', '', '![hand-overs](hybrid/handovers.png)', '']
    return lines


def _f(value, digits=3):
    return '-' if value is None else f'{value:.{digits}f}'


def load_result(path):
    """Return the hybrid study's result dict at ``path``, or None when it does not exist."""
    path = pathlib.Path(path)
    if not path.is_file():
        return None
    data = json.loads(path.read_text(encoding='utf-8'))
    if data.get('format') != 'monet_ros.study.hybrid':
        raise ValueError(f'{path}: not a hybrid study result')
    return data
