"""``monet-ros up``: start the stack's nodes, one process each, and stop them all together.

Each node runs as ``python -m monet_ros.nodes.<name> --ros-args --params-file config/<name>.yaml``
(plus the mode's overlay file and ``--param node.key=value`` overrides). The supervisor prefixes
every output line with the node's name, stops all nodes on Ctrl-C, and when one node exits it
says which and why (exit code, signal, its last lines) and stops the rest.
DDS stays on loopback unless the caller chose otherwise, on a domain id printed at start.
"""
import dataclasses
import os
import pathlib
import random
import signal
import subprocess
import sys
import threading
import time

# The nodes of each mode, in start order (sensors first, the car link last).
MODES = {
    'robot': ('camera', 'pose', 'topology_map', 'monet', 'interpreter', 'serial_bridge'),
    'sim': ('sim', 'pose', 'topology_map', 'monet', 'interpreter', 'serial_bridge'),
    # Replay never drives hardware: there is no serial bridge in this mode (RELIABILITY 9).
    'replay': ('replay', 'pose', 'topology_map', 'monet', 'interpreter'),
}

# What replay mode plays by default (override with --param replay.topics=...).
REPLAY_TOPICS = '/camera/image_raw,/scan,/route/goal'

# Nodes whose normal exit ends the run without it being a failure: replay at the end of a bag,
# sim after its last scenario (exit_when_done).
FINITE_NODES = frozenset({'replay', 'sim'})


def config_dir():
    """Return the config/*.yaml folder: $MONET_ROS_CONFIG_DIR, the checkout, or the install."""
    env = os.environ.get('MONET_ROS_CONFIG_DIR')
    candidates = [pathlib.Path(env)] if env else []
    candidates += [pathlib.Path(__file__).resolve().parents[1] / 'config',
                   pathlib.Path(sys.prefix) / 'share' / 'monet_ros' / 'config']
    for c in candidates:
        if c.is_dir():
            return c
    raise FileNotFoundError('no monet_ros config folder found (tried: '
                            + ', '.join(str(c) for c in candidates) + ')')


@dataclasses.dataclass
class NodeSpec:
    """One node process: its name and the full command line."""

    name: str
    cmd: list
    finite: bool = False


def _param_text(value):
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, (list, tuple)):
        return '[' + ','.join(_param_text(v) for v in value) + ']'
    return str(value)


def node_specs(mode, *, params=None, overlay=None, python=sys.executable, cfg_dir=None):
    """Build the NodeSpecs of ``mode``; ``params`` maps node -> {param: value} overrides."""
    if mode not in MODES:
        raise ValueError(f'unknown mode {mode!r}; choose one of {sorted(MODES)}')
    cfg_dir = pathlib.Path(cfg_dir) if cfg_dir else config_dir()
    params = params or {}
    unknown = sorted(set(params) - set(MODES[mode]))
    if unknown:
        raise ValueError(f'--param names node(s) {unknown} that mode {mode!r} does not run '
                         f'({", ".join(MODES[mode])})')
    specs = []
    for name in MODES[mode]:
        cmd = [python, '-m', f'monet_ros.nodes.{name}', '--ros-args']
        base = cfg_dir / f'{name}.yaml'
        if base.is_file():
            cmd += ['--params-file', str(base)]
        if overlay is not None:
            cmd += ['--params-file', str(overlay)]
        for key, value in params.get(name, {}).items():
            cmd += ['-p', f'{key}:={_param_text(value)}']
        specs.append(NodeSpec(name=name, cmd=cmd, finite=name in FINITE_NODES))
    return specs


def parse_param(text):
    """``node.key=value`` -> (node, key, value as YAML)."""
    import yaml
    if '=' not in text or '.' not in text.split('=', 1)[0]:
        raise ValueError(f'--param {text!r}: expected node.key=value')
    lhs, raw = text.split('=', 1)
    node, key = lhs.split('.', 1)
    return node, key, yaml.safe_load(raw)


def ros_environment(env=None):
    """Return the nodes' environment: loopback discovery and a domain id (kept if already set)."""
    env = dict(os.environ if env is None else env)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    env.setdefault('ROS_DOMAIN_ID', str(random.SystemRandom().randint(10, 99)))
    env.setdefault('PYTHONUNBUFFERED', '1')
    return env


