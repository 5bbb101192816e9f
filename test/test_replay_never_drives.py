"""Replay never drives (issue 20, item 1): no command, arming or override topic is played.

The bag holds what the issue found played: /car1/teleop/command, /car1/vehicle/arm,
/hybrid/command and /controller/command (and the model's /car1/monet/command), beside a camera.
Played as is by the replay node, none of them is published; named in ``topics`` or remapped
onto, the replay refuses to start; only ``play_command_topics`` plays one, with a WARN; ``up
replay`` locks that parameter. A serial bridge in /car1 with arm_on_start=false, talking to the
virtual Arduino on a pty and to the Nano firmware in simavr, stays DISARMED at 1500 us while the
bag plays (before the fix the replay armed it and the board drove at 1750/1900 us).
"""
import threading
import time

import firmware_harness as fh
from geometry_msgs.msg import TwistStamped
import numpy as np
import pytest
from rclpy.qos import QoSProfile, ReliabilityPolicy
from ros_harness import NodeProcess, Probe
from sensor_msgs.msg import Image
from std_msgs.msg import Bool

from monet_ros import bringup
from monet_ros.bags import messages as m
from monet_ros.bags.writer import BagWriter
from monet_ros.vehicle import protocol as p
from monet_ros.vehicle.virtual_arduino import VirtualArduino, VirtualArduinoConfig

CAMERA = '/camera/image_raw'
ARM = '/car1/vehicle/arm'
TWISTS = ('/car1/teleop/command', '/car1/monet/command', '/hybrid/command',
          '/controller/command')
COMMANDS = (*TWISTS, ARM)
BOOL = 'std_msgs/msg/Bool'
NEUTRAL = (1500, 1500)
FAST = {'hello_timeout_s': 1.0, 'silence_timeout_s': 0.5, 'backoff_initial_s': 0.05,
        'backoff_max_s': 0.2}
DEEP = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
BEST_EFFORT = QoSProfile(depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT)


def _drive_bag(path, seconds=6.0, start_ns=None):
    """A camera at 10 Hz; steering 0.5, throttle 0.8 (1750/1900 us) at 20 Hz; arm at 5 Hz.

    Stamped from ``start_ns`` (default: 3 s from now), so that the commands are fresh by stamp
    for a bridge that judges them (max_command_age_s) when the bag is played a few seconds
    later: before the fix that is what let the model command drive once the replay had armed.
    """
    t0 = time.time_ns() + 3 * 10**9 if start_ns is None else start_ns
    arm = m.typestore().types[BOOL](data=True)
    with BagWriter(path) as w:
        w.add_topic(CAMERA, m.IMAGE, 'sensor')
        for name in TWISTS:
            w.add_topic(name, m.TWIST_STAMPED, 'command')
        w.add_topic(ARM, BOOL, 'command')
        for k in range(int(seconds * 20)):
            t = t0 + k * 50_000_000
            if k % 2 == 0:
                w.write(CAMERA, t, m.numpy_to_image(np.full((4, 6), k % 256, np.uint8),
                                                    stamp_ns=t, frame_id='camera'))
            for name in TWISTS:
                w.write(name, t + 1000, m.command_to_msg(0.5, 0.8, stamp_ns=t))
            if k % 4 == 0:
                w.write(ARM, t + 2000, m.serialize(arm, BOOL))
    return path


class _Sink:
    """Counts what arrives on the camera and on every command topic (raw, any publisher)."""

    def __init__(self, probe, extra=()):
        self.got = {name: 0 for name in (CAMERA, *COMMANDS, *extra)}
        self._lock = threading.Lock()
        probe.node.create_subscription(Image, CAMERA, self._cb(CAMERA), BEST_EFFORT, raw=True)
        for name in (*TWISTS, *extra):
            probe.node.create_subscription(TwistStamped, name, self._cb(name), DEEP, raw=True)
        probe.node.create_subscription(Bool, ARM, self._cb(ARM), DEEP, raw=True)

    def _cb(self, name):
        def callback(_):
            with self._lock:
                self.got[name] += 1
        return callback

    def commands(self):
        with self._lock:
            return {name: n for name, n in self.got.items() if name != CAMERA and n}


