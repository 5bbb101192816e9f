"""One stack per ROS domain and namespace.

One stack per ROS domain and namespace: this host's lock of the domain (``take_domain``) and the
look on the domain for another stack's nodes or command publishers (``look_for_stack``).
"""
import fcntl
import json
import os
import pathlib
import re
import subprocess
import sys
import tempfile

from monet_ros import topics
from monet_ros.bringup.processes import spawn
from monet_ros.bringup.stack import ALL_NODES


class DomainBusy(ValueError):
    """Another stack runs on the ROS domain and namespace ``up`` would use (one-line message)."""


def _stack_where(env, namespace):
    return (f'ROS domain {env["ROS_DOMAIN_ID"]} already runs a stack in namespace '
            f'{namespace or "/"}')


_BUSY_HINT = ('stop it first, or start this one with another ROS_DOMAIN_ID=N (or --namespace '
              'NS)')


def _lock_path(env, namespace):
    domain = str(env['ROS_DOMAIN_ID']).strip()
    domain = str(int(domain)) if domain.isdigit() else re.sub(r'[^\w-]', '_', domain)
    where = '' if namespace is None else '-ns' + namespace.replace('/', '.')
    return pathlib.Path(tempfile.gettempdir()) / f'monet-ros-up-domain{domain}{where}.lock'


def take_domain(env, namespace=None):
    """Take this host's lock of (ROS domain, ``namespace``) for this process; return its fd.

    An flock(2) the kernel drops when the process ends, however it ends, so no stale lock
    outlives an ``up``. Held by another ``up``: DomainBusy naming its pid.
    """
    path = _lock_path(env, namespace)
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    except PermissionError:     # another user's lock file: read-only still locks
        fd = os.open(path, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = os.pread(fd, 32, 0).decode(errors='replace').strip()
        os.close(fd)
        who = f'monet-ros up, pid {holder}' if holder.isdigit() else f'monet-ros up ({path})'
        raise DomainBusy(f'{_stack_where(env, namespace)} ({who}): {_BUSY_HINT}') from None
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f'{os.getpid()}\n'.encode(), 0)
    except OSError:
        pass
    return fd


# How long `up` looks for another stack on its domain before it starts (the start-up delay it
# adds, with the check's own start, less the map export meanwhile: about 2 s in all). On loopback
# Fast DDS showed a running stack within 0.1 s in about half the tries, within 2 s in most and
# 2.7 s at worst (nodes started together announce together, every 3 s), so this catches most
# stacks started otherwise (ros2 launch, another host); another `up` on this host is refused at
# once by its lock (take_domain); the bridge refuses to arm beside a second publisher of its
# command topic (nodes/serial_bridge.py).
DOMAIN_CHECK_S = 2.0
# The topics of the stack that a second stack must not share.
STACK_TOPICS = (topics.COMMAND, topics.HYBRID_COMMAND)


def look_for_stack(env, namespace=None, wait_s=DOMAIN_CHECK_S):
    """Start looking for a stack on the domain of ``env`` (nodes/domain_check.py); return it.

    ``stack_found`` waits for the answer. In namespace ``namespace`` it looks for nodes of every
    name ``up`` can start (ALL_NODES) and for publishers of STACK_TOPICS.
    """
    cmd = [sys.executable, '-m', 'monet_ros.nodes.domain_check', '--namespace',
           namespace or '/', '--nodes', ','.join(ALL_NODES), '--topics', ','.join(STACK_TOPICS),
           '--wait', str(wait_s)]
    return spawn(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                 start_new_session=True)


def stack_found(check, env, namespace=None, timeout_s=60.0):
    """Wait for ``check`` (``look_for_stack``); raise DomainBusy if it saw a stack.

    A check that cannot run (rclpy fails to join the domain) is a warning, not a refusal: the
    nodes will say what is wrong with the domain.
    """
    try:
        out, err = check.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        check.kill()
        out, err = check.communicate()
        err = f'no answer in {timeout_s:g} s'
    if check.returncode == 3:
        try:
            found = json.loads(out.strip().splitlines()[-1])
        except (ValueError, IndexError):
            found = {}
        what = []
        if found.get('nodes'):
            what.append(f'nodes {", ".join(found["nodes"])}')
        if found.get('publishers'):
            what.append(f'publishers of {", ".join(found["publishers"])}')
        raise DomainBusy(f'{_stack_where(env, namespace)}: {"; ".join(what) or "seen"} '
                         f'(another monet-ros up or ros2 launch?): {_BUSY_HINT}')
    if check.returncode != 0:
        detail = ' '.join((err or '').split())[-300:] or f'status {check.returncode}'
        print(f'monet-ros up: warning: could not look for another stack on ROS domain '
              f'{env["ROS_DOMAIN_ID"]}: {detail}', file=sys.stderr, flush=True)
