"""arbiter node contract: the real node over loopback DDS, fed MoNet, the controller and /scan.

A probe publishes what the monet, interpreter and controller nodes and the LiDAR would, at
20 Hz, and the test changes what they say phase by phase: MoNet confident, uncertain, facing a
box, silent; the controller silent. The arbiter's /hybrid/command must carry the chosen
source's commands with their own stamps and /hybrid/source must say why. The timeouts are
longer than the defaults so that a loaded machine cannot make a phase switch by itself.
"""
import math
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import TwistStamped
import numpy as np
import pytest
from ros_harness import diagnostic, NodeProcess, Probe
from sensor_msgs.msg import LaserScan
from std_msgs.msg import Float32, Float32MultiArray, String

from monet_ros.control.arbiter import command_ttc, TtcConfig
from monet_ros.nodes import conversions as conv
from monet_ros.nodes import qos

# Every test here starts nodes or processes, or takes seconds: not in make test-fast.
pytestmark = pytest.mark.slow

CLASSES = ('ST', 'LT', 'RT', 'CA')
STRAIGHT = (0.85, 0.05, 0.05, 0.05)
BOX = (0.2, 0.05, 0.05, 0.7)
ANGLES = -2.356 + 0.004363 * np.arange(1081)
CLEAR = np.full(1081, np.inf, dtype=np.float32)
WALL = np.where(np.cos(ANGLES) > 0, 1.0 / np.cos(ANGLES), np.inf).astype(np.float32)
MONET_STEERING, CONTROLLER_STEERING = 0.1, -0.2
MONET_STAMP0, CONTROLLER_STAMP0 = 1_000_000_000, 5_000_000_000
PARAMS = {'entropy_high_frames': 5, 'entropy_low_frames': 5, 'min_hold_s': 0.5,
          'monet_timeout_s': 1.0, 'decision_timeout_s': 1.0, 'controller_timeout_s': 1.0,
          'ttc_timeout_s': 2.0, 'use_odometry': False,
          # The rules below as the test drives them: the CA rule at 1.5 s, no TTC-alone rule.
          'collision_ttc_s': 1.5, 'ttc_handover_s': 0.0}
COMMAND, SOURCE, DIAG = '/hybrid/command', '/hybrid/source', '/diagnostics'


class Feed:
    """Publishes the arbiter's inputs at 20 Hz from a thread, as ``state`` says."""

    def __init__(self, probe):
        self.monet = probe.publisher(TwistStamped, '/monet/command', qos.COMMAND)
        self.controller = probe.publisher(TwistStamped, '/controller/command', qos.COMMAND)
        self.probabilities = probe.publisher(Float32MultiArray, '/monet/decision/probabilities',
                                             qos.DECISION)
        self.entropy = probe.publisher(Float32, '/monet/decision/entropy', qos.DECISION)
        self.scan = probe.publisher(LaserScan, '/scan', qos.SENSOR)
        self.state = {'monet': True, 'controller': False, 'entropy': 0.3,
                      'probabilities': STRAIGHT, 'ranges': CLEAR}
        self.k = 0
        self._running = True
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while self._running:
            s = dict(self.state)
            self.k += 1
            if s['monet']:
                self.monet.publish(conv.command_to_msg(MONET_STEERING, 0.5,
                                                       stamp_ns=MONET_STAMP0 + self.k))
                self.probabilities.publish(conv.float_array(s['probabilities'], CLASSES))
                self.entropy.publish(Float32(data=s['entropy']))
            if s['controller']:
                self.controller.publish(conv.command_to_msg(CONTROLLER_STEERING, 0.3,
                                                            stamp_ns=CONTROLLER_STAMP0 + self.k))
            self.scan.publish(conv.scan_to_msg(
                s['ranges'], angle_min=float(ANGLES[0]), angle_increment=0.004363,
                range_min=0.02, range_max=20.0, stamp_ns=self.k))
            time.sleep(0.05)

    def stop(self):
        self._running = False
        self._thread.join(timeout=2.0)


def _sources(probe):
    return [m.data for m in probe.messages(SOURCE)]


def _counters(probe):
    status = diagnostic(probe, 'arbiter')
    return {} if status is None else status.values


class Switches:
    """The /hybrid/source texts in order: each ``next`` is the following switch, and no other."""

    def __init__(self, probe, node):
        self.probe, self.node, self.seen = probe, node, 0

    def next(self, prefix, timeout=30.0):
        """Wait for the next /hybrid/source text; it must start with ``prefix``; return it."""
        assert self.probe.wait_for(lambda: len(_sources(self.probe)) > self.seen, timeout), \
            (prefix, _sources(self.probe), self.node.output[-3000:])
        text = _sources(self.probe)[self.seen]
        self.seen += 1
        assert text.startswith(prefix), (prefix, _sources(self.probe))
        return text


def _driven(probe, steering, count, timeout=30.0):
    """Wait until the last ``count`` hybrid commands are all of the source with ``steering``."""
    def ok():
        last = probe.messages(COMMAND)[-count:]
        return len(last) == count and all(
            math.isclose(m.twist.angular.z, steering, abs_tol=1e-6) for m in last)
    return probe.wait_for(ok, timeout)


