"""``monet-ros study report``: study/REPORT.md and its summary figures, from committed results.

Reads every ``<results_dir>/*/result.json`` (nothing else: no checkpoint, no dataset), so the
report can be rebuilt anywhere from what is committed. The paper's figures stand beside ours;
``study/NOTES.md`` (hand-written discussion) is appended when it exists.
"""
import json
import math
import pathlib

import numpy as np

from monet_ros.model.config import VARIANTS

# Paper section 4.2 (terminal similarity scores, Fig. 5 C text) and Table 1 (real car).
PAPER_SCORES = {('monet', 'latent_decision'): 1.47, ('monet_mul', 'latent_decision'): 1.58,
                ('monet_iden', 'latent_decision'): 1.29, ('vitnet', 'z_p'): 1.37,
                ('vitnet', 'z_c'): 1.15, ('monet_nolgc', 'latent_decision'): 1.0}
PAPER_SUCCESS = {'monet': {'ST': (76, 76), 'SI': (32, 32), 'LT': (8, 8), 'RT': (8, 8),
                           'CA': (18, 19)},
                 'vitnet': {'ST': (76, 76), 'SI': (32, 32), 'LT': (8, 8), 'RT': (5, 8),
                            'CA': (17, 19)}}
TASKS = ('ST', 'SI', 'LT', 'RT', 'CA')
FEATURE_NAMES = {'latent_decision': 'h_d', 'z_p': 'z_p', 'z_c': 'z_c'}
# The rows of the score table: (model, feature) in the paper's order.
SCORE_ROWS = (('monet', 'latent_decision'), ('monet_mul', 'latent_decision'),
              ('monet_iden', 'latent_decision'), ('monet_nolgc', 'latent_decision'),
              ('vitnet', 'z_p'), ('vitnet', 'z_c'), ('monet', 'z_p'))
MAX_SCORE = 4 * math.e / (math.e + 3)  # four orthogonal task clusters


def load_results(results_dir):
    """Return every run's result dict, sorted by model (VARIANTS order) then seed."""
    results = []
    for path in sorted(pathlib.Path(results_dir).glob('*/result.json')):
        data = json.loads(path.read_text(encoding='utf-8'))
        if data.get('format') != 'monet_ros.study.result':
            raise ValueError(f'{path}: not a study result')
        data['_dir'] = path.parent
        results.append(data)
    order = {m: i for i, m in enumerate(VARIANTS)}
    return sorted(results, key=lambda r: (order.get(r['model'], 99), r['seed']))


def _by_model(results):
    out = {}
    for r in results:
        out.setdefault(r['model'], []).append(r)
    return out


def scores(runs, feature):
    """Similarity scores of ``feature`` over the runs that have it (one per seed)."""
    return [r['similarity'][feature]['score'] for r in runs if feature in r['similarity']]


def lt_rt_gap(entry):
    """Largest difference between the LT and RT rows of an RSM (0: LT and RT look the same)."""
    classes = entry['classes']
    if 'LT' not in classes or 'RT' not in classes:
        return None
    m = np.asarray(entry['rsm'])
    return float(np.abs(m[classes.index('LT')] - m[classes.index('RT')]).max())


def success(runs, task):
    """(successes, total) of ``task`` summed over the runs."""
    k = sum(r['closed_loop']['per_task'][task]['success'] for r in runs)
    n = sum(r['closed_loop']['per_task'][task]['total'] for r in runs)
    return k, n


def _mean(values):
    return float(np.mean(values)) if values else None


def _f(value, digits=3):
    return '-' if value is None else f'{value:.{digits}f}'


def _rate(k, n):
    return '-' if not n else f'{k / n:.2f} ({k}/{n})'


