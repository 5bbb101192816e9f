"""`monet-ros up sim` as a user runs it: no wiring step, decisions on the default pair, clean stop.

The bridge finds the virtual Arduino by itself (the latched /sim/serial_port) and arms it; the
shipped monet_ref.onnx and decoder.json (fitted on monet_ref.pt) publish decisions with the
default binding check on; Ctrl-C (SIGINT to `monet-ros up` alone, as a terminal sends it: the
nodes run in their own sessions) ends it with status 0 and no traceback, whether the nodes are
running or still starting. The sim world's map files, in a temporary folder while it runs, are
gone after it.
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

import pytest
from ros_harness import Probe
from std_msgs.msg import String

from monet_ros.nodes import qos


class Up:
    """`python -m monet_ros.cli up sim ...` with its output collected."""

    def __init__(self, *argv):
        self.proc = subprocess.Popen(
            [sys.executable, '-m', 'monet_ros.cli', 'up', 'sim', *argv],
            env=dict(os.environ, PYTHONUNBUFFERED='1'), stdout=subprocess.PIPE,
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

    def ctrl_c(self, timeout=60.0):
        """SIGINT `monet-ros up` (not the nodes); return its exit status."""
        self.proc.send_signal(signal.SIGINT)
        try:
            return self.proc.wait(timeout=timeout)
        finally:
            self._reader.join(timeout=5.0)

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
    assert '[FATAL]' not in text and 'ignored SIGTERM' not in text, text[-4000:]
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