@pytest.mark.slow
def test_plain_replay_publishes_no_command_of_any_namespace(tmp_path):
    """``python -m monet_ros.nodes.replay -p bag:=BAG``: the camera plays, no command topic.

    Before the fix /car1/teleop/command, /car1/vehicle/arm, /hybrid/command and
    /controller/command were all played (only the exact root names were skipped).
    """
    bag = _drive_bag(tmp_path / 'bag', seconds=2.0)
    with Probe('never_drives_probe') as probe:
        sink = _Sink(probe)
        with NodeProcess('replay', params={'bag': str(bag), 'wait_for_subscribers': 1}) as node:
            code = node.wait(60.0)
        probe.wait_for(lambda: False, 0.5)      # anything in flight lands
    assert code == 0, node.output
    assert sink.got[CAMERA] > 0, node.output
    assert sink.commands() == {}, (sink.commands(), node.output)
    skipped = [ln for ln in node.output.splitlines() if 'skipping' in ln]
    assert sorted(name for name in COMMANDS if any(name + ':' in ln for ln in skipped)) == \
        sorted(COMMANDS), node.output
    assert len(skipped) == len(COMMANDS), node.output


@pytest.mark.slow
def test_only_play_command_topics_plays_a_command_with_a_warning(tmp_path):
    """``play_command_topics:=/hybrid/command`` plays that one (a WARN says so), no other."""
    bag = _drive_bag(tmp_path / 'bag', seconds=1.0)
    with Probe('never_drives_probe') as probe:
        sink = _Sink(probe)
        params = {'bag': str(bag), 'rate': 0.0, 'wait_for_subscribers': 1,
                  'play_command_topics': '/hybrid/command'}
        with NodeProcess('replay', params=params) as node:
            code = node.wait(60.0)
        probe.wait_for(lambda: sink.got['/hybrid/command'] >= 20, 5.0)
    assert code == 0, node.output
    assert set(sink.commands()) == {'/hybrid/command'}, (sink.commands(), node.output)
    warned = [ln for ln in node.output.splitlines()
              if 'WARN' in ln and 'playing /hybrid/command' in ln]
    assert len(warned) == 1 and 'play_command_topics' in warned[0], node.output


