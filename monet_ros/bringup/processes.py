"""Processes of the stack: environment, spawning, stop signals, the supervisor.

Processes of the stack: the ROS environment (loopback DDS), ``spawn`` (each child dies with
its parent, PR_SET_PDEATHSIG), the reaper of a temporary folder, stop signals, and the
``Supervisor`` that starts the nodes, relays their output and stops them together.
"""
import contextlib
import ctypes
import os
import random
import signal
import subprocess
import sys
import threading
import time

from monet_ros import stackdump
from monet_ros.bringup.stack import BRIDGE_NODE


def ros_environment(env=None):
    """Return the nodes' environment: loopback discovery and a domain id (kept if already set)."""
    env = dict(os.environ if env is None else env)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    env.setdefault('ROS_DOMAIN_ID', str(random.SystemRandom().randint(10, 99)))
    env.setdefault('PYTHONUNBUFFERED', '1')
    return env


# prctl(2) option: the signal the calling process gets when its parent ends (Linux).
_PR_SET_PDEATHSIG = 1
_PRCTL = []


def _prctl():
    """Return libc's prctl as a ctypes function (loaded once, in the parent), or None."""
    if not _PRCTL:
        prctl = None
        if sys.platform.startswith('linux'):
            try:
                prctl = ctypes.CDLL(None, use_errno=True).prctl
                prctl.argtypes = [ctypes.c_int] + [ctypes.c_ulong] * 4
                prctl.restype = ctypes.c_int
            except (OSError, AttributeError):
                prctl = None
        _PRCTL.append(prctl)
    return _PRCTL[0]


def _parent_death_signal(signum=signal.SIGTERM):
    """Return a preexec_fn giving the child ``signum`` when this process ends (None: no prctl).

    The kernel sends it however the parent ends (SIGKILL and crashes too), and it survives the
    exec. A parent gone before the child asked for it (the fork raced its death) leaves the
    child with another parent pid: the child ends at once instead of running unsupervised.
    """
    prctl = _prctl()
    if prctl is None:
        return None
    parent, signum = os.getpid(), int(signum)

    def arm():
        # Between fork and exec: no imports and no locks, only these calls.
        prctl(_PR_SET_PDEATHSIG, signum, 0, 0, 0)
        if os.getppid() != parent:
            os._exit(1)
    return arm


_FORKER = []
_FORKER_LOCK = threading.Lock()


def spawn(cmd, **kwargs):
    """Start ``subprocess.Popen(cmd, **kwargs)``; the child gets SIGTERM when this process ends.

    The parent-death signal fires when the *thread* that forked the child ends, so a call from
    a thread other than the main one forks from one long-lived thread of this module: a node
    launched from a passing thread is not stopped when that thread ends.
    """
    kwargs['preexec_fn'] = _parent_death_signal()
    if threading.current_thread() is threading.main_thread():
        return subprocess.Popen(cmd, **kwargs)
    with _FORKER_LOCK:
        if not _FORKER:
            from concurrent.futures import ThreadPoolExecutor
            _FORKER.append(ThreadPoolExecutor(max_workers=1,
                                              thread_name_prefix='monet-ros-up-spawn'))
    return _FORKER[0].submit(subprocess.Popen, cmd, **kwargs).result()


# Removes a folder once the process that started it has ended, however it ended: it reads a
# pipe that only that process writes to, which the kernel closes when it dies (SIGKILL too).
_REAPER = ('import shutil, signal, sys\n'
           'signal.signal(signal.SIGINT, signal.SIG_IGN)\n'
           'if not sys.stdin.buffer.read().startswith(b"keep"):\n'
           '    shutil.rmtree(sys.argv[1], ignore_errors=True)\n')


def folder_reaper(path):
    """Start the process that removes folder ``path`` when this process ends; return it.

    ``release_reaper`` ends it now (keeping the folder if asked).
    """
    return subprocess.Popen([sys.executable, '-c', _REAPER, str(path)], stdin=subprocess.PIPE,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)


def release_reaper(reaper, *, keep=False):
    """Let ``reaper`` (``folder_reaper``) remove its folder now, or end it keeping the folder."""
    try:
        if keep:
            reaper.stdin.write(b'keep')
        reaper.stdin.close()
        reaper.wait(timeout=10.0)
    except (OSError, subprocess.TimeoutExpired):
        pass


class StopSignal(KeyboardInterrupt):
    """Ctrl-C, SIGTERM or SIGHUP to ``up`` (the message: 'Ctrl-C' or the signal's name)."""


