"""monet-ros study: a tiny study end to end (train, resume, judge, report) on real shards."""
import json

import numpy as np
import pytest
import yaml

from monet_ros import cli
from monet_ros.study.config import load_study_config, train_config
from monet_ros.study.report import (build_report, load_recipe_runs, load_results, orderings,
                                    recipe_lines)

IMAGE = 96
TINY_MODEL = {'image_size': IMAGE, 'cnn_channels': 8, 'attn_dim': 8, 'map_feature_dim': 8,
              'planning_token_dim': 8, 'latent_dim': 4, 'control_pre_hidden': [16],
              'attn_dropout': 0.0}


@pytest.fixture(scope='module')
def shards(tmp_path_factory):
    root = tmp_path_factory.mktemp('study_data')
    for name, world, seed in (('train', 'env1', 1), ('heldout', 'heldout', 2)):
        assert cli.main(['collect', '--out', str(root / f'{name}_bag'), '--world', world,
                         '--minutes', '0.4', '--seed', str(seed), '-o', 'fsync=false',
                         '--quiet']) == 0
    assert cli.main(['build-dataset', str(root / 'train_bag'), '--out', str(root / 'ds'),
                     '--image-size', str(IMAGE), '--block-s', '3', '--quiet']) == 0
    assert cli.main(['build-dataset', str(root / 'heldout_bag'), '--out',
                     str(root / 'ds_heldout'), '--image-size', str(IMAGE), '--val-fraction', '0',
                     '--quiet']) == 0
    return root


def _study_yaml(root, shards, *, models, steps):
    cfg = {'name': 'tiny', 'data': str(shards / 'ds'), 'heldout_data': str(shards / 'ds_heldout'),
           'runs_dir': str(root / 'runs'), 'results_dir': str(root / 'study' / 'results'),
           'models': models, 'seeds': [0], 'features_limit': 200, 'decoder_limit': 200,
           'tsne_points': 100, 'eval_tasks': ['CA'], 'threads': 1,
           'train': {'model': TINY_MODEL, 'batch_size': 16, 'max_steps': steps,
                     'eval_every': 4, 'checkpoint_every': 4, 'val_batch_size': 64,
                     'max_val_batches': 2, 'precision': 'fp32',
                     'loss': {'lambda_lgc': 1.0, 'pair_features': 'centred'},
                     'data': {'augment': {'min_shift_px': 20, 'max_shift_px': 40}}}}
    path = root / 'study.yaml'
    path.write_text(yaml.safe_dump(cfg))
    return path


def test_study_config_sets_model_seed_and_data_per_run(tmp_path):
    path = tmp_path / 's.yaml'
    path.write_text(yaml.safe_dump({'models': ['vitnet'], 'seeds': [3],
                                    'train': {'batch_size': 8, 'loss': {'lambda_lgc': 1.0}}}))
    study = load_study_config(path)
    cfg = train_config(study, 'vitnet', 3)
    assert (cfg.model.variant, cfg.seed, cfg.batch_size, cfg.loss.lambda_lgc) == \
        ('vitnet', 3, 8, 1.0)
    assert cfg.data.source.endswith('data/study/ds')
    path.write_text(yaml.safe_dump({'train': {'seed': 1}}))
    with pytest.raises(ValueError, match='may not set'):
        load_study_config(path)
    path.write_text(yaml.safe_dump({'models': ['monet', 'resnet']}))
    with pytest.raises(ValueError, match='resnet'):
        load_study_config(path)


