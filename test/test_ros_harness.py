"""The node test harness itself: processes are always stopped, probes see real DDS traffic,
the /diagnostics readers read what the nodes publish, and each xdist worker has its own domain."""
import os
import sys

import conftest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
import pytest
from ros_harness import diagnostic, diagnostic_count, diagnostic_value, diagnostics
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


@pytest.mark.slow
def test_node_process_is_stopped_on_failure():
    """A process started in a with-block is ended even when the block raises."""
    proc = NodeProcess('sleeper', cmd=[sys.executable, '-c', 'import time; time.sleep(60)'])
    with pytest.raises(RuntimeError):
        with proc:
            assert proc.alive()
            raise RuntimeError('boom')
    assert not proc.alive()


def test_each_worker_of_a_run_has_a_domain_of_its_own():
    """Worker i of n: the run's base for worker 0, then steps of 100 // n inside 1..100; the
    workers of a run never share a domain, nor do two runs whose bases are 1 apart."""
    for count in range(1, 9):
        for base in range(1, 101):
            domains = [conftest.domain_for_worker(base, i, count) for i in range(count)]
            assert domains[0] == base and len(set(domains)) == count
            assert all(1 <= d <= 100 for d in domains)
            other = {conftest.domain_for_worker(base % 100 + 1, i, count) for i in range(count)}
            assert not other & set(domains), (base, count)
    worker = os.environ.get('PYTEST_XDIST_WORKER')
    if worker is not None:      # this very process: its domain is its worker's
        assert os.environ['ROS_DOMAIN_ID'] == str(conftest.domain_for_worker(
            os.environ['MONET_TEST_DOMAIN_BASE'], int(worker[2:]),
            int(os.environ['PYTEST_XDIST_WORKER_COUNT'])))


class _Received:
    """What a probe would have collected on /diagnostics."""

    def __init__(self, *statuses):
        self.msgs = [DiagnosticArray(status=[s]) for s in statuses]

    def messages(self, topic):
        assert topic == '/diagnostics'
        return list(self.msgs)


def _status(name, level, message, **values):
    return DiagnosticStatus(name=name, level=level, message=message, hardware_id=f'/{name}',
                            values=[KeyValue(key=k, value=v) for k, v in values.items()])


def test_the_diagnostics_readers():
    """The newest status of the node, its values, a key from the newest status that has it."""
    probe = _Received(_status('pose', DiagnosticStatus.OK, 'ok', scans='1', mode='a'),
                      _status('sim', DiagnosticStatus.WARN, 'slow', scans='9'),
                      _status('pose', DiagnosticStatus.ERROR, 'lost', scans='3'))
    newest = diagnostic(probe, 'pose')
    assert (newest.level, newest.message, newest.values) == (2, 'lost', {'scans': '3'})
    assert newest.msg.level == DiagnosticStatus.ERROR and newest.hardware_id == '/pose'
    assert [s.values['scans'] for s in diagnostics(probe, 'pose')] == ['1', '3']
    assert diagnostic_value(probe, 'pose', 'mode') == 'a'
    assert diagnostic_value(probe, 'pose', 'absent', -1) == -1
    assert diagnostic_count(probe, 'sim', 'scans') == 9 and diagnostic_count(probe, 'x', 'y') == 0
    assert diagnostic(probe, 'camera') is None and diagnostics(probe, 'camera') == []
