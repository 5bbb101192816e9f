"""``monet-ros export-onnx``: turn a checkpoint into an ONNX file and check it against torch.

With ``--int8`` it also writes a statically quantised copy (``model.quantize``), calibrated on
dataset frames (``--calibration DATA_DIR``: the train split; the action error against fp32 is
measured on the val split) or, without a data set, on frames the simulator renders
(``--calibration sim``: the expert driving the scenarios of the training worlds; the error is
measured on the held-out world). The source may then also be an existing .onnx export.
"""
import math
import sys

from monet_ros.model.quantize import MAX_ACTION_ERROR

# Training worlds for simulator calibration frames; the held-out world for the error check.
SIM_CALIBRATION_WORLDS = ('env1', 'env2')
SIM_EVALUATION_WORLDS = ('heldout',)


def add_arguments(parser):
    """Register the export-onnx subcommand's arguments."""
    parser.add_argument('checkpoint', metavar='CKPT',
                        help='checkpoint (.pt) to export; with --int8 also an .onnx export')
    parser.add_argument('--out', default=None, metavar='FILE',
                        help='ONNX file to write (default: CKPT with the suffix .onnx)')
    parser.add_argument('--sha256', default=None, metavar='HEX',
                        help='refuse the checkpoint unless its SHA-256 is this')
    parser.add_argument('--opset', type=int, default=17, help='ONNX opset (default 17)')
    parser.add_argument('--tolerance', type=float, default=1e-4,
                        help='max abs difference ONNX Runtime vs torch (default 1e-4)')
    parser.add_argument('--no-check', action='store_true',
                        help='skip the ONNX Runtime comparison')
    q = parser.add_argument_group('int8 quantisation')
    q.add_argument('--int8', action='store_true',
                   help='also write a statically quantised int8 copy')
    q.add_argument('--calibration', default=None, metavar='DATA_DIR|sim',
                   help='calibration frames: a shard directory (build-dataset output) or "sim"')
    q.add_argument('--calibration-frames', type=int, default=256, metavar='N',
                   help='frames to calibrate on, spread over the split (default 256)')
    q.add_argument('--eval-frames', type=int, default=256, metavar='N',
                   help='other frames to measure the int8 error on (default 256)')
    q.add_argument('--target', default='cpu', choices=('cpu', 'tensorrt'),
                   help='cpu: ONNX Runtime (uint8 activations, SpaceToDepth first convs); '
                        'tensorrt: symmetric int8 QDQ for trtexec --int8 (default cpu)')
    q.add_argument('--calibration-method', default='minmax',
                   choices=('minmax', 'percentile', 'entropy'),
                   help='activation range estimate (default minmax)')
    q.add_argument('--int8-out', default=None, metavar='FILE',
                   help='int8 file (default: beside the fp32 export, .int8.onnx for cpu, '
                        '.trt_int8.onnx for tensorrt)')
    q.add_argument('--max-action-error', type=float, default=MAX_ACTION_ERROR, metavar='X',
                   help='refuse the int8 file if steering or throttle differ from fp32 by more '
                        f'than this on any evaluation frame (default {MAX_ACTION_ERROR:g})')
    q.add_argument('--seed', type=int, default=0,
                   help='simulator seed for --calibration sim (default 0)')


# ----- calibration frames ----------------------------------------------------------------------
def spread_indices(n, count, *, offset=0.0):
    """Return up to ``count`` distinct indices spread evenly over ``range(n)``.

    ``offset`` in [0, 1) shifts them by that fraction of the spacing, so a second set taken
    with offset 0.5 falls between the first set's frames.
    """
    import numpy as np
    count = min(int(count), int(n))
    if count <= 0:
        return np.zeros(0, dtype=int)
    step = n / count
    return np.unique(np.minimum((np.arange(count) + offset) * step, n - 1).astype(int))


def shard_feeds(shard_dir, split, count, *, offset=0.0):
    """Return ``count`` frames of a shard split as calibration feeds, spread over the split."""
    from monet_ros.model.quantize import calibration_feed
    from monet_ros.training.shards import ShardDataset
    data = ShardDataset(shard_dir, split)
    images, maps = data.arrays['images'], data.arrays['maps']
    return [calibration_feed(images[i], maps[i])
            for i in spread_indices(len(data), count, offset=offset)]