@pytest.mark.slow
# About 80 s of CPU (two study runs in this process): on 4 workers sharing the 2 cores that took
# 300 s and more of wall time, pytest.ini's limit; 600 s is still a hang's limit.
@pytest.mark.timeout(600)
def test_tiny_study_runs_resumes_and_reports(tmp_path, shards, capsys, monkeypatch):
    from figure_checks import assert_not_blank, saved_figures
    figures = saved_figures(monkeypatch)
    config = _study_yaml(tmp_path, shards, models=['monet', 'vitnet'], steps=8)
    # A run cut off at step 4 (as by the end of a session) ...
    assert cli.main(['study', 'run', '--config', str(config), '--model', 'monet',
                     '-o', 'train.stop_step=4']) == 0
    first = json.loads((tmp_path / 'study/results/monet-0/result.json').read_text())
    assert first['budget']['steps'] == 4
    # ... is judged again at its full budget only when forced; a new run resumes at step 4.
    assert cli.main(['study', 'run', '--config', str(config), '--force']) == 0
    out = capsys.readouterr().out
    assert 'monet-0: resuming at step 4 of 8' in out
    results = load_results(tmp_path / 'study/results')
    assert [r['name'] for r in results] == ['monet-0', 'vitnet-0']
    monet, vitnet = results
    assert monet['budget']['steps'] == 8 and monet['budget']['samples'] == 8 * 16
    sessions = monet['timing_s']['train_sessions']
    assert [(s['from_step'], s['to_step']) for s in sessions] == [(0, 4), (4, 8)]
    # MoNet is judged on h_d, z_p and z_c; ViTNet on z_p and z_c (no planning module).
    assert set(monet['similarity']) == {'latent_decision', 'z_p', 'z_c'}
    assert set(vitnet['similarity']) == {'z_p', 'z_c'}
    assert vitnet['decoder']['feature'] == 'z_c'
    for r in results:
        for entry in r['similarity'].values():
            k = len(entry['classes'])
            assert 1.0 - 1e-9 <= entry['score'] <= k * np.e / (np.e + k - 1) + 1e-9
            assert np.allclose(np.asarray(entry['rsm']).sum(axis=1), 1.0, atol=1e-4)
        ca = r['closed_loop']['per_task']['CA']
        assert ca['total'] == 7 and 0 <= ca['success'] <= 7
        assert r['closed_loop']['per_task']['ST']['total'] == 0
        assert r['decoder']['heldout_total'] > 0
        for name in ('rsm.png', 'tsne.png', 'timeline.png', 'learning_curves.png',
                     'metrics.csv', 'config.yaml', 'timelines.json'):
            assert (tmp_path / 'study/results' / r['name'] / name).is_file(), name
    # The figures show what they say: an RSM panel per feature, t-SNE points, learning curves.
    titles = [fig.texts[0].get_text() if fig.texts else '' for fig in figures]
    rsm = figures[titles.index('monet-0: RSM on held-out frames')]
    assert [ax.get_title().split(':')[0] for ax in rsm.axes if ax.images] == \
        ['latent_decision', 'z_p', 'z_c']
    tsne = next(f for f in figures if f.axes and 't-SNE' in f.axes[0].get_title())
    assert sum(len(c.get_offsets()) for c in tsne.axes[0].collections) > 10
    for name in ('rsm.png', 'tsne.png', 'timeline.png', 'learning_curves.png'):
        assert_not_blank(tmp_path / 'study/results/monet-0' / name)
    # The metrics CSV has the h_d columns the trainer logs at every evaluation.
    header = (tmp_path / 'study/results/monet-0/metrics.csv').read_text().splitlines()[0]
    for column in ('val_hd_score', 'val_hd_mean_energy', 'lgc_positive_fraction'):
        assert column in header
    # A finished run is skipped.
    assert cli.main(['study', 'run', '--config', str(config), '--model', 'vitnet']) == 0
    assert 'vitnet-0: finished earlier' in capsys.readouterr().out

    assert cli.main(['study', 'report', '--config', str(config)]) == 0
    report = (tmp_path / 'study' / 'REPORT.md').read_text()
    assert '| monet | h_d |' in report and '| vitnet | z_c |' in report
    assert 'Incomplete' not in report  # both runs of this study are finished
    assert_not_blank(tmp_path / 'study/figures/scores.png')
    assert_not_blank(tmp_path / 'study/figures/success.png')


def _result(model, seed, scores, success):
    sim = {f: {'score': s, 'classes': ['ST', 'LT', 'RT', 'CA'], 'counts': {'ST': 5},
               'rsm': np.eye(4).tolist() if f == 'latent_decision' else
               np.full((4, 4), 0.25).tolist()}
           for f, s in scores.items()}
    per_task = {t: {'success': success.get(t, 0), 'total': 7} for t in
                ('ST', 'SI', 'LT', 'RT', 'CA', 'all')}
    return {'model': model, 'seed': seed, 'name': f'{model}-{seed}', 'similarity': sim,
            'closed_loop': {'per_task': per_task, 'outcomes': {}}}