class Supervisor:
    """Start node processes, relay their output, and stop them all when one ends or on Ctrl-C."""

    def __init__(self, specs, *, env=None, out=None, stop_timeout_s=10.0, tail_lines=15):
        self.specs = list(specs)
        self.env = ros_environment(env)
        self.out = out or sys.stdout
        self.stop_timeout_s = stop_timeout_s
        self.tail_lines = tail_lines
        self.procs = {}
        self._tails = {s.name: [] for s in self.specs}
        self._threads = []
        self._lock = threading.Lock()
        self.ended = None  # (name, returncode) of the first process that ended by itself

    def _say(self, text):
        with self._lock:
            print(text, file=self.out, flush=True)

    def _relay(self, name, stream):
        width = 13  # the longest node name, serial_bridge
        for line in stream:
            line = line.rstrip('\n')
            tail = self._tails[name]
            tail.append(line)
            del tail[:-self.tail_lines]
            self._say(f'[{name:<{width}}] {line}')

    def start(self):
        """Start every node in order; raise if one cannot even be spawned."""
        self._say(f'monet-ros up: ROS_DOMAIN_ID={self.env["ROS_DOMAIN_ID"]} '
                  f'ROS_AUTOMATIC_DISCOVERY_RANGE={self.env["ROS_AUTOMATIC_DISCOVERY_RANGE"]}')
        for spec in list(self.specs):
            self.launch(spec)

    def launch(self, spec):
        """Start one node (also one added after start(), e.g. once a port file exists)."""
        if spec not in self.specs:
            self.specs.append(spec)
            self._tails[spec.name] = []
        # Own process group, so a Ctrl-C in the terminal reaches the supervisor only and the
        # supervisor decides the stop order.
        proc = subprocess.Popen(spec.cmd, env=self.env, stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True, start_new_session=True)
        self.procs[spec.name] = proc
        t = threading.Thread(target=self._relay, args=(spec.name, proc.stdout), daemon=True)
        t.start()
        self._threads.append(t)
        self._say(f'monet-ros up: started {spec.name} (pid {proc.pid})')
        return proc

    def wait(self, timeout_s=None, poll_s=0.2):
        """Block until a node ends, Ctrl-C, or ``timeout_s``; stop all; return an exit status.

        0: stopped by Ctrl-C/timeout, or a finite node (replay) finished cleanly;
        1: a node died (the message names it and says why).
        """
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        status = 0
        try:
            while True:
                for spec in self.specs:
                    proc = self.procs.get(spec.name)
                    rc = None if proc is None else proc.poll()
                    if rc is not None:
                        self.ended = (spec.name, rc)
                        status = self._report_end(spec, rc)
                        return status
                if deadline is not None and time.monotonic() > deadline:
                    self._say('monet-ros up: time limit reached, stopping')
                    return 0
                time.sleep(poll_s)
        except KeyboardInterrupt:
            self._say('monet-ros up: Ctrl-C, stopping all nodes')
            return 0
        finally:
            self.stop()

    def _report_end(self, spec, rc):
        if rc == 0 and spec.finite:
            self._say(f'monet-ros up: {spec.name} finished, stopping the other nodes')
            return 0
        if rc < 0:
            why = f'was killed by signal {signal.Signals(-rc).name}'
        else:
            why = f'exited with status {rc}'
        # Let the relay thread catch the last lines before quoting them.
        time.sleep(0.2)
        tail = '\n'.join('    ' + line for line in self._tails[spec.name][-5:])
        self._say(f'monet-ros up: node {spec.name} {why}; stopping the others. '
                  f'Its last output:\n{tail}')
        return 1

    def stop(self):
        """SIGINT every running node (reverse start order), then SIGKILL what does not exit."""
        for spec in reversed(self.specs):
            proc = self.procs.get(spec.name)
            if proc is not None and proc.poll() is None:
                try:
                    os.killpg(proc.pid, signal.SIGINT)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + self.stop_timeout_s
        for spec in reversed(self.specs):
            proc = self.procs.get(spec.name)
            if proc is None:
                continue
            try:
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                self._say(f'monet-ros up: {spec.name} ignored SIGINT, killing it')
                try:
                    os.killpg(proc.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                proc.wait(timeout=5.0)
        for t in self._threads:
            t.join(timeout=2.0)


def add_arguments(parser):
    """Arguments of ``monet-ros up``."""
    parser.add_argument('mode', choices=sorted(MODES), help='robot, sim or replay')
    parser.add_argument('bag', nargs='?', help='the rosbag2 to play (replay mode only)')
    parser.add_argument('--param', action='append', default=[], metavar='NODE.KEY=VALUE',
                        help='override one node parameter (repeatable)')
    parser.add_argument('--overlay', help='an extra ROS params file applied after config/*.yaml')
    parser.add_argument('--duration', type=float, default=None,
                        help='stop after this many seconds (default: run until Ctrl-C)')
    parser.add_argument('--print', dest='print_only', action='store_true',
                        help='print the node command lines and exit')


def run(args):
    """Start the chosen mode and supervise it; return the exit status."""
    params = {}
    try:
        for text in args.param:
            node, key, value = parse_param(text)
            params.setdefault(node, {})[key] = value
        if args.mode == 'replay':
            if not args.bag:
                raise ValueError('replay mode needs a BAG argument')
            if not os.path.exists(args.bag):
                raise ValueError(f'{args.bag}: no such bag')
            replay = params.setdefault('replay', {})
            replay['bag'] = os.path.abspath(args.bag)
            # The stack computes pose and map itself: replay the sensors (and a recorded goal),
            # not the recorded /localization/pose or /topology_map, which would be duplicated.
            replay.setdefault('topics', REPLAY_TOPICS)
        elif args.bag:
            raise ValueError(f'a BAG argument only makes sense in replay mode, not {args.mode}')
        specs = node_specs(args.mode, params=params, overlay=args.overlay)
    except (ValueError, FileNotFoundError) as exc:
        print(f'monet-ros up: {exc}', file=sys.stderr)
        return 2
    if args.print_only:
        for s in specs:
            print(f'{s.name}: {" ".join(s.cmd)}')
        return 0
    sup = Supervisor(specs)
    sup.start()
    return sup.wait(timeout_s=args.duration)
