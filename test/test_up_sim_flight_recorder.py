"""`up sim --hybrid --flight-recorder DIR`: a snapshot per hand-over and RC override, no other.

Issue 25's done-when (docs/flight_recorder.md). The drive is test/test_up_sim.py's held-out
scenario through the arbiter. Its hand-overs are made certain rather than left to the model:
the arbiter is set so that only a stale MoNet hands over (entropy and time to collision off),
monet is held stopped (SIGSTOP) until the recorder follows /hybrid/source, so that no hand-over
comes before it can see one, and is stopped once more while it drives (monet_stale). The RC
override is the sim's /sim/rc_override hook (the virtual board's switch); the bridge then
disarms itself and the test re-arms it on /vehicle/arm. The entropy and ttc_stop triggers are
off; collision, disarm and manual stay on and must not fire. Every hand-over the arbiter logged
(``switch to ...``) is in exactly one snapshot's triggers (a window merges the triggers inside
it); a hand-over at the shutdown itself may or may not be caught.
"""
import os
import re
import signal

import pytest
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from ros_harness import Probe
from std_msgs.msg import Bool, String
from test_up_sim import HYBRID_SCENARIO, Up

from monet_ros.bags import snapshots as fmt
from monet_ros.nodes import qos

pytestmark = pytest.mark.slow

# The scenario as test_up_sim.py drives it, but up runs until the test stops it.
assert HYBRID_SCENARIO[-2:] == ('--param', 'sim.exit_when_done=true')
SCENARIO = HYBRID_SCENARIO[:-2]
ARBITER = {'entropy_high': 10.0, 'entropy_low': 10.0, 'entropy_low_frames': 1,
           'entropy_high_frames': 10000, 'collision_ttc_s': 0.0, 'ttc_handover_s': 0.0,
           'ttc_clear_s': 0.0, 'min_hold_s': 0.5,
           # MoNet on a loaded host: a command every second or two still drives.
           'monet_timeout_s': 2.0, 'decision_timeout_s': 2.0}
RECORDER = {'triggers': 'handover,rc_override,collision,disarm,manual', 'before_s': 2.0,
            'after_s': 1.0, 'fsync': False}
SWITCH = re.compile(r'\[arbiter\]: switch to (.*)$')
DEEP_LATCHED = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.TRANSIENT_LOCAL)


def _args():
    args = ['--hybrid', *SCENARIO]
    for node, values in (('arbiter', ARBITER), ('flight_recorder', RECORDER)):
        for key, value in values.items():
            text = str(value).lower() if isinstance(value, bool) else str(value)
            args += ['--param', f'{node}.{key}={text}']
    return args


def _handovers(lines):
    """The arbiter's switches in ``lines`` that leave MoNet, as '<source>: <why>' texts."""
    out, source = [], 'none'
    for line in lines:
        match = SWITCH.search(line.rstrip('\n'))
        if match:
            text = match.group(1)
            if source == 'monet' and not text.startswith('monet:'):
                out.append(text)
            source = text.split(':', 1)[0]
    return out


def _sources(probe):
    return [m.data.split(':', 1)[0] for m in probe.messages('/hybrid/source')]


def _written(folder):
    """The triggers of the complete snapshots in ``folder``, in order."""
    if not folder.is_dir():
        return []
    return [k for i in fmt.list_snapshots(folder) if not i.problem for k in i.triggers]


def _subscribed(probe, topic, node='flight_recorder'):
    return node in {i.node_name for i in probe.node.get_subscriptions_info_by_topic(topic)}