def test_orderings_say_which_claims_hold():
    results = [_result('monet', 0, {'latent_decision': 1.4, 'z_p': 1.1}, {'CA': 6, 'RT': 7}),
               _result('vitnet', 0, {'z_p': 1.2, 'z_c': 1.3}, {'CA': 3, 'RT': 7}),
               _result('monet_nolgc', 0, {'latent_decision': 1.01}, {})]
    verdicts = {claim: holds for claim, holds, _ in orderings(results)}
    assert verdicts['MoNet h_d above ViTNet z_p'] is True
    assert verdicts['ViTNet z_p above ViTNet z_c'] is False
    assert verdicts['MoNet-NoLGC h_d near 1.0 (within 0.05)'] is True
    assert verdicts['MoNet-MUL h_d above MoNet h_d (paper: 1.58 vs 1.47)'] is None
    assert verdicts['MoNet at least ViTNet on CA in closed loop'] is True
    assert verdicts['MoNet h_d tells LT from RT (RSM rows differ by > 0.05 in every seed)']


def test_report_without_results_says_so(tmp_path):
    assert 'No finished runs yet.' in build_report([], study_dir=tmp_path)


def test_report_names_the_runs_not_finished():
    results = [dict(_result('monet', 0, {'latent_decision': 1.3}, {}), _dir='r/monet-0',
                    budget={'steps': 1, 'batch_size': 1, 'samples': 1, 'paper_samples': 2,
                            'fraction_of_paper': 0.5, 'precision': 'fp32', 'threads': 1},
                    timing_s={'train': 1.0, 'features': 1.0, 'closed_loop': 1.0},
                    machine={}, versions={},
                    decoder={'feature': 'latent_decision', 'heldout_correct': 1,
                             'heldout_total': 2, 'cv_accuracy': 0.5},
                    validation={'val_l1': 0.1, 'heldout_l1': {'steer': 0.1, 'throttle': 0.1}})]
    text = build_report(results, study_dir='.', expected=['monet-0', 'monet-1', 'vitnet-0'])
    assert 'runs not finished yet: monet-1, vitnet-0.' in text


def _kept_run(root, name, stages, *, judge=None):
    """A study/reference/rebuild-* folder as tools/build_reference.sh keeps it."""
    d = root / name
    d.mkdir(parents=True)
    (d / 'done_data.json').write_text('{}')
    (d / 'base2_config.yaml').write_text('batch_size: 32\nmax_steps: 3500\n')
    for stage, steps in stages:
        (d / f'done_{stage}.json').write_text('{}')
        if stage == 'base':
            continue
        r = dict(_result('monet', 0, {'latent_decision': 1.3}, {}),
                 budget={'steps': steps, 'batch_size': 32, 'paper_samples': 332_800_000},
                 decoder={'heldout_correct': 2339, 'heldout_total': 3000},
                 validation={'val_hd_score': 1.503})
        r['closed_loop']['per_task'] = {t: {'success': 6 if t == 'CA' else 7, 'total': 7}
                                        for t in ('ST', 'SI', 'LT', 'RT', 'CA')}
        r['closed_loop']['per_task']['all'] = {'success': 34, 'total': 35}
        (d / stage).mkdir()
        (d / stage / 'result.json').write_text(json.dumps(r))
    if judge is not None:
        (d / 'judge').mkdir()
        (d / 'judge' / 'promote.json').write_text(json.dumps(judge))
    return d


