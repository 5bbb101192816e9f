"""``monet-ros study hybrid``: MoNet alone, the controller alone and the hybrid, held-out world.

Issue 12's measurements (docs/hybrid.md): closed-loop success per task on the 35 held-out
scenarios for the three drivers, with counts; and whether the decoded decision warns before
trouble: the AUROC of the entropy (and of P(CA)) for "a collision, or a deviation from the
route above ``deviation_limit_m``, within the next ``horizon_s``", over MoNet's own drives, and
how much earlier than the steering the entropy rises in the turns (paper section 5).

Every driver runs through the offline evaluator (sim/evaluate.py) on the car's own inference
path: the MoNet ONNX model with its decoder, the controller localising itself from the scan
(sim/evaluate.ControllerDriver), the arbiter core of the arbiter node (control/arbiter.py) with
the node's default rules. The labels of the AUROC (deviation, collision) are the simulator's
ground truth; no driver reads them. Results go to ``study/hybrid/`` (``result.json``,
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
    # "Trouble" within the next horizon_s: a collision, or a deviation above this from the route.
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
                           'deviation_m': _deviation(obs), 'task': obs.task})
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
                           'ttc_s': None if math.isinf(ttc) else float(ttc)})
        return result.command.steering, result.command.throttle


# ---- the warning analysis ---------------------------------------------------------------------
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
    """AUROC of entropy and P(CA) for trouble ahead, and the entropy's lead in the turns.

    ``runs`` is [(ScenarioResult, MonetDriver.trace)] of MoNet alone; the CA class index comes
    from ``cfg.classes``.
    """
    ca = cfg['classes'].index('CA') if 'CA' in cfg['classes'] else None
    entropy, p_ca, labels, leads = [], [], [], []
    for result, trace in runs:
        if not trace:
            continue
        t = np.array([row['time_s'] for row in trace])
        t = t - t[0]
        end = result.time_s if result.outcome == 'collision' else None
        y = trouble_labels(t, [row['deviation_m'] for row in trace], collided_at=end,
                           horizon_s=cfg['horizon_s'], limit_m=cfg['deviation_limit_m'])
        labels.append(y)
        entropy.append([row['entropy'] for row in trace])
        if ca is not None:
            p_ca.append([row['probabilities'][ca] for row in trace])
        if result.task in TURNS:
            t_h = rise_time(t, [row['entropy'] for row in trace], by=cfg['entropy_rise'],
                            baseline_s=cfg['baseline_s'])
            t_s = rise_time(t, [row['steering'] for row in trace], by=cfg['steering_rise'],
                            baseline_s=cfg['baseline_s'])
            leads.append({'scenario': result.name, 'task': result.task,
                          'entropy_rise_s': t_h, 'steering_rise_s': t_s,
                          'lead_s': None if t_h is None or t_s is None else t_s - t_h})
    y = np.concatenate(labels) if labels else np.zeros(0, dtype=bool)
    out = {'frames': int(len(y)), 'positive_frames': int(y.sum()),
           'auroc_entropy': auroc(np.concatenate(entropy), y) if entropy else None,
           'auroc_p_ca': auroc(np.concatenate(p_ca), y) if p_ca else None,
           'turn_leads': leads}
    known = [row['lead_s'] for row in leads if row['lead_s'] is not None]
    out['median_lead_s'] = float(np.median(known)) if known else None
    out['leads_measured'] = len(known)
    return out, (np.concatenate(entropy) if entropy else None,
                 np.concatenate(p_ca) if p_ca else None, y)


# ---- figures ----------------------------------------------------------------------------------
def _pyplot():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def roc_figure(path, scores, labels):
    """ROC curves of the entropy and P(CA) for trouble within the horizon."""
    from sklearn.metrics import roc_curve
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(4.6, 4.2))
    for name, s in scores.items():
        if s is None or labels.all() or not labels.any():
            continue
        fpr, tpr, _ = roc_curve(labels, s)
        ax.plot(fpr, tpr, label=f'{name} (AUROC {auroc(s, labels):.2f})')
    ax.plot([0, 1], [0, 1], color='grey', linestyle=':', linewidth=0.8)
    ax.set_xlabel('false positive rate')
    ax.set_ylabel('true positive rate')
    ax.set_title('Trouble within the next second')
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
    """Run the three drivers and the warning analysis; write and return ``result.json``'s dict."""
    from monet_ros.hashing import file_sha256
    from monet_ros.interpret.decoder import load_decoder
    from monet_ros.sim.evaluate import controller_factory, evaluate, load_policy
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
    results, traces, timings = {}, {}, {}
    for name in DRIVERS:
        drivers = []

        def factory(car, seed, name=name):
            if name == 'monet':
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
            trace = drivers[-1].trace if drivers and name != 'controller' else []
            rows.append((result, trace))
            _log(f'{name:<10} {result.name:<28} {result.outcome:<10} {result.time_s:6.1f} s')

        t0 = time.perf_counter()
        res = evaluate(factory, world, scenarios, cfg.seed, policy_name=name, progress=progress)
        timings[name] = time.perf_counter() - t0
        results[name] = res.to_dict()
        traces[name] = rows
    classes = list(decoder.classes)
    acfg = asdict(cfg) | {'classes': classes}
    warning, (ent, pca, labels) = warning_analysis(traces['monet'], acfg)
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
              'switches': switches, 'warning': warning,
              'timing_s': {k: round(v, 1) for k, v in timings.items()}}
    roc_figure(out / 'roc.png', {'entropy': ent, 'P(CA)': pca}, labels)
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
    w = result['warning']
    lines += [f'Does the entropy warn? Over MoNet\'s own drives ({w["frames"]} frames, '
              f'{w["positive_frames"]} with a collision or a deviation above 0.3 m within the '
              f'next second): AUROC of the entropy {_f(w["auroc_entropy"])}, of P(CA) '
              f'{_f(w["auroc_p_ca"])}. In the turns the entropy rises a median '
              f'{_f(w["median_lead_s"], 1)} s before the steering does '
              f'({w["leads_measured"]} of {len(w["turn_leads"])} turns with both rises).', '',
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