def sim_frames(count, *, worlds=SIM_CALIBRATION_WORLDS, seed=0):
    """Return ``count`` (camera frame, topology map) pairs rendered while the expert drives.

    The expert drives every scenario of the worlds' scenario files (their own start poses and
    routes); each scenario gives an equal share of frames, taken at even intervals over its
    first 16 s, so the set holds straights, turns and obstacles alike.
    """
    from monet_ros.sim.episode import SimCar
    from monet_ros.sim.evaluate import scenario_seed
    from monet_ros.sim.expert import expert_factory
    from monet_ros.sim.scenarios import load_scenarios
    from monet_ros.sim.world import load_world
    if count < 1:
        return []
    scenarios = []
    for name in worlds:
        scenarios += load_scenarios(name, load_world(name, seed), seed)
    quota = math.ceil(count / len(scenarios))
    every = max(3, min(40, 240 // quota))  # control steps at 15 Hz between two frames
    factory = expert_factory()
    frames = []
    for k, sc in enumerate(scenarios):
        car = SimCar(sc.world, sc.route, start_pose=sc.start_pose, seed=scenario_seed(seed, k))
        expert = factory(car, scenario_seed(seed, k))
        taken = 0
        for step in range(quota * every):
            obs = car.observe()
            steering, throttle = expert.act(obs)
            if step % every == 0:
                frames.append((obs.camera, obs.topology_map))
                taken += 1
            if taken == quota or car.step(steering, throttle):
                break
        if len(frames) >= count:
            break
    return frames[:count]


def sim_feeds(count, model_cfg, *, worlds=SIM_CALIBRATION_WORLDS, seed=0):
    """Return ``count`` simulator frames, preprocessed as the runtime does, as feeds."""
    from monet_ros.model.quantize import calibration_feed
    from monet_ros.sensors.preprocess import preprocess_image, PreprocessConfig
    cfg = PreprocessConfig(output_size=model_cfg.image_size)
    return [calibration_feed(preprocess_image(frame, cfg), tmap)
            for frame, tmap in sim_frames(count, worlds=worlds, seed=seed)]


def calibration_sets(source, model_cfg, *, frames, eval_frames, seed=0):
    """Return (calibration feeds, their description, evaluation feeds, their description).

    ``source`` is a shard directory (train split to calibrate, val split to evaluate; without
    val frames, train frames between the calibration ones) or 'sim'. Raises ValueError
    (ShardError, QuantizeError) or a simulator error with one line.
    """
    from monet_ros.model.quantize import QuantizeError
    if frames < 1:
        raise QuantizeError(f'--calibration-frames must be >= 1, got {frames}')
    if eval_frames < 1:
        raise QuantizeError(f'--eval-frames must be >= 1, got {eval_frames}')
    if source == 'sim':
        feeds = sim_feeds(frames, model_cfg, seed=seed)
        evals = sim_feeds(eval_frames, model_cfg, worlds=SIM_EVALUATION_WORLDS, seed=seed)
        return (feeds, f'sim: expert drives of the {"+".join(SIM_CALIBRATION_WORLDS)} '
                       f'scenarios, seed {seed}, {len(feeds)} frames',
                evals, f'sim: expert drives of the {"+".join(SIM_EVALUATION_WORLDS)} '
                       f'scenarios, seed {seed}, {len(evals)} frames')
    from monet_ros.training.shards import ShardDataset
    feeds = shard_feeds(source, 'train', frames)
    total = len(ShardDataset(source, 'train'))
    if len(ShardDataset(source, 'val')):
        evals, where = shard_feeds(source, 'val', eval_frames), 'val split'
    else:
        evals, where = shard_feeds(source, 'train', eval_frames, offset=0.5), 'train split'
    return (feeds, f'{source}: train split, {len(feeds)} of {total} frames, evenly spread',
            evals, f'{source}: {where}, {len(evals)} frames')


# ----- the command -----------------------------------------------------------------------------
def _error(text):
    print(f'monet-ros export-onnx: error: {text}', file=sys.stderr)


def run(args):
    """Export (and quantise); 0 on success, 2 for a bad input, 1 when a check fails."""
    import pathlib
    src = pathlib.Path(args.checkpoint)
    if args.int8 and not args.calibration:
        _error('--int8 needs --calibration DATA_DIR (dataset shards) or --calibration sim')
        return 2
    if src.suffix.lower() == '.onnx':
        if not args.int8:
            _error(f'{src} is already an ONNX export; pass --int8 to quantise it')
            return 2
        if args.out:
            _error('--out names the fp32 export of a checkpoint; for an .onnx source use '
                   '--int8-out')
            return 2
        return _quantize(args, src)
    status, fp32 = _export(args, src)
    if status or not args.int8:
        return status
    return _quantize(args, fp32)


def _export(args, src):
    import os
    import pathlib

    from monet_ros.model.checkpoint import CheckpointError, file_sha256, load_model
    from monet_ros.training.export_onnx import compare_with_torch, export_onnx

    try:
        model, ckpt = load_model(src, args.sha256)
    except CheckpointError as exc:
        _error(exc)
        return 2, None
    out = pathlib.Path(args.out or src.with_suffix('.onnx'))
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f'.{out.name}.tmp')
    metadata = {'checkpoint_sha256': file_sha256(src), 'checkpoint_step': str(ckpt['step'])}
    try:
        names = export_onnx(model, tmp, opset=args.opset, metadata=metadata)
        if not args.no_check:
            diffs = compare_with_torch(model, tmp)
            worst = max(diffs.values())
            report = ', '.join(f'{k} {v:.2e}' for k, v in diffs.items())
            if not worst < args.tolerance:
                _error(f'ONNX Runtime differs from torch by {worst:.2e} > '
                       f'{args.tolerance:.0e} ({report})')
                return 1, None
            print(f'parity vs torch (max abs diff): {report}')
        os.replace(tmp, out)
    finally:
        if tmp.exists():
            tmp.unlink()
    print(f'wrote {out} (outputs: {", ".join(names)}; sha256 {file_sha256(out)})')
    return 0, out


def default_int8_path(fp32, target):
    """Return the default int8 file beside the fp32 export ``fp32`` for a target."""
    tag = 'trt_int8' if target == 'tensorrt' else 'int8'
    return fp32.with_name(f'{fp32.stem}.{tag}.onnx')


def _quantize(args, fp32):
    import os
    import pathlib

    from monet_ros.hashing import file_sha256
    from monet_ros.model.inference import Policy, PolicyError
    from monet_ros.model.quantize import (compare_policies, format_errors, quantize_onnx,
                                          read_export, set_metadata)
    from monet_ros.sim.scenarios import ScenarioError
    from monet_ros.sim.world import WorldError
    out = pathlib.Path(args.int8_out) if args.int8_out else default_int8_path(fp32, args.target)
    if out.resolve() == pathlib.Path(fp32).resolve():
        _error(f'the int8 file would overwrite its source {fp32}')
        return 2
    tmp = out.with_name(f'.{out.stem}.partial.onnx')
    try:
        _, _, cfg = read_export(fp32)
        feeds, source, evals, eval_source = calibration_sets(
            args.calibration, cfg, frames=args.calibration_frames, eval_frames=args.eval_frames,
            seed=args.seed)
        record = quantize_onnx(fp32, tmp, feeds, target=args.target,
                               method=args.calibration_method, source=source)
        reference = Policy.load(fp32, backend='onnx', num_threads=1)
        errors = compare_policies(reference, Policy.load(tmp, backend='onnx', num_threads=1),
                                  evals)
    except (ValueError, ScenarioError, WorldError, PolicyError, OSError) as exc:
        # ShardError and QuantizeError are ValueErrors; each names its file or setting.
        _error(exc)
        if tmp.exists():
            tmp.unlink()
        return 2
    print(f'int8 ({record["target"]}: QDQ, {record["activation_type"]} activations, int8 '
          f'per-channel weights, {", ".join(record["quantised_ops"])}; '
          f'{record["calibration_method"]} over {record["calibration_frames"]} frames)')
    print(f'calibration: {source}')
    print(f'evaluation: {eval_source}')
    print(format_errors(errors))
    worst = max(errors['steering']['max_abs'], errors['throttle']['max_abs'])
    if not worst <= args.max_action_error:
        tmp.unlink()
        _error(f'int8 action differs from fp32 by up to {worst:.4f} > --max-action-error '
               f'{args.max_action_error:g}; not writing {out}')
        return 1
    set_metadata(tmp, quantization={**record, 'action_error_vs_fp32': errors,
                                    'evaluation_source': eval_source})
    os.replace(tmp, out)
    print(f'wrote {out} (sha256 {file_sha256(out)})')
    return 0
