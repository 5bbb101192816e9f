"""The simulator's virtual Arduino port never outlives the simulator (issue 20, item 4).

The port the sim announces is a symbolic link to its pty. Left behind when the sim ended, it led
to /dev/pts/N, which the next pty on the machine takes (the lowest free number): a bridge still
retrying that path opened another board. Now the sim removes the link when it ends (SIGINT,
SIGTERM, SIGHUP), and the link goes through the sim's own /proc entry, so even after SIGKILL it
leads nowhere.
"""
import os
import shutil
import signal
import time

import pytest
from ros_harness import NodeProcess

from monet_ros.vehicle.link import is_pty
from monet_ros.vehicle.virtual_arduino import VirtualArduino


def _wait(predicate, timeout=60.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.05)
    return bool(predicate())


def _take(path, limit=256):
    """Open ptys, lowest free number first, until ``path`` (/dev/pts/N) exists; return them."""
    taken = []
    while not os.path.exists(path) and len(taken) < limit:
        taken.append(os.openpty())
    return taken


def _close(ptys):
    for master, slave in ptys:
        os.close(master)
        os.close(slave)


@pytest.mark.slow
@pytest.mark.parametrize('signum', [signal.SIGHUP, signal.SIGTERM, signal.SIGKILL])
def test_the_sim_port_leads_nowhere_once_the_sim_is_gone(tmp_path, signum):
    """However the sim ends, its announced port cannot open whatever pty took /dev/pts/N."""
    port_file = tmp_path / 'port'
    params = {'bridge': True, 'port_file': str(port_file), 'publish_camera': False}
    with NodeProcess('sim', params=params) as sim:
        assert _wait(lambda: port_file.is_file() and port_file.read_text().strip()), sim.output
        port = port_file.read_text().strip()
        real = os.path.realpath(port)
        assert is_pty(port) and real.startswith('/dev/pts/'), (port, real)
        os.kill(sim.proc.pid, signum)
        assert sim.wait(timeout=60.0) is not None, sim.output
    taken = _take(real)
    try:
        assert os.path.exists(real), f'{real} was not taken again'
        assert not os.path.exists(port), f'{port} -> {os.path.realpath(port)} after {signum!r}'
        assert not is_pty(port)
        if signum != signal.SIGKILL:
            # An orderly end removes the link itself, and the port file with it.
            assert not os.path.lexists(port) and not port_file.exists(), sim.output
    finally:
        _close(taken)
        if signum == signal.SIGKILL:   # nothing could clean up after SIGKILL
            shutil.rmtree(os.path.dirname(port), ignore_errors=True)


def test_the_virtual_arduino_link_goes_through_its_process():
    """The link names this process's descriptor of the pty, and is gone after stop()."""
    va = VirtualArduino().start()
    try:
        target = os.readlink(va.port)
        assert target.startswith(f'/proc/{os.getpid()}/fd/'), target
        assert os.path.realpath(va.port) == va.pts_path and is_pty(va.port)
        va.unplug()
        assert not os.path.lexists(va.port)
        va.replug()
        assert os.path.realpath(va.port) == va.pts_path and is_pty(va.port)
    finally:
        va.stop()
    assert not os.path.lexists(va.port)