def test_the_recipe_runs_section_reads_the_kept_stages(tmp_path):
    """The last stage's figures with the steps of every stage; heldout2 from the judge."""
    fine = [('base', 0), ('stage1', 2500), ('stage2', 1500), ('stage3', 1500), ('stage4', 1500),
            ('stage5', 600)]
    per_task = {t: {'success': 7 if t != 'CA' else 5, 'total': 7}
                for t in ('ST', 'SI', 'LT', 'RT', 'CA')}
    per_task['all'] = {'success': 33, 'total': 35}
    judge = {'verdict': 'refused', 'sensor': {'noise_std': 2.0, 'brightness_jitter': 0.05},
             'runs': [
        {'world': w, 'seed': s, 'candidate': {'per_task': per_task}, 'baseline': {}}
        for w in ('heldout', 'heldout2') for s in (0, 1)]}
    _kept_run(tmp_path, 'rebuild-seed0', fine, judge=judge)
    _kept_run(tmp_path, 'rebuild-seed1', fine[:4])
    _kept_run(tmp_path, 'rebuild-vitnet-seed0', [])
    (tmp_path / 'rebuild-seed0' / 'first-run').mkdir()       # records of a lost run: not a run
    runs = load_recipe_runs(tmp_path)
    assert [(r['model'], r['seed']) for r in runs] == [('monet', 0), ('monet', 1), ('vitnet', 0)]
    assert runs[0]['steps'] == 11_100 and runs[1]['steps'] == 3500 + 2500 + 1500 + 1500
    assert runs[1]['result'] is None and runs[1]['done'] == ['base', 'stage1', 'stage2', 'stage3']
    text = '\n'.join(recipe_lines(runs))
    row = next(ln for ln in text.splitlines() if ln.startswith('| monet-0 |'))
    assert '| 11100 x 32 | 1.07e-03 | h_d | 1.300 | 1.503 |' in row
    assert ('| 1.000 | 0.78 (2339/3000) | ST 7/7, SI 7/7, LT 7/7, RT 7/7, CA 6/7; all 34/35 |'
            in row)
    # heldout2 summed over the two evaluation seeds, and the judge's verdict.
    assert row.endswith('| ST 14/14, SI 14/14, LT 14/14, RT 14/14, CA 10/14; all 66/70 '
                        '| refused |')
    # A judge without camera noise (or from before the field) drove one evaluation twice.
    judge.pop('sensor')
    _kept_run(tmp_path / 'old', 'rebuild-seed0', fine, judge=judge)
    old = '\n'.join(recipe_lines(load_recipe_runs(tmp_path / 'old')))
    assert '| refused (noiseless) |' in old
    assert 'Still training: monet-1 (done: base, stage1, stage2, stage3); vitnet-0 (done: data).' \
        in text
    assert recipe_lines([]) == []


def test_orderings_at_the_recipe_s_budget_sit_beside_the_study_s():
    """With finished recipe runs each claim gets a second verdict, and the changes are named."""
    from monet_ros.study.report import ordering_lines
    small = [dict(_result('monet', 0, {'latent_decision': 1.2}, {'CA': 0}),
                  budget={'steps': 1000}),
             dict(_result('vitnet', 0, {'z_p': 1.05, 'z_c': 1.06}, {'CA': 0}),
                  budget={'steps': 1000})]
    big = [_result('monet', 0, {'latent_decision': 1.3}, {'CA': 6}),
           _result('vitnet', 0, {'z_p': 1.07, 'z_c': 1.05}, {'CA': 6})]
    recipe = [{'result': r, 'steps': 11_100} for r in big] + [{'result': None, 'steps': 3500}]
    lines = ordering_lines(small, recipe)
    assert "| claim | study | numbers | at the recipe's budget | numbers |" in lines
    row = next(ln for ln in lines if ln.startswith('| ViTNet z_p above ViTNet z_c |'))
    assert row == ('| ViTNet z_p above ViTNet z_c | does not hold | 1.050 vs 1.060 | holds | '
                   '1.070 vs 1.050 |')
    assert '(1,000 steps)' in lines[2] and '(11,100 steps; monet, vitnet only' in lines[2]
    nolgc = next(ln for ln in lines if ln.startswith('| MoNet h_d above MoNet-NoLGC'))
    assert nolgc.endswith('| not measured | 1.200 vs - | not measured | 1.300 vs - |')
    assert lines[-2] == ('Changed with the budget: ViTNet z_p above ViTNet z_c (does not hold '
                         '-> holds).')
    # Without a finished recipe run the section is the study's alone, as before.
    plain = ordering_lines(small, [{'result': None, 'steps': 3500}])
    assert plain[2] == '| claim | here | numbers |' and not any('Changed' in ln for ln in plain)
