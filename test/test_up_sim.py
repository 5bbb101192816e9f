"""`monet-ros up sim` as a user runs it: no wiring step, decisions on the default pair, clean stop.

The bridge finds the virtual Arduino by itself (the latched /sim/serial_port) and arms it; the
shipped monet_ref.onnx and decoder.json (fitted on monet_ref.pt) publish decisions with the
default binding check on; Ctrl-C (SIGINT to `monet-ros up` alone, as a terminal sends it: the
nodes run in their own sessions) ends it with status 0 and no traceback, whether the nodes are
running or still starting. The sim world's map files, in a temporary folder while it runs, are
gone after it.

However `up` ends (SIGKILL, SIGHUP as a closed terminal sends it, SIGTERM as timeout, systemd and
docker stop send it), its nodes end with it and its temporary folder goes; a second `up` on the
same ROS domain refuses to start, in one line.
"""
import json
import os
import pathlib
import re
import signal
import subprocess
import sys
import threading
import time

from geometry_msgs.msg import PoseStamped, TwistStamped
import pytest
from rclpy.qos import QoSProfile, ReliabilityPolicy
from ros_harness import Probe
from std_msgs.msg import String
from test_supervisor_death import describe_alive, GONE_S, Pid, stop_all, wait_gone

from monet_ros import bringup
from monet_ros.nodes import conversions as conv
from monet_ros.nodes import qos

# Every test here starts nodes or processes, or takes seconds: not in make test-fast.
pytestmark = pytest.mark.slow


class Up:
    """`python -m monet_ros.cli up sim ...` with its output collected."""

    def __init__(self, *argv):
        self.proc = subprocess.Popen(
            # A node on a starved CI machine may need more than the 10 s a user gets to end
            # after its SIGTERM; a node that never ends is still killed, and the test fails.
            [sys.executable, '-m', 'monet_ros.cli', 'up', 'sim', '--sigterm-timeout', '45',
             *argv],
            env=dict(os.environ, PYTHONUNBUFFERED='1', ROS_DOMAIN_ID=os.environ['ROS_DOMAIN_ID']),
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, text=True,
            # A terminal's Ctrl-C: SIGINT with Python's default handling, whatever ran pytest.
            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
        self.lines = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self):
        for line in self.proc.stdout:
            self.lines.append(line)

    @property
    def output(self):
        return ''.join(self.lines)

    def wait_for(self, text, timeout):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and self.proc.poll() is None:
            if text in self.output:
                return True
            time.sleep(0.1)
        return text in self.output

    def ctrl_c(self, timeout=120.0):
        """SIGINT `monet-ros up` (not the nodes); return its exit status."""
        self.proc.send_signal(signal.SIGINT)
        try:
            return self.proc.wait(timeout=timeout)
        finally:
            self._reader.join(timeout=5.0)

    def node_pids(self, names, timeout=60.0):
        """{name: Pid} of the nodes `up` reports started, once it has reported all ``names``."""
        pattern = re.compile(r'started (\w+) \(pid (\d+)\)')
        assert self.wait_for(f'started {names[-1]}', timeout), self.output[-4000:]
        found = dict(pattern.findall(self.output))
        assert set(names) <= set(found), self.output[-4000:]
        return {name: Pid.of(int(found[name])) for name in names}

    def kill(self):
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=30.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


def _assert_clean_stop(up, status):
    text = up.output
    assert status == 0, text[-4000:]
    assert 'Ctrl-C, stopping all nodes' in text, text[-4000:]
    assert 'Traceback' not in text and 'KeyboardInterrupt' not in text, text[-6000:]
    bad = [ln for ln in text.splitlines()
           if '[FATAL]' in ln or 'ignored SIGTERM' in ln or 'while stopping' in ln]
    assert not bad, '\n'.join(bad) + '\n' + text[-4000:]
    # The map files up sim wrote for pose and topology_map went with the run.
    for folder in re.findall(r'localising on map file (\S+)/[^/\s]+\.yaml', text):
        assert not pathlib.Path(folder).exists(), folder