def test_arbiter_hands_over_and_back_by_entropy_collision_and_staleness():
    with Probe('arbiter_probe') as probe:
        probe.subscribe(TwistStamped, COMMAND, qos.COMMAND)
        probe.subscribe(String, SOURCE, qos.LATCHED)
        probe.subscribe(DiagnosticArray, DIAG, qos.DIAGNOSTICS)
        with NodeProcess('arbiter', params=PARAMS) as node:
            switches = Switches(probe, node)
            switches.next('none: waiting for MoNet and the controller')
            feed = Feed(probe)
            try:
                # MoNet alone, confident, the road clear: MoNet drives, its stamps kept.
                # (The streak counts decisions until every condition holds: 5 or more.)
                ready = switches.next('monet: entropy below 0.8 for ')
                assert _driven(probe, MONET_STEERING, 5), node.output[-3000:]
                last = probe.messages(COMMAND)[-1]
                assert conv.stamp_to_ns(last.header.stamp) > MONET_STAMP0
                assert last.twist.linear.x == 0.5 and ready.endswith('time to collision clear')
                # Uncertain for 5 decisions: the controller drives.
                feed.state.update(controller=True)
                # The controller's commands are in (counted on /diagnostics), not a fixed sleep.
                assert probe.wait_for(
                    lambda: int(_counters(probe).get('controller_commands', 0)) > 0, 30.0)
                feed.state.update(entropy=1.21)
                switches.next('controller: entropy 1.21 above 1.1 for 5 decisions')
                assert _driven(probe, CONTROLLER_STEERING, 5), node.output[-3000:]
                assert conv.stamp_to_ns(probe.messages(COMMAND)[-1].header.stamp) \
                    > CONTROLLER_STAMP0
                # Confident again: handed back after the hold time.
                feed.state.update(entropy=0.3)
                back = switches.next('monet: entropy below 0.8 for ')
                assert 'time to collision clear, controller held 0.' in back, back
                assert _driven(probe, MONET_STEERING, 5), node.output[-3000:]
                # A CA decision with a wall 1 m ahead, on MoNet's arc at its 0.75 m/s.
                ttc = command_ttc(WALL, ANGLES, steering=MONET_STEERING, throttle=0.5,
                                  config=TtcConfig())
                assert 0.7 < ttc < (1.0 - TtcConfig().front_m) / 0.75
                feed.state.update(probabilities=BOX, ranges=WALL)
                switches.next(f'controller: CA decision (P 0.70) and time to collision '
                              f'{ttc:.2f} s below 1.5 s')
                assert _driven(probe, CONTROLLER_STEERING, 3), node.output[-3000:]
                feed.state.update(probabilities=STRAIGHT, ranges=CLEAR)
                assert 'controller held' in switches.next('monet: entropy below 0.8 for ')
                assert _driven(probe, MONET_STEERING, 3), node.output[-3000:]
                # MoNet goes silent: handed over on its timeout (1 s here).
                feed.state.update(monet=False)
                stale = switches.next('controller: MoNet command stale')
                assert 'limit 1 s' in stale
                assert _driven(probe, CONTROLLER_STEERING, 3), node.output[-3000:]
                # The controller goes silent too: one neutral command, then nothing.
                feed.state.update(controller=False)
                stop = switches.next('none: controller command stale')
                assert stop.endswith(': neutral')
                assert probe.wait_for(lambda: probe.messages(COMMAND)[-1].twist.linear.x == 0.0,
                                      10.0)
                neutral = probe.messages(COMMAND)[-1]
                assert neutral.twist.angular.z == 0.0
                n = len(probe.messages(COMMAND))
                time.sleep(1.0)
                assert len(probe.messages(COMMAND)) == n
                assert probe.wait_for(
                    lambda: _counters(probe).get('switches_controller_stale') == '1', 10.0)
                counts = _counters(probe)
                assert {k: counts[f'switches_{k}'] for k in (
                    'monet_ready', 'entropy', 'handback', 'collision', 'monet_stale',
                    'controller_stale', 'decision_stale', 'ttc')} == {
                    'monet_ready': '1', 'entropy': '1', 'handback': '2', 'collision': '1',
                    'monet_stale': '1', 'controller_stale': '1', 'decision_stale': '0',
                    'ttc': '0'}, counts
                assert counts['switches'] == '7' and counts['source'] == 'none'
            finally:
                feed.stop()
            assert node.stop() == 0, node.output[-3000:]
        assert 'switch to controller: entropy 1.21' in node.output
        assert 'Traceback' not in node.output


def test_inconsistent_rules_fail_start_up_in_one_line():
    with NodeProcess('arbiter', params={'entropy_low': 1.2, 'entropy_high': 1.0}) as node:
        assert node.wait(60.0) == 1, node.output
    fatal = [line for line in node.output.splitlines() if '[FATAL]' in line]
    assert len(fatal) == 1 and 'entropy_low' in fatal[0], node.output
    assert 'Traceback' not in node.output