@pytest.mark.slow
@pytest.mark.parametrize('params', [
    {'topics': f'{CAMERA},{ARM}'},
    {'remap': '/hybrid/command:=/replayed/hybrid'},
    {'topics': CAMERA, 'remap': f'{CAMERA}:=/monet/command'},
], ids=['named-in-topics', 'remapped', 'remap-target'])
def test_naming_a_command_topic_is_refused_in_one_line(tmp_path, params):
    """Naming a command topic in ``topics`` or ``remap`` (or remapping onto one) is no licence:
    the replay refuses to start, in one line naming play_command_topics, and plays nothing."""
    bag = _drive_bag(tmp_path / 'bag', seconds=1.0)
    with Probe('never_drives_probe') as probe:
        sink = _Sink(probe, extra=('/replayed/hybrid', '/monet/command'))
        with NodeProcess('replay', params={'bag': str(bag), 'rate': 0.0, **params}) as node:
            code = node.wait(60.0)
        probe.wait_for(lambda: False, 0.5)
    assert code == 1, node.output
    lines = [ln for ln in node.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and 'play_command_topics' in lines[0], node.output
    assert 'Traceback' not in node.output
    assert sink.commands() == {} and sink.got[CAMERA] == 0


def test_up_replay_locks_play_command_topics(tmp_path):
    """``up replay`` never allows a command topic: the parameter is locked and passed empty."""
    for params, overlay in (({'replay': {'play_command_topics': '/hybrid/command'}}, None),
                            ({}, tmp_path / 'overlay.yaml')):
        (tmp_path / 'overlay.yaml').write_text(
            'replay:\n  ros__parameters:\n    play_command_topics: /hybrid/command\n')
        with pytest.raises(ValueError, match=r'replay\.play_command_topics is set by mode'):
            bringup.node_specs('replay', params=params, overlay=overlay,
                               nodes=('replay', 'monet', 'interpreter'))
    specs = bringup.node_specs('replay', params={'replay': {'bag': str(tmp_path / 'b')}},
                               nodes=('replay', 'monet', 'interpreter'))
    cmd = next(s.cmd for s in specs if s.name == 'replay')
    assert "play_command_topics:=''" in cmd, cmd


def _watch_replay(bag, board_state, timeout=90.0):
    """Play ``bag`` (root namespace, as the issue ran it) while sampling ``board_state()``."""
    samples = []
    params = {'bag': str(bag), 'wait_for_subscribers': 1, 'wait_timeout_s': 10.0}
    with Probe('never_drives_board_probe') as probe:
        sink = _Sink(probe)
        with NodeProcess('replay', params=params) as node:
            deadline = time.monotonic() + timeout
            while node.alive() and time.monotonic() < deadline:
                samples.append(board_state())
                time.sleep(0.01)
            code = node.wait(5.0)
        # The bridge would have acted on anything played by now.
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            samples.append(board_state())
            time.sleep(0.01)
    return code, node.output, sink, samples


def _bridge_params(port):
    # max_command_age_s at its largest, so that a command played by mistake would drive even
    # if the replay started late against the bag's stamps (what the fix must not depend on).
    return {'port': port, 'arm_on_start': False, 'require_pty': True,
            'max_command_age_s': 10.0, **FAST}


@pytest.mark.slow
def test_replay_never_arms_the_virtual_arduino(tmp_path):
    """A bridge in /car1 (arm_on_start false) on the virtual Arduino: DISARMED at 1500 us.

    Before the fix the replay armed the bridge through /car1/vehicle/arm and the board drove
    at 1750/1900 us (/car1/teleop/command and /car1/monet/command).
    """
    bag = _drive_bag(tmp_path / 'bag')
    va = VirtualArduino(VirtualArduinoConfig(boot_delay_s=0.03))
    va.start()
    try:
        with NodeProcess('serial_bridge', params=_bridge_params(va.port),
                         ros_args=('-r', '__ns:=/car1')) as bridge:
            # The bridge has the board (its HELLO answered: frames arrive) before the replay.
            assert va.wait_for(lambda v: len(v.received()) > 5, 30.0), bridge.output
            code, output, sink, samples = _watch_replay(bag, lambda: (va.mode, va.output_us))
            frames = va.received()
            alive = bridge.alive()
    finally:
        va.stop()
    assert code == 0 and sink.got[CAMERA] > 0, output
    assert alive, bridge.output
    bad = sorted({s for s in samples if s != (p.Mode.DISARMED, NEUTRAL)})
    assert samples and not bad, (bad, bridge.output)
    assert not [f for _, _, f in frames if f.type is p.FrameType.ARM
                or (f.type is p.FrameType.COMMAND and (f.message.steering, f.message.throttle)
                    != (0, 0))], bridge.output
    assert sink.commands() == {}, (sink.commands(), output)


@pytest.fixture(scope='module')
def sim_build(tmp_path_factory):
    fh.require_tools()
    out = tmp_path_factory.mktemp('never_drives_fitl')
    elf, _, _ = fh.build_firmware(out / 'obj')
    return fh.build_sim(out), elf


def _frames(event):
    return p.FrameDecoder().feed(bytes.fromhex(event[2][0])) if event[2] else []


@pytest.mark.slow
def test_replay_never_arms_the_firmware_in_simavr(sim_build, tmp_path):
    """The same on the Nano firmware in simavr: no ARM frame, no pulse but 1500 us, never ARMED.

    PWM channels are 1500 us, or 0 while Timer1 is still in its reset state at boot.
    """
    sim_exe, elf = sim_build
    bag = _drive_bag(tmp_path / 'bag')
    link = tmp_path / 'ttyNANO'
    with fh.SimBoard(sim_exe, elf, link) as board, \
            NodeProcess('serial_bridge', params=_bridge_params(str(link)),
                        ros_args=('-r', '__ns:=/car1')) as bridge:
        # The bridge has the board: host frames arrive, before the replay starts.
        assert board.wait_event(lambda e: e[0] == 'RX', 30.0) is not None, board.output()
        code, output, sink, _ = _watch_replay(bag, lambda: None)
        events = board.snapshot()
        alive = bridge.alive()
    assert code == 0 and sink.got[CAMERA] > 0, output
    assert alive, bridge.output
    pwm = [(int(e[2][0]), int(e[2][1])) for e in events if e[0] == 'PWM']
    assert pwm and all(us in (1500, 0) for pair in pwm for us in pair), pwm[-20:]
    rx = [f for e in events if e[0] == 'RX' for f in _frames(e)]
    assert rx and not [f for f in rx if f.type is p.FrameType.ARM
                       or (f.type is p.FrameType.COMMAND
                           and (f.message.steering, f.message.throttle) != (0, 0))], \
        [f.type.name for f in rx][-20:]
    modes = [f.message.mode for e in events if e[0] == 'TX' for f in _frames(e)
             if f.type is p.FrameType.STATUS]
    assert modes and set(modes) == {p.Mode.DISARMED}, sorted(set(modes))
    assert sink.commands() == {}, (sink.commands(), output)
