"""BridgeCore judges a command by its header stamp too, and a pty-only link refuses devices."""
import os

import pytest
from test_bridge_core import armed_core

from monet_ros.vehicle.bridge_core import BridgeConfig, stamp_verdict
from monet_ros.vehicle.link import (check_port_allowed, is_pty, LinkConfig, PortRefusedError,
                                    SerialLink)
from monet_ros.vehicle.protocol import Mode
from monet_ros.vehicle.virtual_arduino import VirtualArduino, VirtualArduinoConfig


def test_default_limit_is_well_under_a_second():
    """0.5 s: the monet node's own frame-age limit, ten 50 Hz ticks past the 0.2 s timeout."""
    cfg = BridgeConfig()
    assert cfg.command_timeout_s < cfg.max_command_age_s == 0.5 < 1.0
    with pytest.raises(ValueError, match='max_command_age_s'):
        BridgeConfig(max_command_age_s=0.0)


@pytest.mark.parametrize('age, verdict', [
    (None, 'ok'), (0.0, 'ok'), (0.49, 'ok'), (-0.49, 'ok'), (0.51, 'stale_stamp'),
    (10.0, 'stale_stamp'), (-0.51, 'future_stamp'), (-10.0, 'future_stamp'),
    (float('nan'), 'stale_stamp'), (float('inf'), 'stale_stamp'),
])
def test_stamp_verdict(age, verdict):
    """Past the limit either way is refused; a non-finite age counts as stale."""
    assert stamp_verdict(age, 0.5) == verdict


@pytest.mark.parametrize('age, reason', [(10.0, 'stale_stamp'), (-10.0, 'future_stamp')])
def test_old_or_future_stamp_sends_neutral_though_fresh_by_arrival(age, reason):
    """Arriving every tick does not help a command whose stamp is 10 s off: neutral, counted."""
    core, link, clock = armed_core()
    for _ in range(20):
        core.set_command(0.5, 0.3, stamp_age_s=age)
        d = core.tick()
        assert d.action == 'command' and d.is_neutral and d.reason == reason
        assert (link.sent[-1].steering, link.sent[-1].throttle) == (0, 0)
        clock.t += 0.02
    assert core.snapshot()[f'neutral_{reason}'] == 20
    core.set_command(0.5, 0.3, stamp_age_s=0.03)
    d = core.tick()
    assert d.reason == 'ok' and (link.sent[-1].steering, link.sent[-1].throttle) == (500, 300)


def test_a_command_ages_by_stamp_while_it_is_held():
    """Stamped 0.4 s ago on arrival: it drives for 0.1 s more, not the arrival timeout's 0.2 s."""
    core, link, clock = armed_core(command_timeout_s=0.2, max_command_age_s=0.5)
    core.set_command(0.2, 0.2, stamp_age_s=0.4)
    assert core.tick().reason == 'ok'
    clock.t += 0.09
    link.board_status(Mode.ARMED)
    assert core.tick().reason == 'ok'
    clock.t += 0.02
    assert core.tick().reason == 'stale_stamp'


@pytest.mark.parametrize('override', [False, True])
def test_a_command_stamped_too_far_ahead_never_drives_however_long_it_is_held(override):
    """0.6 s in the future on arrival (limit 0.5 s): neutral on every tick until it times out.

    Aged by the time since arrival alone it would look 0.5 s off after 0.1 s and drive.
    """
    core, link, clock = armed_core(command_timeout_s=0.5, override_timeout_s=0.5,
                                   max_command_age_s=0.5)
    if override:
        core.set_override(0.4, 0.4, stamp_age_s=-0.6)
    else:
        core.set_command(0.4, 0.4, stamp_age_s=-0.6)
    reasons = []
    for _ in range(20):                 # 0.4 s of 50 Hz ticks
        link.board_status(Mode.ARMED)
        d = core.tick()
        reasons.append(d.reason)
        assert d.is_neutral and (link.sent[-1].steering, link.sent[-1].throttle) == (0, 0)
        clock.t += 0.02
    expected = ('override_' if override else '') + 'future_stamp'
    assert set(reasons) == {expected}, reasons


def test_require_pty_refuses_a_device_and_accepts_the_virtual_arduino(tmp_path):
    """/dev/null, a plain file, an absent path and a link to /dev/null are refused; a pty is not.

    The refusal comes before any open, and a SerialLink refuses at start-up.
    """
    link = tmp_path / 'serial'
    os.symlink('/dev/null', link)
    plain = tmp_path / 'plain'
    plain.write_text('')
    for port in ('/dev/null', str(link), str(plain), str(tmp_path / 'absent')):
        assert not is_pty(port)
        with pytest.raises(PortRefusedError, match='not a pseudo-terminal'):
            check_port_allowed(LinkConfig(port=port, require_pty=True))
        check_port_allowed(LinkConfig(port=port))      # without require_pty: not judged
        with pytest.raises(PortRefusedError):
            SerialLink(LinkConfig(port=port, require_pty=True)).start()
    va = VirtualArduino(VirtualArduinoConfig(boot_delay_s=0.03)).start()
    try:
        assert is_pty(va.port) and os.path.realpath(va.port).startswith('/dev/pts/')
        check_port_allowed(LinkConfig(port=va.port, require_pty=True))
    finally:
        va.stop()