# What stops `up` as Ctrl-C does: SIGTERM (timeout, systemd, docker stop) and SIGHUP (the terminal
# or SSH session closed).
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
# The stop requests of the signals, in order: Python runs a signal handler at the next bytecode
# of the main thread, which may be a fork hook (os.register_at_fork, as logging's) that reports
# the handler's exception and drops it; the supervisor's loops look here too (stop_requested).
_REQUESTS = []


def _request_stop(signum, frame):
    reason = 'Ctrl-C' if signum == signal.SIGINT else signal.Signals(signum).name
    _REQUESTS.append(reason)
    raise StopSignal(reason)


def stop_requested():
    """Return the reason of the first stop request by a signal (``stop_on_signals``), or None."""
    return _REQUESTS[0] if _REQUESTS else None


def stop_reason(exc):
    """'Ctrl-C', or the signal's name for a StopSignal, for the stop message."""
    return str(exc) if isinstance(exc, StopSignal) and str(exc) else 'Ctrl-C'


@contextlib.contextmanager
def stop_on_signals():
    """Within, Ctrl-C, SIGTERM and SIGHUP raise StopSignal (a KeyboardInterrupt).

    A signal the caller ignores stays ignored (``nohup`` ignores SIGHUP, a background job
    SIGINT). Only in the main thread, where Python runs signal handlers.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    defaults = (signal.SIG_DFL, signal.default_int_handler)
    previous = {}
    for signum in STOP_SIGNALS:
        if signal.getsignal(signum) in defaults:
            previous[signum] = signal.signal(signum, _request_stop)
    del _REQUESTS[:]
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
        del _REQUESTS[:]


class Supervisor:
    """Start node processes, relay their output, and stop them all when one ends or on Ctrl-C."""

    def __init__(self, specs, *, env=None, out=None, stop_timeout_s=10.0, tail_lines=15,
                 finish_grace_s=1.0):
        self.specs = list(specs)
        # After a finite node's clean end, the others get this long to pass on what it sent
        # last (the last frame's command and decision) before they are stopped.
        self.finish_grace_s = finish_grace_s
        self.env = ros_environment(env)
        self.out = out or sys.stdout
        self.stop_timeout_s = stop_timeout_s
        self.tail_lines = tail_lines
        self.procs = {}
        self._tails = {s.name: [] for s in self.specs}
        self._threads = []
        self._lock = threading.Lock()
        self.ended = None  # (name, returncode) of the first process that ended by itself
        self.interrupted = False   # stopped by Ctrl-C, SIGTERM or SIGHUP

    def _say(self, text):
        with self._lock:
            try:
                print(text, file=self.out, flush=True)
            except (OSError, ValueError):
                # The terminal is gone (SIGHUP): the nodes' output must still be drained and
                # the stop go on, with nobody to read it.
                pass

    def _relay(self, name, stream):
        width = max(13, *(len(s.name) for s in self.specs))  # serial_bridge at least
        for line in stream:
            line = line.rstrip('\n')
            tail = self._tails[name]
            tail.append(line)
            del tail[:-self.tail_lines]
            self._say(f'[{name:<{width}}] {line}')

    def start(self):
        """Start every node in order; raise if one cannot even be spawned."""
        self._say(f'monet-ros up: ROS_DOMAIN_ID={self.env["ROS_DOMAIN_ID"]} '
                  f'ROS_AUTOMATIC_DISCOVERY_RANGE={self.env["ROS_AUTOMATIC_DISCOVERY_RANGE"]}')
        for spec in list(self.specs):
            self.launch(spec)
            if stop_requested():    # a signal whose exception a fork hook dropped
                raise StopSignal(stop_requested())

    def launch(self, spec):
        """Start one node (also one added after start(), e.g. once a port file exists)."""
        if spec not in self.specs:
            self.specs.append(spec)
            self._tails[spec.name] = []
        # Own process group, so a Ctrl-C in the terminal reaches the supervisor only and the
        # supervisor decides the stop order; SIGTERM from the kernel if the supervisor dies.
        proc = spawn(spec.cmd, env=self.env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                     text=True, start_new_session=True)
        self.procs[spec.name] = proc
        t = threading.Thread(target=self._relay, args=(spec.name, proc.stdout), daemon=True)
        t.start()
        self._threads.append(t)
        self._say(f'monet-ros up: started {spec.name} (pid {proc.pid})')
        return proc

    def run(self, timeout_s=None):
        """``start`` then ``wait``; return the exit status.

        Ctrl-C (or SIGTERM, SIGHUP: StopSignal) while the nodes start stops those started so
        far, with status 0.
        """
        try:
            self.start()
        except KeyboardInterrupt as exc:
            self.interrupted = True
            self._say(f'monet-ros up: {stop_reason(exc)}, stopping all nodes')
            self.stop()
            return 0
        return self.wait(timeout_s=timeout_s)

    def wait(self, timeout_s=None, poll_s=0.2):
        """Block until a node ends, Ctrl-C, or ``timeout_s``; stop all; return an exit status.

        0: stopped by Ctrl-C (or SIGTERM, SIGHUP: StopSignal)/timeout, or a finite node (replay)
        finished cleanly; 1: a node died (the message names it and says why).
        """
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        status = 0
        try:
            while True:
                for spec in self.specs:
                    proc = self.procs.get(spec.name)
                    rc = None if proc is None else proc.poll()
                    if rc is not None:
                        self.ended = (spec.name, rc)
                        status = self._report_end(spec, rc)
                        return status
                if deadline is not None and time.monotonic() > deadline:
                    self._say('monet-ros up: time limit reached, stopping')
                    return 0
                if stop_requested():
                    raise StopSignal(stop_requested())
                time.sleep(poll_s)
        except KeyboardInterrupt as exc:
            self.interrupted = True
            self._say(f'monet-ros up: {stop_reason(exc)}, stopping all nodes')
            return 0
        finally:
            self.stop()

    def _report_end(self, spec, rc):
        if rc == 0 and spec.finite:
            time.sleep(self.finish_grace_s)
            self._say(f'monet-ros up: {spec.name} finished, stopping the other nodes')
            return 0
        if rc < 0:
            why = f'was killed by signal {signal.Signals(-rc).name}'
        else:
            why = f'exited with status {rc}'
        # Let the relay thread catch the last lines before quoting them.
        time.sleep(0.2)
        tail = '\n'.join('    ' + line for line in self._tails[spec.name][-5:])
        self._say(f'monet-ros up: node {spec.name} {why}; stopping the others. '
                  f'Its last output:\n{tail}')
        return 1

    def stop(self):
        """SIGTERM every running node (reverse start order), then SIGKILL what does not exit.

        The serial bridge goes first, and the others once it has ended: its DISARM must reach
        the board while the board still runs (in up sim the sim node hosts it). SIGTERM, not
        SIGINT: a node still importing its modules then ends quietly (Python's default), where
        SIGINT would print a KeyboardInterrupt traceback; a running node (nodes/runner.py)
        takes it as Ctrl-C and stops its threads before its context. A second Ctrl-C (or
        SIGTERM, SIGHUP) while stopping kills what is left.
        """
        order = list(reversed(self.specs))
        hurry = False
        for group in ([s for s in order if s.name == BRIDGE_NODE],
                      [s for s in order if s.name != BRIDGE_NODE]):
            hurry = self._stop_group(group, hurry)
        for t in self._threads:
            t.join(timeout=2.0)

    def _stop_group(self, specs, hurry):
        """Stop the nodes of ``specs`` together; return whether a second Ctrl-C came."""
        running = set()
        for spec in specs:
            proc = self.procs.get(spec.name)
            if proc is not None and proc.poll() is None:
                running.add(spec.name)
                try:
                    os.killpg(proc.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + self.stop_timeout_s
        for spec in specs:
            proc = self.procs.get(spec.name)
            if proc is None:
                continue
            try:
                rc = proc.wait(timeout=0.1 if hurry else max(0.1, deadline - time.monotonic()))
                if rc > 0 and spec.name in running:
                    # A node's orderly stop ends with 0; 1 from its own stop watchdog
                    # (nodes/runner.STOP_GRACE_S: its threads' stacks are printed above).
                    self._say(f'monet-ros up: {spec.name} ended with status {rc} while '
                              'stopping')
            except subprocess.TimeoutExpired:
                if not hurry:
                    self._say(f'monet-ros up: {spec.name} ignored SIGTERM for '
                              f'{self.stop_timeout_s:g} s; where its threads are:')
                    self._dump_stacks(proc)
                    self._say(f'monet-ros up: killing {spec.name}')
                self._kill(proc)
            except KeyboardInterrupt as exc:
                self._say(f'monet-ros up: {stop_reason(exc)} again, killing the nodes left')
                hurry = True
                self._kill(proc)
        return hurry

    @staticmethod
    def _dump_stacks(proc, wait_s=1.0):
        """Have a stuck node print its threads' stacks (stackdump), then wait for the lines."""
        if stackdump.request(proc.pid):
            try:
                proc.wait(timeout=wait_s)
            except subprocess.TimeoutExpired:
                pass

    @staticmethod
    def _kill(proc):
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.wait(timeout=5.0)
