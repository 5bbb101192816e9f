"""Real-time scheduling of the control path: SCHED_FIFO on every thread of this process.

What ``chrt -a -f -p PRIORITY PID`` does, from inside the process: every thread that exists
(``/proc/self/task``: the executor, the DDS middleware's threads, the inference worker, the
serial link) gets SCHED_FIFO at ``priority``. A thread started later inherits its creator's
policy (POSIX threads default to PTHREAD_INHERIT_SCHED, and every thread that could create one
is on it by then). docs/performance.md "Real-time priority for the control path" has the
measurement that made the monet and serial_bridge nodes take it (``realtime_priority``).

Linux lets a process do this with CAP_SYS_NICE, or without it up to its RLIMIT_RTPRIO
(``ulimit -r``; ``rtprio`` in /etc/security/limits.conf). Where neither allows it, nothing is
changed and the result says why, so the node runs on as before with one warning. The kernel's
real-time throttling (``/proc/sys/kernel/sched_rt_runtime_us``, 0.95 s of every second by
default) still leaves the other tasks a share of each core if a thread here ever spins.
"""
from dataclasses import dataclass
import os
import resource

POLICY_NAME = 'SCHED_FIFO'
# The highest priority the parameter accepts: where interrupts run as threads (PREEMPT_RT,
# `threadirqs`) their handlers run at 50, and above them the control path could delay the
# drivers it reads from (the USB serial, the camera).
MAX_PRIORITY = 49
# What `monet-ros up robot` asks of monet and serial_bridge: above every normal task, far below
# the interrupt threads.
ROBOT_PRIORITY = 10


@dataclass(frozen=True)
class RealtimeResult:
    """What ``set_fifo`` did: the priority asked for, the threads it set, or why not."""

    priority: int
    threads: int = 0
    refused: str = ''     # empty when applied (or when nothing was asked for)

    @property
    def applied(self):
        """Whether the process's threads now run on SCHED_FIFO at ``priority``."""
        return self.priority > 0 and not self.refused

    def describe(self):
        """Return one line for the log and /diagnostics."""
        if self.priority == 0:
            return 'off (SCHED_OTHER)'
        if self.refused:
            return f'{POLICY_NAME} {self.priority} refused: {self.refused}'
        return f'{POLICY_NAME} {self.priority} on {self.threads} thread(s)'


def thread_ids(pid='self'):
    """Return the ids of process ``pid``'s threads (``/proc/PID/task``), sorted."""
    return sorted(int(name) for name in os.listdir(f'/proc/{pid}/task') if name.isdigit())


def _refusal(priority):
    """Return why ``priority`` is not allowed here, naming the ways to allow it."""
    soft, _ = resource.getrlimit(resource.RLIMIT_RTPRIO)
    limit = 'unlimited' if soft == resource.RLIM_INFINITY else str(soft)
    return (f'not permitted (RLIMIT_RTPRIO is {limit}, and no CAP_SYS_NICE): allow it with '
            f'`rtprio {priority}` for the user in /etc/security/limits.conf, `ulimit -r '
            f'{priority}`, or --cap-add SYS_NICE in a container')


def set_fifo(priority):
    """Put every thread of this process on SCHED_FIFO at ``priority``; return a RealtimeResult.

    ``priority`` 0 changes nothing. Out of 1..MAX_PRIORITY is a ValueError. Without the right
    (PermissionError on the first thread) nothing is changed and the result says why. A thread
    that ends between the listing and its turn is skipped.
    """
    if not isinstance(priority, int) or isinstance(priority, bool) or \
            not 0 <= priority <= MAX_PRIORITY:
        raise ValueError(f'realtime priority {priority!r}: expected 0 (off) to {MAX_PRIORITY}')
    if priority == 0:
        return RealtimeResult(0)
    param = os.sched_param(priority)
    done = 0
    for tid in thread_ids():
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, param)
        except ProcessLookupError:
            continue            # the thread ended meanwhile
        except PermissionError:
            if done:        # the right is per process; should it differ by thread, undo
                restore_other()
            return RealtimeResult(priority, refused=_refusal(priority))
        done += 1
    return RealtimeResult(priority, threads=done)


def restore_other():
    """Put every thread of this process back on SCHED_OTHER (lowering needs no right)."""
    param = os.sched_param(0)
    for tid in thread_ids():
        try:
            os.sched_setscheduler(tid, os.SCHED_OTHER, param)
        except ProcessLookupError:
            continue


def policies(pid='self'):
    """Return {thread id: (policy, priority)} of process ``pid``'s threads (default: this one)."""
    out = {}
    for tid in thread_ids(pid):
        try:
            out[tid] = (os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority)
        except ProcessLookupError:
            continue
    return out


_POLICY_NAMES = {os.SCHED_OTHER: 'SCHED_OTHER', os.SCHED_FIFO: 'SCHED_FIFO',
                 os.SCHED_RR: 'SCHED_RR', os.SCHED_BATCH: 'SCHED_BATCH',
                 os.SCHED_IDLE: 'SCHED_IDLE'}


def summary(pid='self'):
    """Return {'SCHED_FIFO 10': threads, ...} of process ``pid`` (empty when it is gone)."""
    out = {}
    try:
        found = policies(pid)
    except OSError:
        return out
    for policy, priority in found.values():
        policy &= ~getattr(os, 'SCHED_RESET_ON_FORK', 0x40000000)    # a flag, not a policy
        name = _POLICY_NAMES.get(policy, str(policy))
        key = f'{name} {priority}' if priority else name
        out[key] = out.get(key, 0) + 1
    return dict(sorted(out.items()))
