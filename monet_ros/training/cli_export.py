"""``monet-ros export-onnx``: turn a checkpoint into an ONNX file and check it against torch."""
import sys


def add_arguments(parser):
    """Register the export-onnx subcommand's arguments."""
    parser.add_argument('checkpoint', metavar='CKPT', help='checkpoint (.pt) to export')
    parser.add_argument('--out', default=None, metavar='FILE',
                        help='ONNX file to write (default: CKPT with the suffix .onnx)')
    parser.add_argument('--sha256', default=None, metavar='HEX',
                        help='refuse the checkpoint unless its SHA-256 is this')
    parser.add_argument('--opset', type=int, default=17, help='ONNX opset (default 17)')
    parser.add_argument('--tolerance', type=float, default=1e-4,
                        help='max abs difference ONNX Runtime vs torch (default 1e-4)')
    parser.add_argument('--no-check', action='store_true',
                        help='skip the ONNX Runtime comparison')


def run(args):
    """Export; return 0 on success, 2 for a bad checkpoint, 1 when the parity check fails."""
    import os
    import pathlib

    from monet_ros.hashing import file_sha256
    from monet_ros.training.checkpoint import CheckpointError, load_model
    from monet_ros.training.export_onnx import compare_with_torch, export_onnx

    try:
        model, ckpt = load_model(args.checkpoint, args.sha256)
    except CheckpointError as exc:
        print(f'monet-ros export-onnx: error: {exc}', file=sys.stderr)
        return 2
    out = pathlib.Path(args.out or pathlib.Path(args.checkpoint).with_suffix('.onnx'))
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f'.{out.name}.tmp')
    metadata = {'checkpoint_sha256': file_sha256(args.checkpoint),
                'checkpoint_step': str(ckpt['step'])}
    try:
        names = export_onnx(model, tmp, opset=args.opset, metadata=metadata)
        if not args.no_check:
            diffs = compare_with_torch(model, tmp)
            worst = max(diffs.values())
            report = ', '.join(f'{k} {v:.2e}' for k, v in diffs.items())
            if not worst < args.tolerance:
                print(f'monet-ros export-onnx: error: ONNX Runtime differs from torch by '
                      f'{worst:.2e} > {args.tolerance:.0e} ({report})', file=sys.stderr)
                return 1
            print(f'parity vs torch (max abs diff): {report}')
        os.replace(tmp, out)
    finally:
        if tmp.exists():
            tmp.unlink()
    print(f'wrote {out} (outputs: {", ".join(names)}; sha256 {file_sha256(out)})')
    return 0
