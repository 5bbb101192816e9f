"""A supervisor's death ends its nodes, however it dies, and its serial bridge disarms the board.

Each test runs a ``bringup.Supervisor`` in a python process of its own (as ``monet-ros up``
runs it), SIGKILLs that process, and looks at what it started: every node process ends (by pid
and start time, in /proc; a zombie waiting for its new parent counts as ended), and the real
serial_bridge node disarms the board on its way out, the virtual Arduino
(monet_ros/vehicle/virtual_arduino.py) and the firmware in simavr (test/firmware_harness.py)
alike. Everything a test starts is stopped on the way out, also on failure.
"""
import dataclasses
import json
import os
import pathlib
import re
import signal
import subprocess
import sys
import threading
import time

import firmware_harness as fh
from geometry_msgs.msg import TwistStamped
import pytest
from ros_harness import Probe

from monet_ros import bringup
from monet_ros.nodes import conversions as conv
from monet_ros.nodes import qos
from monet_ros.vehicle import protocol as p
from monet_ros.vehicle.protocol import Mode
from monet_ros.vehicle.virtual_arduino import VirtualArduino

NEUTRAL = (1500, 1500)
DRIVE = (0.5, 0.5)
# How long the nodes of a killed supervisor may take to end: they get SIGTERM at once and take
# their normal stop path (the bridge disarms first, for up to 2 s); generous for a busy host.
GONE_S = 30.0
# Short link timeouts, as test/test_firmware_sim.py gives the bridge.
FAST = {'hello_timeout_s': 1.0, 'silence_timeout_s': 0.5, 'backoff_initial_s': 0.05,
        'backoff_max_s': 0.2}
SLEEPER = 'import time\nwhile True: time.sleep(0.1)'

SUPERVISE = ('import json, sys\n'
             'from monet_ros import bringup\n'
             'specs = [bringup.NodeSpec(**s) for s in json.loads(sys.argv[1])]\n'
             'sup = bringup.Supervisor(specs)\n'
             'sup.start()\n'
             'sys.exit(sup.wait())\n')
_STARTED = re.compile(r'started (\w+) \(pid (\d+)\)')


@dataclasses.dataclass(frozen=True)
class Pid:
    """One process: its pid and its start time, which tells it from a later one with its pid."""

    pid: int
    start: int

    @classmethod
    def of(cls, pid):
        """The process that has ``pid`` now (its start time from /proc/PID/stat)."""
        return cls(pid, _stat(pid)[1])

    def state(self):
        """'alive', 'zombie' (ended, not yet reaped) or 'gone' (ended, or the pid reused)."""
        try:
            state, start = _stat(self.pid)
        except (OSError, IndexError, ValueError):
            return 'gone'
        if start != self.start:
            return 'gone'
        return 'zombie' if state in 'ZX' else 'alive'

    def kill(self, signum=signal.SIGKILL):
        """Signal its session (a node leads its own) if it is still this process."""
        if self.state() == 'alive':
            try:
                os.killpg(self.pid, signum)
            except OSError:
                pass


def _stat(pid):
    text = pathlib.Path(f'/proc/{pid}/stat').read_text()
    fields = text.rsplit(')', 1)[1].split()     # the name in parentheses may hold spaces
    return fields[0], int(fields[19])            # state; starttime (field 22)


def wait_gone(pids, timeout):
    """Wait until no process of ``pids`` ({name: Pid}) is alive; return {name: state}."""
    deadline = time.monotonic() + timeout
    while True:
        states = {name: pid.state() for name, pid in pids.items()}
        if all(s != 'alive' for s in states.values()) or time.monotonic() > deadline:
            return states
        time.sleep(0.05)


def describe_alive(pids):
    """For a failure message: each still-alive process's signal state and where its threads wait
    (/proc: State, SigPnd, ShdPnd, SigBlk, SigCgt and each thread's wchan)."""
    out = []
    for name, pid in pids.items():
        if pid.state() != 'alive':
            continue
        try:
            status = pathlib.Path(f'/proc/{pid.pid}/status').read_text().splitlines()
            keep = [line for line in status if line.split(':')[0] in
                    ('State', 'SigPnd', 'ShdPnd', 'SigBlk', 'SigCgt', 'Threads')]
            tasks = sorted(pathlib.Path(f'/proc/{pid.pid}/task').iterdir(), key=lambda t: t.name)
            waits = [f'{(t / "comm").read_text().strip()}:{(t / "wchan").read_text() or "-"}'
                     for t in tasks]
        except OSError as exc:
            out.append(f'{name} (pid {pid.pid}): {exc}')
            continue
        out.append(f'{name} (pid {pid.pid}): {"; ".join(keep)}; threads: {", ".join(waits)}')
    return '\n'.join(out)


