"""``monet-ros flight-record BAG OUT``: what the flight recorder would have kept of a drive.

The work is in bags/offline_recorder.py (docs/flight_recorder.md, "Offline: a recorded drive
through the recorder"): every message of the recorder's topics goes, in bag-time order, to the
recorder's own core, and the snapshots it writes land in OUT as the node would write them.
Prints one summary line and writes OUT/flight_record.json. An error (no bag, OUT not empty, an
unknown trigger or config key) is one line on stderr and exit status 2.
"""
import sys


def add_arguments(parser):
    """Register the flight-record subcommand's arguments."""
    parser.add_argument('bag', metavar='BAG',
                        help='the recorded drive: a rosbag2 directory or one .mcap / .db3 file')
    parser.add_argument('out', metavar='OUT',
                        help='folder the snapshots and flight_record.json go into (new or '
                             'empty)')
    parser.add_argument('--triggers', default=None, metavar='LIST',
                        help='comma-separated triggers that write a snapshot (default: all: '
                             'entropy, handover, ttc_stop, collision, rc_override, disarm, '
                             'manual)')
    parser.add_argument('--before-s', type=float, default=None, metavar='S',
                        help='a snapshot starts this long before its trigger (10 s)')
    parser.add_argument('--after-s', type=float, default=None, metavar='S',
                        help='a snapshot ends this long after its last trigger (5 s)')
    parser.add_argument('--namespace', default='/', metavar='NS',
                        help="the recorder's namespace: relative stack topics are read under "
                             'it (default /: /vehicle/mode)')
    parser.add_argument('-o', '--override', action='append', default=[], metavar='KEY=VALUE',
                        help='override a FlightRecorderConfig field, e.g. -o fsync=false '
                             '-o max_window_s=30')


def _one_line(exc):
    return ' '.join(str(exc).split()) or type(exc).__name__


def _overrides(args):
    """Flat FlightRecorderConfig overrides from ``-o`` and the named options (these win)."""
    from monet_ros import configio
    out = {}
    for text in args.override:
        out.update(configio.parse_override(text))
    if 'output_dir' in out:
        raise configio.ConfigError('output_dir is OUT here; do not set it with -o')
    named = {'triggers': args.triggers, 'before_s': args.before_s, 'after_s': args.after_s}
    out.update({k: v for k, v in named.items() if v is not None})
    return out


def run(args):
    """Run the bag through the recorder; 0 when done, 2 on an error (one line)."""
    from monet_ros import configio
    from monet_ros.bags.flight_recorder import FlightRecorderConfig
    from monet_ros.bags.messages import BagError
    from monet_ros.bags.offline_recorder import flight_record, summary_line

    def fail(exc):
        print(f'monet-ros flight-record: error: {_one_line(exc)}', file=sys.stderr)
        return 2
    try:
        config = configio.load(FlightRecorderConfig, None, _overrides(args))
    except ValueError as exc:  # ConfigError is a ValueError; so are the config's own checks
        return fail(exc)
    try:
        summary = flight_record(args.bag, args.out, config, namespace=args.namespace)
    except (BagError, ValueError) as exc:
        return fail(exc)
    except OSError as exc:
        return fail(f'{exc.filename or args.out}: {exc.strerror or exc}')
    print(summary_line(summary))
    return 0