def orderings(results):
    """Check the paper's orderings: a list of (claim, holds: bool or None, the numbers)."""
    by = _by_model(results)
    mean = {key: _mean(scores(by.get(key[0], []), key[1])) for key in SCORE_ROWS}
    checks = []

    def compare(claim, left, right, margin=0.0):
        a, b = mean.get(left), mean.get(right)
        holds = None if a is None or b is None else a > b + margin
        checks.append((claim, holds, f'{_f(a)} vs {_f(b)}'))
    compare('MoNet h_d above ViTNet z_p', ('monet', 'latent_decision'), ('vitnet', 'z_p'))
    compare('ViTNet z_p above ViTNet z_c', ('vitnet', 'z_p'), ('vitnet', 'z_c'))
    compare('MoNet h_d above MoNet-NoLGC h_d', ('monet', 'latent_decision'),
            ('monet_nolgc', 'latent_decision'))
    nolgc = mean.get(('monet_nolgc', 'latent_decision'))
    checks.append(('MoNet-NoLGC h_d near 1.0 (within 0.05)',
                   None if nolgc is None else abs(nolgc - 1.0) <= 0.05, _f(nolgc)))
    compare('MoNet-MUL h_d above MoNet h_d (paper: 1.58 vs 1.47)',
            ('monet_mul', 'latent_decision'), ('monet', 'latent_decision'))
    compare('MoNet-Iden h_d above ViTNet z_c (paper: 1.29 vs 1.15)',
            ('monet_iden', 'latent_decision'), ('vitnet', 'z_c'))
    compare('MoNet h_d above MoNet-Iden h_d (paper: 1.47 vs 1.29)',
            ('monet', 'latent_decision'), ('monet_iden', 'latent_decision'))
    gaps = [lt_rt_gap(r['similarity']['latent_decision']) for r in by.get('monet', [])
            if 'latent_decision' in r['similarity']]
    gaps = [g for g in gaps if g is not None]
    checks.append(('MoNet h_d tells LT from RT (RSM rows differ by > 0.05 in every seed)',
                   None if not gaps else min(gaps) > 0.05,
                   'row gaps ' + ', '.join(f'{g:.3f}' for g in gaps)))
    for task in ('LT', 'RT', 'CA'):
        if by.get('monet') and by.get('vitnet'):
            km, nm = success(by['monet'], task)
            kv, nv = success(by['vitnet'], task)
            holds = km / nm >= kv / nv if nm and nv else None
            checks.append((f'MoNet at least ViTNet on {task} in closed loop', holds,
                           f'{km}/{nm} vs {kv}/{nv}'))
    return checks


def _verdict(holds):
    return 'not measured' if holds is None else ('holds' if holds else 'does not hold')


def ordering_lines(results, recipe=()):
    """Return the orderings section, the recipe's finished runs beside the study's.

    The recipe's runs (``load_recipe_runs``) get a second verdict per claim where any has
    finished, and the claims whose verdict changes with the budget are named.
    """
    lines = ["## The paper's orderings", '']
    at_budget = [run['result'] for run in recipe if run['result'] is not None]
    if not at_budget:
        lines += ['| claim | here | numbers |', '| --- | --- | --- |']
        lines += [f'| {claim} | {_verdict(holds)} | {numbers} |'
                  for claim, holds, numbers in orderings(results)]
        return lines + ['']
    models = sorted({r['model'] for r in at_budget}, key=lambda m: (
        VARIANTS.index(m) if m in VARIANTS else len(VARIANTS), m))
    steps = sorted({run['steps'] for run in recipe if run['result'] is not None})
    small = sorted({int(r['budget']['steps']) for r in results if 'budget' in r})
    lines += [f"Each claim on the study's runs ({' or '.join(f'{n:,}' for n in small) or '?'} "
              "steps), and on the shipped recipe's finished runs "
              f"({' or '.join(f'{n:,}' for n in steps)} steps; {', '.join(models)} only, so a "
              'claim about another model is not measured there).', '',
              "| claim | study | numbers | at the recipe's budget | numbers |",
              '| --- | --- | --- | --- | --- |']
    recipe_checks = {claim: (holds, numbers) for claim, holds, numbers in orderings(at_budget)}
    changed = []
    for claim, holds, numbers in orderings(results):
        big, big_numbers = recipe_checks.get(claim, (None, '-'))
        lines.append(f'| {claim} | {_verdict(holds)} | {numbers} | {_verdict(big)} | '
                     f'{big_numbers} |')
        if holds is not None and big is not None and holds != big:
            changed.append(f'{claim} ({_verdict(holds)} -> {_verdict(big)})')
    lines += ['', 'Changed with the budget: ' + ('; '.join(changed) if changed else 'none') +
              '.']
    return lines + ['']