def stop_all(pids, grace_s=5.0):
    """SIGTERM what is left of ``pids``, then SIGKILL it (a test's clean-up, by pid)."""
    for pid in pids:
        pid.kill(signal.SIGTERM)
    deadline = time.monotonic() + grace_s
    while any(pid.state() == 'alive' for pid in pids) and time.monotonic() < deadline:
        time.sleep(0.05)
    for pid in pids:
        pid.kill(signal.SIGKILL)


class Supervised:
    """A Supervisor running ``specs`` in a python process of its own; the pids it reports."""

    def __init__(self, specs):
        payload = json.dumps([dataclasses.asdict(s) for s in specs])
        self.proc = subprocess.Popen(
            [sys.executable, '-c', SUPERVISE, payload],
            env=dict(os.environ, PYTHONUNBUFFERED='1', ROS_DOMAIN_ID=os.environ['ROS_DOMAIN_ID']),
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
        self.lines = []
        self.pids = {}
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self):
        for line in self.proc.stdout:
            self.lines.append(line)
            m = _STARTED.search(line)
            if m:
                try:
                    self.pids[m.group(1)] = Pid.of(int(m.group(2)))
                except (OSError, IndexError, ValueError):
                    pass     # ended already: nothing left to stop or to wait for

    @property
    def output(self):
        return ''.join(self.lines)

    def wait_started(self, names, timeout=60.0):
        """Wait until the supervisor reports every node of ``names`` started; return the pids."""
        deadline = time.monotonic() + timeout
        while not set(names) <= set(self.pids) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert set(names) <= set(self.pids), self.output
        return {name: self.pids[name] for name in names}

    def kill(self):
        """SIGKILL the supervising process alone (not its nodes); return the time it died."""
        self.proc.kill()
        self.proc.wait(timeout=10.0)
        return time.monotonic()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=10.0)
        stop_all(list(self.pids.values()))
        self._reader.join(timeout=2.0)
        return False


class Streamer:
    """Publishes one command on /monet/command at 50 Hz, freshly stamped, until closed."""

    def __init__(self, probe, value):
        self._probe = probe
        self._pub = probe.publisher(TwistStamped, '/monet/command', qos.COMMAND)
        self.value = value
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while not self._stop.wait(0.02):
            stamp = self._probe.node.get_clock().now().nanoseconds
            self._pub.publish(conv.command_to_msg(*self.value, stamp_ns=stamp))

    def close(self):
        self._stop.set()
        self._thread.join(timeout=2.0)


def _us(steering, throttle):
    return p.command_to_us(round(steering * 1000)), p.command_to_us(round(throttle * 1000))


def _bridge(port, **params):
    """The serial_bridge node spec, on ``port``, armed from the start, as up robot runs it."""
    cmd = [sys.executable, '-m', 'monet_ros.nodes.serial_bridge', '--ros-args',
           '--params-file', str(bringup.config_dir() / 'serial_bridge.yaml')]
    values = {'port': str(port), 'port_topic': '', 'arm_on_start': True, **params}
    for key, value in values.items():
        cmd += ['-p', f'{key}:={bringup.param_text(value)}']
    return bringup.NodeSpec(name='serial_bridge', cmd=cmd)


def test_the_nodes_of_a_killed_supervisor_end():
    """SIGKILL of the supervising process: every node it started ends (SIGTERM by the kernel)."""
    specs = [bringup.NodeSpec(name=n, cmd=[sys.executable, '-c', SLEEPER])
             for n in ('alpha', 'beta', 'gamma')]
    with Supervised(specs) as sup:
        pids = sup.wait_started(['alpha', 'beta', 'gamma'])
        killed = sup.kill()
        states = wait_gone(pids, GONE_S)
        print(f'\nstub nodes gone {time.monotonic() - killed:.2f} s after the SIGKILL')
        assert all(s != 'alive' for s in states.values()), (states, sup.output)


