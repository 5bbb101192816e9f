#!/usr/bin/env python3
"""Keep a reference-build stage in the repository, and resume from what was kept.

tools/build_reference.sh trains in a work folder outside the repository (bags, shards and
checkpoints: tens of GB). A machine that goes away takes that folder with it; on 2026-12-24 a
first rebuild lost its base, stage 1, stage 2 and DAgger 1 (study/reference/rebuild-seed0/
first-run/) that way. So each training stage, once done, leaves in the committed folder KEEP
(study/reference/rebuild-seed<N>/ or rebuild-<model>-seed<N>/):

- ``<stage>.pt``: its checkpoint without optimizer state (about 1.4 MB for MoNet), recording
  the SHA-256 of the training checkpoint it was stripped from (``source_checkpoint_sha256``);
  the next stage starts from weights only (``init_checkpoint``), so nothing it needs is lost;
- ``done_<stage>.json``: its done file (wall time, SHAs, precision);
- ``<stage>/``: its judged results (result.json, metrics, config, figures), when it has any.

``restore`` marks every kept stage done in a new work folder, its product the kept weights,
so the build goes on after the last kept stage; the recordings (the data stage and the DAgger
rounds) are made again from their seeds and the kept drivers. A stage's weights are dropped
from KEEP once nothing still to come starts from them or drives with them (base once stage 1
is kept, stage 1 once stage 2 is, stage 4 once stage 5 is: stages 2 and 3 drove the DAgger
rounds whose recordings `ship` reads); git history keeps every one.

Usage:
  keep_stage.py keep --keep KEEP --done DONE_DIR STAGE [--copy SRC[:NAME] ...]
  keep_stage.py restore --keep KEEP --done DONE_DIR STAGE ...
  keep_stage.py strip SRC DEST   (what `ship` and `keep` write: SRC without training state)
"""
import argparse
import json
import pathlib
import shutil
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from monet_ros.hashing import file_sha256  # noqa: E402  (after the path insert)

# kept STAGE -> the kept weights nothing later needs once STAGE is kept
DROPS = {'stage1': ('base',), 'stage2': ('stage1',), 'stage5': ('stage4',)}


class KeepError(Exception):
    """A kept stage that does not match its done file, or a stage with nothing to keep."""


def _read_done(path):
    try:
        return json.loads(pathlib.Path(path).read_text(encoding='utf-8'))
    except (OSError, ValueError) as exc:
        raise KeepError(f'{path}: not a readable done file ({exc})') from None


def _write_done(done, path):
    # One key per line, as mark_done writes it: the script reads "product" back with sed.
    text = '{' + ',\n '.join(f'{json.dumps(k)}: {json.dumps(v)}' for k, v in done.items()) + '}\n'
    tmp = pathlib.Path(f'{path}.tmp')
    tmp.write_text(text, encoding='utf-8')
    tmp.replace(path)


def strip(src, dest, source_sha256=None):
    """Write checkpoint SRC to DEST without optimizer, scheduler and RNG state, recording the
    SHA-256 of the training checkpoint (``source_checkpoint_sha256``: SRC's, or the one SRC
    records when it was stripped already, a kept stage); return DEST."""
    from monet_ros.model.checkpoint import load_checkpoint, save_checkpoint, strip_training_state
    ckpt = load_checkpoint(src)
    source = source_sha256 or ckpt.get('source_checkpoint_sha256') or file_sha256(src)
    ckpt = strip_training_state(ckpt)
    ckpt['source_checkpoint_sha256'] = source
    return save_checkpoint(ckpt, dest)