def _pyplot():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def score_figure(path, results):
    """Bar chart: our similarity scores (mean and seeds) beside the paper's, per feature."""
    plt = _pyplot()
    by = _by_model(results)
    rows = [key for key in SCORE_ROWS if scores(by.get(key[0], []), key[1])]
    fig, ax = plt.subplots(figsize=(9, 4))
    x = np.arange(len(rows))
    ours = [_mean(scores(by[m], f)) for m, f in rows]
    paper = [PAPER_SCORES.get(key, np.nan) for key in rows]
    ax.bar(x - 0.2, ours, 0.4, label='here (mean over seeds)')
    ax.bar(x + 0.2, paper, 0.4, label='paper', alpha=0.6)
    for i, (m, f) in enumerate(rows):
        ax.scatter([i - 0.2] * len(scores(by[m], f)), scores(by[m], f), color='k', s=10,
                   zorder=3)
    ax.axhline(1.0, color='grey', linestyle=':', linewidth=0.8)
    ax.set_xticks(x, [f'{m}\n{FEATURE_NAMES[f]}' for m, f in rows], fontsize=8)
    ax.set_ylabel('similarity score')
    ax.set_ylim(0.9, max(1.7, max(ours) + 0.05))
    ax.legend(fontsize=8)
    ax.set_title('Task specificity on held-out frames (1.0 = the same for every task)')
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def success_figure(path, results):
    """Draw grouped bars: closed-loop success rate per task and model, summed over seeds."""
    plt = _pyplot()
    by = _by_model(results)
    models = list(by)
    fig, ax = plt.subplots(figsize=(9, 4))
    width = 0.8 / max(1, len(models))
    for i, m in enumerate(models):
        rates = []
        for task in TASKS:
            k, n = success(by[m], task)
            rates.append(k / n if n else np.nan)
        ax.bar(np.arange(len(TASKS)) + (i - (len(models) - 1) / 2) * width, rates, width,
               label=m)
    ax.set_xticks(range(len(TASKS)), TASKS)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel('success rate')
    ax.legend(fontsize=8, ncol=3)
    ax.set_title('Closed loop on the held-out world (all seeds together)')
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _hours(seconds):
    return f'{seconds / 60:.0f} min' if seconds < 5400 else f'{seconds / 3600:.1f} h'


# The shipped recipe's training stages in order (tools/build_reference.sh): base, then the
# fine-tunes; the last one's result is the run's, and `judge` drives its export on the second
# held-out world too.
RECIPE_STAGES = ('stage1', 'stage2', 'stage3', 'stage4', 'stage5')


def _yaml_steps(path):
    import yaml
    return int((yaml.safe_load(path.read_text(encoding='utf-8')) or {}).get('max_steps', 0))


def load_recipe_runs(reference_dir):
    """Return the runs of the shipped recipe kept in ``reference_dir`` (study/reference/).

    Each ``rebuild-seed<N>/`` (MoNet) or ``rebuild-<model>-seed<N>/`` folder that
    tools/build_reference.sh keeps: {'model', 'seed', 'dir', 'done': [stages], 'steps' (base
    and every finished fine-tune), 'batch_size', 'result' (the last stage's result.json, or
    None before stage 5), 'judge' (judge/promote.json, or None)}.
    """
    runs = []
    for d in sorted(pathlib.Path(reference_dir).glob('rebuild-*seed*')):
        name = d.name[len('rebuild-'):]
        model, _, seed = name.rpartition('seed')
        model = model.rstrip('-') or 'monet'
        if not seed.isdigit() or not (d / 'done_data.json').is_file():
            continue
        steps = _yaml_steps(d / 'base2_config.yaml') if (d / 'base2_config.yaml').is_file() \
            else 0
        done = [s for s in ('base', *RECIPE_STAGES) if (d / f'done_{s}.json').is_file()]
        results = {stage: json.loads((d / stage / 'result.json').read_text(encoding='utf-8'))
                   for stage in RECIPE_STAGES if (d / stage / 'result.json').is_file()}
        steps += sum(int(r['budget']['steps']) for r in results.values())
        result = results.get(RECIPE_STAGES[-1])
        batch = int(result['budget']['batch_size']) if result else None
        judge = d / 'judge' / 'promote.json'
        runs.append({'model': model, 'seed': int(seed), 'dir': d, 'done': done, 'steps': steps,
                     'batch_size': batch, 'result': result,
                     'judge': json.loads(judge.read_text(encoding='utf-8'))
                     if judge.is_file() else None})
    return sorted(runs, key=lambda r: (VARIANTS.index(r['model']) if r['model'] in VARIANTS
                                       else len(VARIANTS), r['model'], r['seed']))