@pytest.mark.slow
def test_a_node_launched_from_a_passing_thread_outlives_the_thread():
    """The parent-death signal follows the thread that forked: a launch from a thread that
    then ends must not stop the node (the supervisor forks from one that lives on)."""
    sup = bringup.Supervisor([], out=open(os.devnull, 'w'), env={})
    try:
        spec = bringup.NodeSpec(name='sleeper', cmd=[sys.executable, '-c', SLEEPER])
        t = threading.Thread(target=sup.launch, args=(spec,))
        t.start()
        t.join()
        time.sleep(1.0)
        assert sup.procs['sleeper'].poll() is None
    finally:
        sup.stop()
        sup.out.close()
    assert sup.procs['sleeper'].poll() is not None


@pytest.mark.slow
def test_a_killed_supervisor_s_bridge_disarms_the_virtual_board():
    """The bridge of a SIGKILLed supervisor sends DISARM and ends: the board, driving a moment
    before, is DISARMED (only a DISARM frame does that: the watchdog gives FAILSAFE) and
    neutral, while the model's commands keep coming."""
    va = VirtualArduino().start()
    try:
        with Probe('supervisor_death_probe') as probe, \
                Supervised([_bridge(va.port, **FAST)]) as sup:
            model = Streamer(probe, DRIVE)
            try:
                pids = sup.wait_started(['serial_bridge'])
                assert va.wait_for(lambda v: v.mode is Mode.ARMED
                                   and v.output_us == _us(*DRIVE), 90.0), sup.output
                killed = sup.kill()
                states = wait_gone(pids, GONE_S)
                gone_s = time.monotonic() - killed
                assert states['serial_bridge'] != 'alive', (states, sup.output)
                assert va.wait_for(lambda v: v.mode is Mode.DISARMED, 5.0), va.mode
                assert va.output_us == NEUTRAL
                print(f'\nvirtual board: bridge gone {gone_s:.2f} s after the SIGKILL, board '
                      f'{va.mode.name}')
            finally:
                model.close()
    finally:
        va.stop()


@pytest.fixture(scope='module')
def sim_build(tmp_path_factory):
    fh.require_tools()
    out = tmp_path_factory.mktemp('supervisor_fitl')
    elf, _, _ = fh.build_firmware(out / 'obj')
    return fh.build_sim(out), elf


def _frames(event):
    return p.FrameDecoder().feed(bytes.fromhex(event[2][0])) if event[2] else []


def _pwm(e):
    return int(e[2][0]), int(e[2][1])


@pytest.mark.slow
def test_a_killed_supervisor_s_bridge_disarms_the_firmware(sim_build, tmp_path):
    """On the Nano firmware in simavr: driving, the supervisor is SIGKILLed; the bridge ends,
    a DISARM frame reaches the board, which reports DISARMED and outputs neutral."""
    sim_exe, elf = sim_build
    link = tmp_path / 'ttyNANO'
    with fh.SimBoard(sim_exe, elf, link) as board, Probe('supervisor_fitl_probe') as probe, \
            Supervised([_bridge(link, require_pty=True, **FAST)]) as sup:
        model = Streamer(probe, DRIVE)
        try:
            pids = sup.wait_started(['serial_bridge'])
            drive = board.wait_event(lambda e: e[0] == 'PWM' and _pwm(e) == _us(*DRIVE), 90.0)
            assert drive is not None, (board.output(), sup.output)
            mark = len(board.snapshot())
            killed = sup.kill()
            states = wait_gone(pids, GONE_S)
            gone_s = time.monotonic() - killed
            assert states['serial_bridge'] != 'alive', (states, sup.output)
            disarm = board.wait_event(lambda e: e[0] == 'RX' and any(
                f.type is p.FrameType.DISARM for f in _frames(e)), 10.0, start=mark)
            assert disarm is not None, board.output()
            # The board says so itself: DISARMED, both outputs neutral (a PWM event comes only
            # with a change, and a command gone stale on a busy host may have made it before).
            status = board.wait_event(lambda e: e[0] == 'TX' and e[1] > disarm[1] and any(
                f.type is p.FrameType.STATUS and f.message.mode == Mode.DISARMED
                and (f.message.steering_us, f.message.throttle_us) == NEUTRAL
                for f in _frames(e)), 10.0, start=mark)
            assert status is not None, board.output()
            assert board.pwm() == NEUTRAL, board.output()
            print(f'\nfirmware: bridge gone {gone_s:.2f} s after the SIGKILL, board DISARMED')
        finally:
            model.close()
