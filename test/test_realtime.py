"""monet_ros/realtime.py: SCHED_FIFO on every thread of a process, or a clear refusal.

Each case runs in a child process, so the test process's own scheduling never changes. Where
the test runs without the right (not root, no rtprio limit), the applied case checks the
refusal instead: either way a real call of the kernel is checked against what it reports.
"""
import json
import os
import subprocess
import sys
import textwrap

import pytest
from ros_harness import fifo_permitted

from monet_ros import realtime

# The child: three threads (two started before the call, one after), then the policy of each.
CHILD = textwrap.dedent('''
    import json, os, resource, sys, threading
    from monet_ros import realtime
    if sys.argv[2] == 'drop':       # no rtprio limit, and no CAP_SYS_NICE once not root
        resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))
        if os.geteuid() == 0:
            os.setgid(65534)
            os.setuid(65534)        # nobody (after the imports: it cannot read the venv)
    stop = threading.Event()
    before = [threading.Thread(target=stop.wait) for _ in range(2)]
    for t in before:
        t.start()
    result = realtime.set_fifo(int(sys.argv[1]))
    # Read before the late thread starts: a joined thread may linger in /proc a moment.
    policies, summary = realtime.policies(), realtime.summary()
    seen = {}
    def look():
        seen['after'] = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
    late = threading.Thread(target=look)
    late.start()
    late.join()
    stop.set()
    print(json.dumps({'applied': result.applied, 'threads': result.threads,
                      'refused': result.refused, 'describe': result.describe(),
                      'policies': sorted(policies.values()), 'after': seen['after'],
                      'summary': summary}))
''')


def _child(priority, *, unprivileged=False):
    proc = subprocess.run([sys.executable, '-c', CHILD, str(priority),
                           'drop' if unprivileged else 'keep'], capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


def test_every_thread_and_every_later_one_goes_on_fifo():
    """All threads at the call are set, and a thread started afterwards inherits it."""
    out = _child(7)
    if not fifo_permitted(7):
        assert not out['applied'] and 'not permitted' in out['refused'], out
        assert all(policy == [os.SCHED_OTHER, 0] for policy in out['policies']), out
        return
    assert out['applied'] and out['refused'] == '', out
    assert out['threads'] == 3, out             # the main thread and the two started before
    assert out['policies'] == [[os.SCHED_FIFO, 7]] * 3, out
    assert out['after'] == [os.SCHED_FIFO, 7], out
    assert out['describe'] == 'SCHED_FIFO 7 on 3 thread(s)'
    assert out['summary'] == {'SCHED_FIFO 7': 3}, out


def test_without_the_right_nothing_changes_and_the_refusal_says_how_to_allow_it():
    """RLIMIT_RTPRIO 0 and no CAP_SYS_NICE: refused, every thread on the normal scheduler."""
    out = _child(10, unprivileged=True)
    assert not out['applied'] and out['threads'] == 0, out
    assert 'RLIMIT_RTPRIO is 0' in out['refused'] and 'rtprio 10' in out['refused'], out
    assert out['describe'].startswith('SCHED_FIFO 10 refused: not permitted'), out
    assert all(policy == [os.SCHED_OTHER, 0] for policy in out['policies']), out
    assert out['after'] == [os.SCHED_OTHER, 0], out
    assert out['summary'] == {'SCHED_OTHER': 3}, out


def test_zero_changes_nothing():
    """Priority 0 (the nodes' default) leaves the process as it is."""
    out = _child(0)
    assert not out['applied'] and out['refused'] == '' and out['describe'] == \
        'off (SCHED_OTHER)', out
    assert all(policy == [os.SCHED_OTHER, 0] for policy in out['policies']), out


@pytest.mark.parametrize('priority', [-1, realtime.MAX_PRIORITY + 1, 99, 1.5, True, '10'])
def test_out_of_range_is_refused_before_any_change(priority):
    """A priority outside 0..MAX_PRIORITY (or not an int) is a ValueError naming the range."""
    with pytest.raises(ValueError, match=f'expected 0 \\(off\\) to {realtime.MAX_PRIORITY}'):
        realtime.set_fifo(priority)


def test_summary_of_a_process_that_is_gone_is_empty():
    """The bench reads each node's threads from outside; a node that ended gives {}."""
    proc = subprocess.run([sys.executable, '-c', 'import os; print(os.getpid())'],
                          capture_output=True, text=True, timeout=60)
    assert realtime.summary(int(proc.stdout)) == {}