def _candidate_world(judge, world):
    """{task: (successes, total)} of the judged candidate on ``world``, summed over seeds."""
    out = {}
    for run in judge.get('runs', []):
        if run.get('world') != world:
            continue
        for task, v in run['candidate']['per_task'].items():
            k, n = out.get(task, (0, 0))
            out[task] = (k + int(v['success']), n + int(v['total']))
    return out


def recipe_lines(runs):
    """Return the report's section on the shipped recipe's runs (``load_recipe_runs``)."""
    if not runs:
        return []
    lines = ["## At the shipped recipe's budget (issue 22)", '',
             'The same recipe as the shipped model (`tools/build_reference.sh`: base, five '
             'fine-tunes, three DAgger rounds), trained per model and seed, judged as the study '
             'judges (held-out frames and the `heldout` world) after its last stage, and by '
             '`monet-ros promote` on `heldout2` too (evaluation seeds 0 and 1, summed, with the '
             "car's camera noise, `--sensor-noise`: without it the two seeds drive MoNet the same "
             'way, and a judge that ran so is marked noiseless; docs/model.md, "Evaluation '
             'seeds"). Kept in `study/reference/rebuild-*`; the steps count the base and every '
             'fine-tune.', '',
             "| run | steps x batch | share of the paper's | feature | held-out score | "
             'validation score | LT/RT row gap | decoder held-out | heldout | heldout2 | '
             'judge |', '| --- |' + ' --- |' * 10]
    unfinished = []
    for run in runs:
        r = run['result']
        if r is None:
            unfinished.append(f'{run["model"]}-{run["seed"]} (done: '
                              f'{", ".join(run["done"]) or "data"})')
            continue
        feature = 'latent_decision' if 'latent_decision' in r['similarity'] else 'z_p'
        sim = r['similarity'][feature]
        d = r['decoder']
        pt = r['closed_loop']['per_task']
        share = run['steps'] * run['batch_size'] / r['budget']['paper_samples']
        judge = run['judge']
        if judge is not None:
            h2 = _candidate_world(judge, 'heldout2')
            second = ', '.join(f'{t} {k}/{n}' for t, (k, n) in h2.items() if t != 'all') + \
                f'; all {h2["all"][0]}/{h2["all"][1]}' if h2 else '-'
            verdict = judge.get('verdict', '-')
            if not any((judge.get('sensor') or {}).values()):
                verdict += ' (noiseless)'
        else:
            second, verdict = '-', 'not judged'
        gap = lt_rt_gap(sim)
        lines.append(
            f'| {run["model"]}-{run["seed"]} | {run["steps"]} x {run["batch_size"]} | '
            f'{share:.2e} | {FEATURE_NAMES[feature]} | {_f(sim["score"])} | '
            f'{_f(r["validation"].get("val_hd_score"))} | {_f(gap)} | '
            f'{_rate(d["heldout_correct"], d["heldout_total"])} | '
            + ', '.join(f'{t} {pt[t]["success"]}/{pt[t]["total"]}' for t in TASKS)
            + f'; all {pt["all"]["success"]}/{pt["all"]["total"]} | {second} | {verdict} |')
    if unfinished:
        lines += ['', 'Still training: ' + '; '.join(unfinished) + '.']
    return lines + ['']