def keep(stage, keep_dir, done_dir, copies=()):
    """Strip STAGE's product into KEEP/<stage>.pt, copy its done file and COPIES beside it."""
    keep_dir, done_dir = pathlib.Path(keep_dir), pathlib.Path(done_dir)
    done = _read_done(done_dir / f'{stage}.json')
    product = pathlib.Path(done['product'])
    if product.suffix != '.pt':
        raise KeepError(f'{stage}: its product {product} is not a checkpoint; only training '
                        'stages are kept')
    if file_sha256(product) != done['product_sha256']:
        raise KeepError(f'{product}: changed since {stage} was marked done (SHA-256 differs)')
    keep_dir.mkdir(parents=True, exist_ok=True)
    strip(product, keep_dir / f'{stage}.pt', done['product_sha256'])
    shutil.copyfile(done_dir / f'{stage}.json', keep_dir / f'done_{stage}.json')
    for spec in copies:
        src, _, name = spec.partition(':')
        src = pathlib.Path(src)
        dest = keep_dir / (name or src.name)
        if src.is_dir():
            dest.mkdir(parents=True, exist_ok=True)
            for f in sorted(src.iterdir()):
                if f.is_file():
                    shutil.copyfile(f, dest / f.name)
        else:
            dest.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(src, dest)
    for old in DROPS.get(stage, ()):
        (keep_dir / f'{old}.pt').unlink(missing_ok=True)
    return keep_dir / f'{stage}.pt'


def restore(stages, keep_dir, done_dir):
    """Mark each kept stage of STAGES done in DONE_DIR; return [(stage, how)] for the log.

    A kept stage with weights is done with KEEP/<stage>.pt as its product; one whose weights
    were dropped is done as it was, if a later stage's weights are kept (nothing starts from
    it any more); otherwise it is left to train again.
    """
    keep_dir, done_dir = pathlib.Path(keep_dir).resolve(), pathlib.Path(done_dir)
    done_dir.mkdir(parents=True, exist_ok=True)
    restored = []
    for i, stage in enumerate(stages):
        kept_done = keep_dir / f'done_{stage}.json'
        if (done_dir / f'{stage}.json').exists() or not kept_done.exists():
            continue
        done = _read_done(kept_done)
        weights = keep_dir / f'{stage}.pt'
        if weights.exists():
            from monet_ros.model.checkpoint import load_checkpoint
            source = load_checkpoint(weights).get('source_checkpoint_sha256')
            if source != done['product_sha256']:
                raise KeepError(f'{weights}: stripped from {source}, but {kept_done} names '
                                f'{done["product_sha256"]}; refusing to go on from it')
            done.update(trained_product=done['product'], product=str(weights),
                        product_sha256=file_sha256(weights))
            how = f'from {weights}'
        elif any((keep_dir / f'{later}.pt').exists() for later in stages[i + 1:]):
            how = 'done before a later stage whose weights are kept'
        else:
            continue
        done['restored'] = how
        _write_done(done, done_dir / f'{stage}.json')
        restored.append((stage, how))
    return restored


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    sub = parser.add_subparsers(dest='cmd', required=True)
    k = sub.add_parser('keep')
    k.add_argument('stage')
    k.add_argument('--copy', action='append', default=[], metavar='SRC[:NAME]')
    r = sub.add_parser('restore')
    r.add_argument('stages', nargs='+')
    st = sub.add_parser('strip')
    st.add_argument('src')
    st.add_argument('dest')
    for p in (k, r):
        p.add_argument('--keep', required=True, help='the committed folder')
        p.add_argument('--done', required=True, help="the work folder's done/ folder")
    args = parser.parse_args(argv)
    try:
        if args.cmd == 'strip':
            print(f'stripped {args.src} into {strip(args.src, args.dest)}')
        elif args.cmd == 'keep':
            print(f'kept {args.stage}: {keep(args.stage, args.keep, args.done, args.copy)}')
        else:
            for stage, how in restore(args.stages, args.keep, args.done):
                print(f'restored {stage}: {how}')
    except KeepError as exc:
        print(f'keep_stage: {exc}', file=sys.stderr)
        return 2
    return 0


if __name__ == '__main__':
    sys.exit(main())
