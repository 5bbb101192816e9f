"""``monet-ros study``: train and judge the five models (``run``), then write the report.

    monet-ros study run [--model monet] [--seed 0]    # every unfinished run of study.yaml
    monet-ros study report                            # study/REPORT.md from study/results/
    monet-ros study hybrid [--tasks CA] [-o arbiter.ttc_handover_s=1]   # MoNet, controller,
                                                      # hybrid (study/hybrid/, docs/hybrid.md)

A run cut off (end of a session) resumes from its last checkpoint when started again; a
finished run (its result.json exists) is skipped, so the study can be spread over sessions.
"""
import sys

DEFAULT_CONFIG = 'study/study.yaml'


def add_arguments(parser):
    """Register the study subcommand's arguments."""
    parser.add_argument('action', choices=('run', 'report', 'hybrid'))
    parser.add_argument('--config', default=None,
                        help=f'StudyConfig YAML (default: {DEFAULT_CONFIG} in the repository)')
    parser.add_argument('--model', action='append', default=None,
                        help='only this model variant (repeatable)')
    parser.add_argument('--seed', type=int, action='append', default=None,
                        help='only this seed (repeatable)')
    parser.add_argument('-o', '--override', action='append', default=[], metavar='KEY=VALUE',
                        help='override a study field, e.g. -o train.max_steps=200')
    parser.add_argument('--force', action='store_true',
                        help='redo the judging of runs that have a result.json')
    parser.add_argument('--out', default=None,
                        help='report: write here instead of study/REPORT.md; hybrid: the '
                        'results folder (default study/hybrid)')
    parser.add_argument('--tasks', default=None, metavar='ST,SI,...',
                        help='hybrid: only the held-out scenarios of these tasks')


def run(args):
    """Run the study or write its report; 0 on success, 2 on bad input."""
    from monet_ros.configio import ConfigError
    from monet_ros.study.config import load_study_config, REPO
    from monet_ros.study.run import main_error, run_all, StudyError

    if args.action == 'hybrid':
        return _hybrid(args, REPO, main_error)
    path = args.config or str(REPO / DEFAULT_CONFIG)
    try:
        study = load_study_config(path, args.override)
    except (ConfigError, ValueError, OSError) as exc:
        return main_error(f'{path}: {exc}')
    if args.action == 'report':
        from monet_ros.study.report import write_report
        out = write_report(study, out=args.out)
        print(f'wrote {out}')
        return 0
    try:
        paths = run_all(study, models=args.model, seeds=args.seed, force=args.force)
    except StudyError as exc:
        return main_error(str(exc))
    for p in paths:
        print(p)
    if not paths:
        print('monet-ros study: no run matches --model/--seed', file=sys.stderr)
        return 2
    return 0


def _hybrid(args, repo, main_error):
    """Run ``study hybrid`` (study/hybrid.py) and print its table."""
    from monet_ros.study.hybrid import HybridStudyConfig, report_lines, run_hybrid_study
    import yaml
    tasks = tuple(t.strip().upper() for t in (args.tasks or '').split(',') if t.strip())
    arbiter = {}
    for text in args.override:
        key, _, value = text.partition('=')
        if not key.startswith('arbiter.') or not value:
            return main_error(f'study hybrid: -o {text!r}: expected arbiter.FIELD=VALUE '
                              '(an ArbiterConfig field, docs/hybrid.md)')
        arbiter[key[len('arbiter.'):]] = yaml.safe_load(value)
    try:
        cfg = HybridStudyConfig(tasks=tasks, out=args.out or HybridStudyConfig.out,
                                arbiter=arbiter)
        result = run_hybrid_study(cfg, repo=repo)
    except (TypeError, ValueError, OSError, RuntimeError) as exc:
        return main_error(f'study hybrid: {exc}')
    print('\n'.join(report_lines(result)))
    return 0
