"""A disk that stalls: the record node's dropped messages are logged (throttled) and counted.

The stall is the writer blocking: the node runs in a child process whose BagWriter.write waits
while a flag file exists, as a write to a stalled disk waits in the kernel. The drain thread
blocks in it, the queue fills to max_queue, and every further message is dropped: the node must
say so in a WARN with the count (not one line per message) and count it in /diagnostics.
"""
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import TwistStamped
import pytest
from ros_harness import diagnostic_value, NodeProcess, Probe

from monet_ros.bags.reader import open_bag
from monet_ros.nodes import conversions as conv
from monet_ros.nodes import qos

# Every test here starts nodes or processes, or takes seconds: not in make test-fast.
pytestmark = pytest.mark.slow

CMD = '/stall/command'
DIAG = '/diagnostics'

# A record node whose writes block while the file argv[1] exists (the stalled disk).
_STALLED_RECORD = '''
import os, sys, time
from monet_ros.bags import writer
flag = sys.argv.pop(1)
write = writer.BagWriter.write
def stalled_write(self, *args, **kwargs):
    while os.path.exists(flag):
        time.sleep(0.01)
    return write(self, *args, **kwargs)
writer.BagWriter.write = stalled_write
from monet_ros.nodes import record
record.main()
'''


def _diag_value(probe, key):
    value = diagnostic_value(probe, 'record', key)
    return None if value is None else int(value)


def test_drops_while_the_disk_stalls_are_warned_and_counted(tmp_path):
    """300 messages into a queue of 20 on a stalled disk: WARN with the count, counter set."""
    out = tmp_path / 'bag'
    flag = tmp_path / 'stalled'
    flag.touch()
    n, max_queue = 300, 20
    cmd = [sys.executable, '-c', _STALLED_RECORD, str(flag), '--ros-args',
           '-p', f'output:={out}', '-p', f'topics:={CMD}', '-p', f'max_queue:={max_queue}',
           '-p', 'queue_depth:=1000']
    with Probe('record_stall_probe') as probe:
        probe.subscribe(DiagnosticArray, DIAG, qos.DIAGNOSTICS)
        pub = probe.publisher(TwistStamped, CMD, qos.COMMAND)
        with NodeProcess('record', cmd=cmd) as node:
            assert probe.wait_for(lambda: pub.get_subscription_count() > 0, 30.0), node.output
            for k in range(n):
                stamp = probe.node.get_clock().now().nanoseconds
                pub.publish(conv.command_to_msg(0.001 * k, 0.5, stamp_ns=stamp))
                time.sleep(0.005)
            # At most max_queue wait (plus the one the drain thread holds): the rest drop.
            assert probe.wait_for(lambda: (_diag_value(probe, 'dropped') or 0)
                                  >= n - max_queue - 1 - 5, 30.0), \
                (_diag_value(probe, 'dropped'), node.output)
            assert probe.wait_for(lambda: 'dropped' in node.output, 20.0), node.output
            flag.unlink()                     # the disk comes back
            assert probe.wait_for(lambda: _diag_value(probe, 'queued') == 0
                                  and (_diag_value(probe, 'written') or 0) > 0, 30.0)
            received = _diag_value(probe, 'received')
            assert node.stop() == 0, node.output
    warnings = [ln for ln in node.output.splitlines()
                if ln.startswith('[WARN]') and 'dropped' in ln]
    # Throttled: a few lines for hundreds of drops, each with its count.
    assert 1 <= len(warnings) <= 5, node.output
    counts = [int(ln.split('dropped ')[1].split()[0]) for ln in warnings]
    with open_bag(out) as bag:
        written = bag.topics[CMD].count
    # Every message received was written or reported dropped (DDS may lose a few before that).
    assert written + sum(counts) == received, (written, counts, received, node.output)
    assert received >= n - 10
    assert 'max_queue' in warnings[0], warnings[0]
