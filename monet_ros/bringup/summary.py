"""The end-of-run summary of the nodes' /diagnostics.

The end-of-run summary: a listener of the nodes' /diagnostics beside them
(nodes/stack_summary.py), one line per node when ``up`` ends, and the exit status of a run that
made no decision (``finish_run``).
"""
import json
import signal
import subprocess
import sys

from monet_ros.bringup.processes import spawn


# `up`'s exit status when a replay made no decision, or a node reported ERROR all its life.
NO_DECISION_STATUS = 3
# What a node's /diagnostics counters are in the summary: (messages in, messages out, refusals
# by reason). The input watches' counters (nodes/input_watch.py: <input>_in and
# <input>_refused_<reason>) are read by their names, and replace the node's own refusals.
SUMMARY_COUNTERS = {
    'replay': ((), ('messages',), ('dropped_transforms',)),
    'camera': ((), ('frames',), ()),
    'sim': (('commands',), ('frames', 'scans'),
            ('stale_commands', 'future_commands', 'invalid_commands', 'dropped_frames')),
    'pose': (('odometry', 'motion_commands', 'initial_poses'), ('poses',),
             ('stale_scans', 'dropped_scans', 'bad_scans', 'empty_scans', 'scans_without_pose',
              'scans_waiting_for_tf', 'tilted_scans', 'bad_transforms', 'bad_odometry',
              'bad_commands', 'odom_gaps', 'odom_resets')),
    'topology_map': (('goals',), ('maps',), ('rejected_goals', 'bad_poses', 'stale_poses')),
    'monet': (('frames_in', 'maps_in'), ('commands',),
              ('rejected_frames', 'stale_frames', 'no_map', 'rejected_maps', 'invalid_commands',
               'inference_errors')),
    'interpreter': ((), ('decisions',), ('rejected', 'unbound_latents', 'refused_latents')),
    'serial_bridge': (('commands_in', 'overrides_in'), ('action_command', 'rc_published'),
                      ('invalid_commands', 'invalid_overrides')),
    'controller': (('scans', 'routes'), ('commands',), ('bad_poses', 'bad_routes',
                                                        'stale_odometry')),
    'arbiter': (('decisions', 'scans'), ('published',), ('invalid_commands',)),
    'foxglove_server': (('messages_in',), ('messages_out',), ('rejected', 'refused_origins')),
    'flight_recorder': (('received',), ('snapshots',), ('dropped', 'failed')),
}
_LEVELS = {0: 'OK', 1: 'WARN', 2: 'ERROR', 3: 'STALE'}


def start_summary(env, namespace, names):
    """Start the /diagnostics listener of the run's nodes (nodes/stack_summary.py); return it."""
    cmd = [sys.executable, '-m', 'monet_ros.nodes.stack_summary', '--namespace',
           namespace or '/', '--nodes', ','.join(names)]
    return spawn(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                 start_new_session=True)


def stop_summary(listener, timeout_s=15.0):
    """Stop ``listener`` (``start_summary``): ({node: its statuses}, None), or (None, why)."""
    try:
        if listener.poll() is None:
            listener.send_signal(signal.SIGTERM)
        out, err = listener.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        listener.kill()
        listener.communicate()
        return None, f'the /diagnostics listener gave no answer in {timeout_s:g} s'
    lines = (out or '').strip().splitlines()
    try:
        return json.loads(lines[-1]), None
    except (ValueError, IndexError):
        detail = ' '.join((err or '').split())[-300:] or f'status {listener.returncode}'
        return None, f'the /diagnostics listener failed: {detail}'


def _count(values, key):
    try:
        return int(values.get(key, 0))
    except (TypeError, ValueError):
        return 0


def _counts(values, keys):
    return [f'{key} {_count(values, key)}' for key in keys if key in values]