def test_up_sim_writes_a_snapshot_for_each_handover_and_rc_override_and_none_else(tmp_path):
    out = tmp_path / 'snapshots'
    monet = None
    with Probe('up_flight_probe') as probe:
        probe.subscribe(String, '/vehicle/mode', DEEP_LATCHED)
        probe.subscribe(String, '/hybrid/source', DEEP_LATCHED)
        rc = probe.publisher(Bool, '/sim/rc_override', qos.LATCHED)
        arm = probe.publisher(Bool, '/vehicle/arm', qos.COMMAND)
        up = Up(*_args(), '--flight-recorder', str(out))
        try:
            assert up.wait_for('started monet', 120.0), up.output[-4000:]
            monet = int(re.search(r'started monet \(pid (\d+)\)', up.output).group(1))
            os.kill(monet, signal.SIGSTOP)
            # No hand-over before the recorder follows the source and the board's mode.
            assert probe.wait_for(lambda: _subscribed(probe, '/hybrid/source')
                                  and _subscribed(probe, '/vehicle/mode'), 180.0), \
                up.output[-4000:]
            assert probe.wait_for(lambda: 'armed' in [m.data for m in probe.messages(
                '/vehicle/mode')], 120.0), up.output[-4000:]
            os.kill(monet, signal.SIGCONT)
            assert probe.wait_for(lambda: 'monet' in _sources(probe), 180.0), up.output[-4000:]
            # A hand-over for certain: MoNet stopped while it drives.
            os.kill(monet, signal.SIGSTOP)
            assert probe.wait_for(lambda: _sources(probe)[-1] != 'monet', 30.0), \
                up.output[-4000:]
            os.kill(monet, signal.SIGCONT)
            probe.wait_for(lambda: _sources(probe)[-1] == 'monet', 60.0)
            # Its snapshot written before the override, so the two do not merge (a hand-over
            # of MoNet's own in the override's window still may).
            assert probe.wait_for(lambda: _written(out).count('handover') == len(
                _handovers(up.lines)), 60.0), up.output[-6000:]
            # The human takes the car with the RC switch, gives it back; the bridge re-arms.
            rc.publish(Bool(data=True))
            assert probe.wait_for(lambda: 'rc_override' in [m.data for m in probe.messages(
                '/vehicle/mode')], 30.0), up.output[-4000:]
            rc.publish(Bool(data=False))
            assert probe.wait_for(lambda: probe.messages('/vehicle/mode')[-1].data
                                  == 'disarmed', 30.0), up.output[-4000:]
            arm.publish(Bool(data=True))
            assert probe.wait_for(lambda: probe.messages('/vehicle/mode')[-1].data == 'armed',
                                  30.0), up.output[-4000:]

            # Every trigger so far written: the recorder's snapshots hold as many hand-overs
            # as the arbiter logged, and the override (more hand-overs may still come).
            def caught_up():
                kinds = _written(out)
                return (kinds.count('rc_override') == 1
                        and kinds.count('handover') == len(_handovers(up.lines)))
            assert probe.wait_for(caught_up, 60.0), up.output[-6000:]
            status = up.ctrl_c()
        finally:
            if monet is not None:
                try:
                    os.kill(monet, signal.SIGCONT)
                except ProcessLookupError:
                    pass
            up.kill()
    text = up.output
    assert status == 0 and 'Traceback' not in text and '[FATAL]' not in text, text[-6000:]
    stop = next(k for k, line in enumerate(up.lines) if 'Ctrl-C, stopping all nodes' in line)
    before, every = _handovers(up.lines[:stop]), _handovers(up.lines)
    infos = fmt.list_snapshots(out)
    assert infos and all(not i.problem for i in infos), infos
    kinds = [k for i in infos for k in i.triggers]
    assert set(kinds) <= {'handover', 'rc_override'}, kinds           # none otherwise
    assert kinds.count('rc_override') == 1, kinds
    assert len(before) >= 1 and len(before) <= kinds.count('handover') <= len(every), (
        kinds, every)
    for info in infos:
        if info.triggers[0] == 'handover':
            assert any(('monet -> ' + h).startswith(info.detail.rstrip('.')) for h in every), \
                (info.detail, every)
        assert info.messages > 0 and info.model_sha256, info
        assert info.path.name.startswith(fmt.utc_text(info.trigger_time_ns))
    override = [i for i in infos if 'rc_override' in i.triggers]
    assert len(override) == 1
    print(f'\nup sim --flight-recorder: {len(infos)} snapshot(s), triggers {kinds}; '
          f'hand-overs logged {every}')
