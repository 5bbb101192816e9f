"""Where a process that will not stop is stuck: SIGUSR1 prints every thread's Python stack.

Each node process (nodes/runner.py ``spin_node``) registers ``enable`` first thing, and
``monet-ros up`` (bringup/processes.py) sends ``request`` to a node that has ignored SIGTERM
for its whole stop timeout, before it kills it: the stacks land in up's output under the node's
name, so a hang at shutdown says where it was (a callback, a thread join, the executor's C++
wait) instead of one line that the node was killed. faulthandler writes them from its own C
signal handler, so it works while the main thread is blocked outside Python.

``exit_if_stuck`` is the same for a node with no supervisor left to ask (``up`` SIGKILLed, its
nodes stopped by the parent-death SIGTERM): armed when the stop is requested, it prints the
stacks and ends the process (status 1) if the orderly stop is still not done after its grace.
"""
import faulthandler
import os
import signal
import sys

SIGNAL = signal.SIGUSR1


def enable(file=None):
    """Dump every thread's Python stack to ``file`` (stderr) when SIGNAL arrives."""
    faulthandler.register(SIGNAL, file=file or sys.stderr, all_threads=True, chain=False)


def request(pid):
    """Ask process ``pid`` for its stacks; return False if it is gone."""
    try:
        os.kill(pid, SIGNAL)
    except ProcessLookupError:
        return False
    return True


def exit_if_stuck(grace_s, file=None):
    """In ``grace_s`` s, print every thread's stack to ``file`` (stderr) and _exit(1).

    faulthandler's own watchdog thread does it, so a main thread deadlocked in C++ (an
    executor's wait, a DDS call) does not stop it. The process ending first disarms it.
    """
    faulthandler.dump_traceback_later(grace_s, repeat=False, file=file or sys.stderr,
                                      exit=True)