@pytest.mark.parametrize('namespace', ['', 'car1'])
def test_up_sim_drives_the_virtual_board_decides_and_stops_cleanly(namespace):
    """No port step, no model parameter: armed board, labels from the default pair; clean stop.

    With ``--namespace car1`` the same happens under /car1 (the bridge finds the port the sim
    announces there, every node gets its config), and nothing is published at the root.
    """
    prefix = f'/{namespace}' if namespace else ''
    mode, stamped, port = (f'{prefix}/vehicle/mode', f'{prefix}/monet/decision/stamped',
                           f'{prefix}/sim/serial_port')
    with Probe('up_sim_probe') as probe:
        probe.subscribe(String, mode, qos.LATCHED)
        probe.subscribe(String, stamped, qos.DECISION)
        probe.subscribe(String, port, qos.LATCHED)
        if namespace:
            probe.subscribe(String, '/monet/decision/stamped', qos.DECISION)
        up = Up(*(['--namespace', namespace] if namespace else []))
        try:
            assert probe.wait_for(lambda: any(m.data == 'armed' for m in probe.messages(
                mode)), 120.0), up.output[-4000:]
            ports = probe.wait_for_messages(port, 1, timeout=30.0)
            assert ports and probe.wait_for(
                lambda: f'{ports[-1].data} at 115200 baud' in up.output, 10.0), up.output
            assert 'pseudo-terminals only' in up.output
            assert probe.wait_for(lambda: len(probe.messages(stamped)) >= 3,
                                  120.0), up.output[-4000:]
            # pose localises on the sim world's exported map, from the sim's spawn.
            assert re.search(r'localising on map file \S+/env1\.yaml, at the initial pose',
                             up.output), up.output[-4000:]
            record = json.loads(probe.messages(stamped)[-1].data)
            assert record['label'] in ('ST', 'LT', 'RT', 'CA') and record['stamp_ns'] > 0
            if namespace:
                assert f'namespace /{namespace}' in up.output
                assert probe.messages('/monet/decision/stamped') == []
            status = up.ctrl_c()
        finally:
            up.kill()
    _assert_clean_stop(up, status)


def test_ctrl_c_while_the_nodes_start_prints_no_traceback():
    """Ctrl-C as soon as every node is spawned (still importing, loading the model): quiet."""
    up = Up()
    try:
        assert up.wait_for('started serial_bridge', 60.0), up.output
        status = up.ctrl_c()
    finally:
        up.kill()
    _assert_clean_stop(up, status)


# A short held-out scenario, as test/test_stack_closed_loop.py drives it with MoNet alone.
HYBRID_SCENARIO = ('--param', 'sim.world=heldout', '--param', 'sim.scenarios=heldout',
                   '--param', 'sim.scenario_names=st_south_east_bound',
                   '--param', 'sim.settle_s=1.5', '--param', 'sim.exit_when_done=true')


def _subscribers(probe, topic):
    return {info.node_name for info in probe.node.get_subscriptions_info_by_topic(topic)}


def test_up_sim_hybrid_drives_the_scenario_through_the_arbiter():
    """`up sim --hybrid`: the bridge drives /hybrid/command, the arbiter's pick, to the goal.

    Only the bridge reads /hybrid/command and it no longer reads /monet/command (which the
    arbiter does); every command driven is one of MoNet's or the controller's, with its stamp;
    /hybrid/source names a source; the scenario ends in success and up stops by itself.
    """
    topics = {'/hybrid/command': TwistStamped, '/monet/command': TwistStamped,
              '/controller/command': TwistStamped}
    # Deep reliable history (compatible with the command profile's depth 1), so a probe slowed
    # by a loaded host keeps what it was sent rather than only the newest command.
    deep = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    with Probe('up_hybrid_probe') as probe:
        for topic, kind in topics.items():
            probe.subscribe(kind, topic, deep)
        probe.subscribe(String, '/hybrid/source', qos.LATCHED)
        probe.subscribe(String, '/vehicle/mode', qos.LATCHED)
        probe.subscribe(String, '/sim/outcome', qos.DECISION)
        up = Up('--hybrid', *HYBRID_SCENARIO)
        try:
            assert probe.wait_for(lambda: any(m.data == 'armed' for m in probe.messages(
                '/vehicle/mode')), 120.0), up.output[-4000:]
            assert probe.wait_for(lambda: any(
                m.data.startswith(('monet:', 'controller:'))
                for m in probe.messages('/hybrid/source')), 120.0), up.output[-4000:]
            assert probe.wait_for(lambda: len(probe.messages('/hybrid/command')) >= 20, 60.0)
            hybrid = _subscribers(probe, '/hybrid/command')
            monet = _subscribers(probe, '/monet/command')
            assert 'serial_bridge' in hybrid and 'arbiter' not in hybrid, hybrid
            assert 'arbiter' in monet and 'serial_bridge' not in monet, monet
            assert 'arbiter' in _subscribers(probe, '/controller/command')
            status = up.proc.wait(timeout=180.0)
        finally:
            up.kill()
    text = up.output
    assert status == 0 and 'sim finished, stopping the other nodes' in text, text[-4000:]
    assert 'Traceback' not in text and '[FATAL]' not in text, text[-6000:]
    outcomes = [json.loads(m.data) for m in probe.messages('/sim/outcome')]
    assert [o['outcome'] for o in outcomes] == ['success'], (outcomes, text[-4000:])
    # What the bridge drove is what a source sent, stamp and values (the one neutral command
    # of a switch to 'none' aside).
    # A camera frame and a scan can share a stamp (15 Hz and 40 Hz meet every 0.2 s), so
    # MoNet's and the controller's commands are told apart by stamp and values together.

    def key(m):
        return conv.stamp_to_ns(m.header.stamp), m.twist.angular.z, m.twist.linear.x
    sent = {key(m) for topic in ('/monet/command', '/controller/command')
            for m in probe.messages(topic)}
    driven = [m for m in probe.messages('/hybrid/command')
              if (m.twist.angular.z, m.twist.linear.x) != (0.0, 0.0)]
    matched = [m for m in driven if key(m) in sent]
    # The probe may still miss a source message the arbiter got (the publishers keep one
    # command, depth 1, for resending): most, not all.
    assert driven and len(matched) >= 0.8 * len(driven), (len(matched), len(driven))
    switches = [m.data for m in probe.messages('/hybrid/source')]
    print(f'up sim --hybrid: {outcomes[0]["time_s"]:.2f} s, sources {switches}')


