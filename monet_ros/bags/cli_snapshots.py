"""``monet-ros snapshots DIR``: the flight recorder's snapshots in a folder, one line each.

Each line: the window's start (UTC), its trigger(s), how long it is, its message count and size,
the model's SHA-256 (short) and the first trigger's detail (bags/snapshots.py reads them from
metadata.yaml's custom_data). An unfinished or corrupt snapshot is listed as such; the command
fails (status 1) only when DIR is no folder.
"""
import sys

from monet_ros.bags import snapshots as fmt
from monet_ros.bags.reader import BagError

SHA_CHARS = 12


def add_arguments(parser):
    """Register the snapshots subcommand's arguments."""
    parser.add_argument('folder', metavar='DIR',
                        help="the flight recorder's output_dir (monet-ros up sim "
                             '--flight-recorder DIR)')


def _size(n):
    for unit in ('B', 'KiB', 'MiB', 'GiB'):
        if n < 1024 or unit == 'GiB':
            return f'{n:.0f} {unit}' if unit == 'B' else f'{n:.1f} {unit}'
        n /= 1024.0
    return f'{n:.1f} GiB'


def format_line(info):
    """Return the one line of a SnapshotInfo."""
    when = (fmt.utc_text(info.start_ns, '%Y-%m-%d %H:%M:%S UTC') if info.start_ns is not None
            else '?')
    triggers = ','.join(info.triggers) or '?'
    sha = info.model_sha256[:SHA_CHARS] or '-'
    if info.problem:
        return (f'{when}  {triggers:<12}  {info.messages:>6} msgs  {_size(info.size_bytes):>10}'
                f'  {info.path.name}: {info.problem}')
    return (f'{when}  {triggers:<12}  {info.duration_s:6.1f} s  {info.messages:>6} msgs  '
            f'{_size(info.size_bytes):>10}  model {sha}  {info.detail}')


def run(args):
    """List the snapshots of ``args.folder``; return 0, or 1 when it is no folder."""
    try:
        infos = fmt.list_snapshots(args.folder)
    except BagError as exc:
        print(f'monet-ros snapshots: {exc}', file=sys.stderr)
        return 1
    for info in infos:
        print(format_line(info))
    bad = sum(1 for i in infos if i.problem)
    print(f'{len(infos)} snapshot(s) in {args.folder}' + (f', {bad} unfinished or corrupt'
                                                          if bad else ''))
    return 0