def _summary_parts(name, status):
    """Return [(what, ['counter N', ...])] of a node's record: in, out and refused counters."""
    values = status.get('values') or {}
    ins, outs, refusals = SUMMARY_COUNTERS.get(name, ((), (), ()))
    # An input watch counts <input>_in for each input it watches (<input>_state): those are the
    # node's inputs, and its own input counters the same messages again.
    watched = sorted(key[:-len('_state')] for key in values if key.endswith('_state'))
    if watched:
        ins = [f'{w}_in' for w in watched]
    else:
        ins = list(ins) + sorted(k for k in values if k.endswith('_in') and k not in ins)
    refused = [f'{key.replace("_refused_", " ")} {_count(values, key)}' for key in sorted(values)
               if '_refused_' in key and _count(values, key)]
    if not any('_refused_' in key for key in values):
        refused = [text for text in _counts(values, refusals) if not text.endswith(' 0')]
    # The replay's "refusals" are what it did not pass on (drop_transforms).
    return [(what, texts) for what, texts in (
        ('in', _counts(values, dict.fromkeys(ins))), ('out', _counts(values, outs)),
        ('left out' if name == 'replay' else 'refused', refused)) if texts]


def _message(status, limit=200):
    message = ' '.join(str(status.get('message', '')).split())
    return message[:limit] + '...' if len(message) > limit else message


def node_summary(name, status):
    """One summary line of node ``name`` from its ``stack_summary`` record (None: unheard).

    ``monet: OK; in camera_in 45, topology_map_in 120; out commands 44; refused camera no_map
    1``, then the level's message where it is not OK ('ERROR all along' when no status of the
    node was below ERROR).
    """
    if not status or not status.get('statuses'):
        return f'{name}: no /diagnostics heard'
    level = _LEVELS.get(status.get('level'), str(status.get('level')))
    line = '; '.join([f'{name}: {level}'] + [f'{what} {", ".join(texts)}'
                                             for what, texts in _summary_parts(name, status)])
    if level != 'OK':
        line += (f'; {"ERROR all along" if not status.get("ever_below_error") else level}: '
                 + _message(status))
    return line


def summary_failures(mode, names, statuses):
    """Why the run failed silently, one line each ([] when it did not).

    In replay, the monet node made no command (no decision: its frames were refused, or none
    came). In any mode, a node that reported ERROR in every status it sent.
    """
    out = []
    if mode == 'replay' and 'monet' in names:
        monet = statuses.get('monet') or {}
        if not monet.get('statuses'):
            out.append('the replay made no decision: no /diagnostics heard from monet')
        elif not _count(monet.get('values') or {}, 'commands'):
            parts = dict(_summary_parts('monet', monet))
            why = (f'refused {", ".join(parts["refused"])}' if 'refused' in parts
                   else f'in {", ".join(parts.get("in", ())) or "nothing"}')
            out.append(f'the replay made no decision: monet published no command ({why})')
    for name in names:
        status = statuses.get(name) or {}
        if status.get('statuses') and not status.get('ever_below_error'):
            out.append(f'{name} reported ERROR all along: {_message(status)}')
    return out


def finish_run(mode, names, status, listener, supervisor, out=None):
    """Print the summary of the run from ``listener``; return ``up``'s exit status.

    A replay that ended by itself (or at --duration) with no decision, or with a node in ERROR
    all along, is NO_DECISION_STATUS; a stop by Ctrl-C (or SIGTERM, SIGHUP) keeps its status,
    as does a node that died (1).
    """
    out = out or sys.stdout
    statuses, why = stop_summary(listener)
    if statuses is None:
        print(f'monet-ros up: warning: no summary: {why}', file=sys.stderr, flush=True)
        return status
    print("monet-ros up: summary (each node's last /diagnostics):", file=out)
    for name in names:
        print(f'    {node_summary(name, statuses.get(name))}', file=out)
    failures = summary_failures(mode, names, statuses)
    for line in failures:
        print(f'monet-ros up: {line}', file=out)
    out.flush()
    if failures and mode == 'replay' and status == 0 and not supervisor.interrupted:
        print(f'monet-ros up: exit status {NO_DECISION_STATUS}', file=out, flush=True)
        return NO_DECISION_STATUS
    return status
