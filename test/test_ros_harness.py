"""The node test harness itself: processes are always stopped, probes see real DDS traffic."""
import sys

import pytest
from ros_harness import NodeProcess, Probe
from std_msgs.msg import String

from monet_ros.nodes import qos


def test_probe_round_trip_over_dds():
    """A message published by one probe reaches another over loopback DDS."""
    with Probe('a') as a, Probe('b') as b:
        b.subscribe(String, '/harness/echo', qos.COMMAND)
        pub = a.publisher(String, '/harness/echo', qos.COMMAND)
        ok = b.wait_for(lambda: (pub.publish(String(data='hi')) or True)
                        and bool(b.messages('/harness/echo')), timeout=10.0)
        assert ok and b.messages('/harness/echo')[0].data == 'hi'


def test_node_process_is_stopped_on_failure():
    """A process started in a with-block is ended even when the block raises."""
    proc = NodeProcess('sleeper', cmd=[sys.executable, '-c', 'import time; time.sleep(60)'])
    with pytest.raises(RuntimeError):
        with proc:
            assert proc.alive()
            raise RuntimeError('boom')
    assert not proc.alive()