def _armed(probe, topic='/vehicle/mode'):
    return any(m.data == 'armed' for m in probe.messages(topic))


@pytest.mark.parametrize('signum', [signal.SIGKILL, signal.SIGHUP, signal.SIGTERM],
                         ids=lambda s: signal.Signals(s).name)
def test_up_sim_takes_its_nodes_and_its_folder_with_it_however_it_ends(signum):
    """kill -9, -HUP or -TERM of `up sim` while it drives: each of its 6 nodes ends (by pid),
    nothing simulates or drives the car any more, and its temporary map folder is gone.

    SIGHUP and SIGTERM are Ctrl-C: an orderly stop with the same message and status 0.
    """
    truth = '/sim/ground_truth_pose'
    with Probe('up_death_probe') as probe:
        probe.subscribe(String, '/vehicle/mode', qos.LATCHED)
        probe.subscribe(PoseStamped, truth, qos.SENSOR)
        up = Up()
        pids = {}
        try:
            assert probe.wait_for(lambda: _armed(probe), 120.0), up.output[-4000:]
            pids = up.node_pids(bringup.MODES['sim'])
            assert up.wait_for('localising on map file', 120.0), up.output[-4000:]
            folder = pathlib.Path(re.search(r'localising on map file (\S+)/env1\.yaml',
                                            up.output).group(1))
            assert folder.is_dir() and probe.wait_for_messages(truth, 5, 30.0)
            killed = time.monotonic()
            os.kill(up.proc.pid, signum)
            states = wait_gone(pids, GONE_S)
            gone_s = time.monotonic() - killed
            assert all(s != 'alive' for s in states.values()), (
                states, describe_alive(pids), up.output[-4000:])
            # The sim hosts the virtual board: gone, nothing drives the simulated car. Poses
            # it sent before it ended may still land (a loaded machine delivered 3 in the next
            # second); none may be stamped (the sim's wall clock) after it was seen gone.
            gone_ns = time.time_ns()
            time.sleep(1.0)
            late = [conv.stamp_to_ns(m.header.stamp) - gone_ns for m in probe.messages(truth)
                    if conv.stamp_to_ns(m.header.stamp) > gone_ns]
            assert not late, late
            status = up.proc.wait(timeout=30.0)
            # The temporary folder goes with up, also when up itself could not remove it.
            assert probe.wait_for(lambda: not folder.exists(), 10.0), folder
            print(f'\nup sim, {signal.Signals(signum).name}: nodes gone {gone_s:.2f} s after '
                  'the signal')
        finally:
            up.kill()
            stop_all(list(pids.values()))
    text = up.output
    if signum == signal.SIGKILL:
        assert status == -signal.SIGKILL
    else:
        assert status == 0, text[-4000:]
        assert f'{signal.Signals(signum).name}, stopping all nodes' in text, text[-4000:]
        assert 'Traceback' not in text and 'ignored SIGTERM' not in text, text[-6000:]


def test_a_second_up_on_the_same_domain_refuses_in_one_line():
    """With `up sim` running, a second `up sim` on its ROS domain starts no node: one line says
    why, status 2, and the first stack runs on undisturbed."""
    with Probe('up_twice_probe') as probe:
        probe.subscribe(String, '/vehicle/mode', qos.LATCHED)
        first, second = Up(), None
        try:
            assert probe.wait_for(lambda: _armed(probe), 120.0), first.output[-4000:]
            second = Up()
            try:
                refused = second.proc.wait(timeout=60.0)
            except subprocess.TimeoutExpired:
                refused = None
            second._reader.join(timeout=5.0)
            lines = second.output.splitlines()
            assert refused == 2 and len(lines) == 1, second.output[-4000:]
            domain = os.environ['ROS_DOMAIN_ID']
            assert lines[0].startswith('monet-ros up: ') and f'ROS domain {domain}' in lines[0]
            assert 'already' in lines[0] and 'ROS_DOMAIN_ID' in lines[0], lines[0]
            assert f'pid {first.proc.pid}' in lines[0], lines[0]    # the first up, named
            assert first.proc.poll() is None and _armed(probe)
            status = first.ctrl_c()
        finally:
            if second is not None:
                second.kill()
            first.kill()
    _assert_clean_stop(first, status)