def build_report(results, *, study_dir, notes=None, figure_dir=None, expected=None,
                 hybrid=None, recipe=None):
    """Return the markdown of the report (and draw its figures into ``figure_dir``).

    ``expected`` lists the study's run names; those without a result are named as missing.
    ``hybrid`` is the result of ``monet-ros study hybrid`` (study/hybrid.py), when there is one;
    ``recipe`` the shipped recipe's runs (``load_recipe_runs``).
    """
    study_dir = pathlib.Path(study_dir)
    by = _by_model(results)
    lines = ['# MoNet study: five models, measured here', '',
             'Generated by `monet-ros study report` from `study/results/*/result.json`; do not '
             'edit by hand (the discussion is `study/NOTES.md`, appended below). Every rate '
             'gives its counts. "Held-out" means the `heldout` world, which no run trains on.', '']
    if not results:
        return '\n'.join(lines + ['No finished runs yet.', ''])
    if figure_dir is not None:
        figure_dir = pathlib.Path(figure_dir)
        figure_dir.mkdir(parents=True, exist_ok=True)
        score_figure(figure_dir / 'scores.png', results)
        success_figure(figure_dir / 'success.png', results)
    if expected is None:
        expected = [f'{m}-{s}' for m in VARIANTS for s in sorted({r['seed'] for r in results})]
    done = {r['name'] for r in results}
    missing = [name for name in expected if name not in done]
    if missing:
        lines += [f'**Incomplete:** runs not finished yet: {", ".join(missing)}.', '']

    lines += ['## Budget and time', '',
              "| run | steps x batch | samples | share of the paper's | precision | train | "
              'features | closed loop |', '| --- | --- | --- | --- | --- | --- | --- | --- |']
    for r in results:
        b, t = r['budget'], r['timing_s']
        lines.append(f'| {r["name"]} | {b["steps"]} x {b["batch_size"]} | {b["samples"]} | '
                     f'{b["fraction_of_paper"]:.2e} | {b["precision"]}, {b["threads"]} thread | '
                     f'{_hours(t["train"])} | {_hours(t["features"])} | '
                     f'{_hours(t["closed_loop"])} |')
    first = results[0]
    lines += ['', f'The paper trains {first["budget"]["paper_samples"]:,} samples (650k steps at '
              'batch 512). Machine: ' + str(first['machine'].get('cpu')) + f', '
              f'{first["machine"].get("cores")} cores; torch {first["versions"].get("torch")}.',
              '']

    lines += ['## Task specificity: similarity score on held-out frames', '',
              f'1.0 when a feature looks the same for every task; {MAX_SCORE:.2f} for four '
              'orthogonal task clusters. Mean over seeds, each seed in brackets.', '',
              '| model | feature | here | seeds | LT/RT row gap | paper |',
              '| --- | --- | --- | --- | --- | --- |']
    for model, feature in SCORE_ROWS:
        runs = by.get(model, [])
        vals = scores(runs, feature)
        if not vals:
            continue
        gaps = [lt_rt_gap(r['similarity'][feature]) for r in runs if feature in r['similarity']]
        gap = ', '.join(_f(g) for g in gaps)
        paper = PAPER_SCORES.get((model, feature))
        lines.append(f'| {model} | {FEATURE_NAMES[feature]} | {_f(_mean(vals))} | '
                     f'{", ".join(_f(v) for v in vals)} | {gap} | {_f(paper, 2)} |')
    lines += ['', 'Frames per task (first run): ' + ', '.join(
        f'{c} {n}' for c, n in first['similarity'][next(iter(first['similarity']))]
        ['counts'].items()) + '.', '']

    lines += ['## Decoder accuracy and imitation error', '',
              'The decoder (linear SVM + Platt) is fitted on the validation split of the '
              'training worlds and scored on the held-out frames.', '',
              '| run | decoded feature | held-out accuracy | CV accuracy (val) | val L1 | '
              'held-out L1 steer / throttle |', '| --- | --- | --- | --- | --- | --- |']
    for r in results:
        d, v = r['decoder'], r['validation']
        lines.append(f'| {r["name"]} | {FEATURE_NAMES[d["feature"]]} | '
                     f'{_rate(d["heldout_correct"], d["heldout_total"])} | '
                     f'{_f(d["cv_accuracy"])} | {_f(v["val_l1"], 4)} | '
                     f'{_f(v["heldout_l1"]["steer"], 4)} / {_f(v["heldout_l1"]["throttle"], 4)} |')

    lines += ['', '## Closed loop: success per task on the 35 held-out scenarios', '',
              "Counts are summed over seeds (7 scenarios per task per seed). The paper's "
              'figures are from the real car (16 episodes, 143 tasks), so they compare only '
              'in ordering.', '',
              '| model | ' + ' | '.join(TASKS) + ' | all |',
              '| --- |' + ' --- |' * (len(TASKS) + 1)]
    for model, runs in by.items():
        cells = [_rate(*success(runs, t)) for t in (*TASKS, 'all')]
        lines.append(f'| {model} | ' + ' | '.join(cells) + ' |')
        if model in PAPER_SUCCESS:
            paper = PAPER_SUCCESS[model]
            lines.append(f'| {model} (paper) | ' + ' | '.join(
                _rate(*paper[t]) for t in TASKS) + ' | - |')
    lines += ['', 'Per seed:', '', '| run | ' + ' | '.join(TASKS) + ' | outcomes |',
              '| --- |' + ' --- |' * (len(TASKS) + 1)]
    for r in results:
        pt = r['closed_loop']['per_task']
        outcomes = ', '.join(f'{k} {v}' for k, v in r['closed_loop']['outcomes'].items() if v)
        lines.append(f'| {r["name"]} | ' + ' | '.join(
            f'{pt[t]["success"]}/{pt[t]["total"]}' for t in TASKS) + f' | {outcomes} |')

    lines += [''] + ordering_lines(results, recipe or [])
    lines += recipe_lines(recipe or [])
    lines += ['## Figures', '']
    if figure_dir is not None:
        rel = figure_dir.relative_to(study_dir) if figure_dir.is_relative_to(study_dir) \
            else figure_dir
        lines += [f'![similarity scores]({rel}/scores.png)', '',
                  f'![closed-loop success]({rel}/success.png)', '']
    lines += ['Per run (RSM heat maps, t-SNE of the decoded feature coloured by task, Fig. 7 '
              'style timelines of one held-out scenario per task, learning curves):', '']
    for r in results:
        d = pathlib.Path(r['_dir'])
        rel = d.relative_to(study_dir) if d.is_relative_to(study_dir) else d
        lines.append(f'- {r["name"]}: [RSM]({rel}/rsm.png), [t-SNE]({rel}/tsne.png), '
                     f'[timeline]({rel}/timeline.png), '
                     f'[learning curves]({rel}/learning_curves.png)')
    lines.append('')
    if hybrid is not None:
        from monet_ros.study.hybrid import report_lines
        lines += report_lines(hybrid)
    if notes:
        lines += ['## Notes', '', notes.strip(), '']
    return '\n'.join(lines)


def write_report(study, *, out=None):
    """Write study/REPORT.md (or ``out``) and study/figures/; return the report's path."""
    results_dir = study.path(study.results_dir)
    study_dir = results_dir.parent
    out = pathlib.Path(out) if out else study_dir / 'REPORT.md'
    notes_path = study_dir / 'NOTES.md'
    notes = notes_path.read_text(encoding='utf-8') if notes_path.is_file() else None
    from monet_ros.study.hybrid import load_result
    text = build_report(load_results(results_dir), study_dir=out.parent, notes=notes,
                        figure_dir=out.parent / 'figures',
                        expected=[name for _, _, name in study.run_names()],
                        hybrid=load_result(study_dir / 'hybrid' / 'result.json'),
                        recipe=load_recipe_runs(study_dir / 'reference'))
    out.write_text(text, encoding='utf-8')
    return out
