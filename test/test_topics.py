"""One home for the stack's topic names and QoS kinds (monet_ros/topics.py, project issue 23).

No module of monet_ros types a stack topic's name: each takes it from monet_ros/topics.py (an
ast check of every string constant; docstrings and comments are free to name topics). collect
and build-dataset share one topic config: the topics collect records are those build-dataset
reads, with the same defaults. And the helpers nodes share sit below the nodes: no node imports
another (the stamp helpers are nodes/stamps.py, the message-class lookup nodes/conversions.py).
"""
import ast
import dataclasses
import pathlib

import pytest
# The import scanner of the layering tests (function-local and relative imports included).
from test_dependencies import imports_in, module_of

from monet_ros import configio, topics
from monet_ros.bags.writer import QOS_PROFILES
from monet_ros.bringup import stack
from monet_ros.nodes import foxglove_server, qos
from monet_ros.sim import collect
from monet_ros.training import build_dataset, cli_build_dataset

ROOT = pathlib.Path(__file__).resolve().parents[1]
PKG = ROOT / 'monet_ros'
# String constants that must stay as they are: (file under monet_ros/, value) -> why. None today.
ALLOWED = {}
# Calls whose positional argument at this index is a topic name.
TOPIC_ARGUMENT = {'create_publisher': 1, 'create_subscription': 1, 'subscribe': 2}


def stack_names():
    """Every name topics.py gives: the stack's topics and rcl's own."""
    return set(topics.TOPICS) | set(topics.RCL_TOPICS)


def _docstrings(tree):
    return {id(node.body[0].value) for node in ast.walk(tree)
            if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef))
            and node.body and isinstance(node.body[0], ast.Expr)
            and isinstance(node.body[0].value, ast.Constant)}


def _values(expr):
    """The constants ``expr`` gives as a value: itself, a flat tuple's, a field's default."""
    if isinstance(expr, ast.Constant):
        return [expr]
    if isinstance(expr, (ast.Tuple, ast.List, ast.Set)):
        return [e for e in expr.elts if isinstance(e, ast.Constant)]
    if isinstance(expr, ast.Call) and getattr(expr.func, 'id', None) == 'field':
        return [c for k in expr.keywords if k.arg == 'default' for c in _values(k.value)]
    return []


def _target_names(node):
    targets = node.targets if isinstance(node, ast.Assign) else [node.target]
    return [n.id for t in targets for n in ast.walk(t) if isinstance(n, ast.Name)]


def _in_topic_context(tree):
    """ids of the constants that stand where a topic name goes.

    Assigned to a name with 'topic' in it (``SCAN_TOPIC = ...``, ``pose_topic: str = ...``), the
    topic argument of create_publisher / create_subscription / InputWatch.subscribe, or a
    keyword argument with 'topic' in its name.
    """
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Assign, ast.AnnAssign)) and node.value is not None:
            if any('topic' in name.lower() for name in _target_names(node)):
                found.update(id(c) for c in _values(node.value))
        elif isinstance(node, ast.Call):
            name = getattr(node.func, 'attr', None) or getattr(node.func, 'id', None)
            index = TOPIC_ARGUMENT.get(name)
            if index is not None and len(node.args) > index:
                found.update(id(c) for c in _values(node.args[index]))
            found.update(id(c) for k in node.keywords if k.arg and 'topic' in k.arg.lower()
                         for c in _values(k.value))
    return found


def topic_literals(source, names=None):
    """Return [(line, value)]: the string constants of ``source`` that type a stack topic.

    A name with a '/' in it ('monet/command'), and every absolute form ('/scan'), counts
    wherever it stands; a one-word name ('scan', 'topology_map', 'initialpose') is also an
    input, node or key name, so it counts only where a topic name goes (_in_topic_context).
    """
    names = stack_names() if names is None else set(names)
    anywhere = {n for n in names if '/' in n.strip('/')} | {topics.absolute(n) for n in names}
    one_word = {n for n in names if '/' not in n}
    tree = ast.parse(source)
    skip = _docstrings(tree)
    context = _in_topic_context(tree)
    return sorted((c.lineno, c.value) for c in ast.walk(tree)
                  if isinstance(c, ast.Constant) and isinstance(c.value, str)
                  and id(c) not in skip
                  and (c.value in anywhere or (c.value in one_word and id(c) in context)))


def test_detector_finds_typed_topic_names():
    """The check catches the forms a typed name takes and leaves prose and other names alone."""
    source = '\n'.join([
        '"""The node publishes monet/command and /scan."""',
        "SCAN_TOPIC = 'scan'",                                            # 2
        "RECORD = ('/camera/image_raw', '/monet/command')",               # 3
        "node.create_subscription(Scan, 'scan', cb, qos.SENSOR)",         # 4
        "inputs.subscribe('scan', Scan, SCAN_TOPIC, cb, qos.SENSOR)",     # 5: an input's name
        'class P:',
        "    '''Doc: camera/image_raw.'''",
        "    pose_topic: str = field(default='localization/pose', metadata=param('x'))",  # 8
        "    odom_topic: str = field(default='', metadata=param('scan'))",
        "names = {'topology_map': 1}",                                    # 10: a key
        "remap = 'monet/command:=hybrid/command'",                        # 11: not equal
        "make(topic='initialpose')",                                      # 12
        "x = {'source': '/hybrid/source'}",                               # 13
    ])
    assert topic_literals(source) == [
        (2, 'scan'), (3, '/camera/image_raw'), (3, '/monet/command'), (4, 'scan'),
        (8, 'localization/pose'), (12, 'initialpose'), (13, '/hybrid/source')]


@pytest.mark.slow
def test_no_stack_topic_is_typed_outside_topics_py():
    """Every stack topic name in monet_ros/ comes from topics.py (docstrings, comments aside)."""
    found = {}
    for path in sorted(PKG.rglob('*.py')):
        rel = path.relative_to(PKG).as_posix()
        if rel == 'topics.py':
            continue
        for line, value in topic_literals(path.read_text()):
            if (rel, value) not in ALLOWED:
                found.setdefault(rel, []).append(f'{line}: {value!r}')
    assert not found, ('topic names typed outside monet_ros/topics.py (use topics.X, '
                       f'topics.absolute(topics.X) for a bag): {found}')


def test_allow_list_is_current_and_explained():
    """Each ALLOWED entry still matches a literal of its file and says why it stays."""
    for (rel, value), reason in ALLOWED.items():
        assert reason.strip(), (rel, value)
        values = [v for _, v in topic_literals((PKG / rel).read_text())]
        assert value in values, f'stale ALLOWED entry: {rel} no longer types {value!r}'


def test_topics_are_named_once_each():
    """Each constant of topics.py is one distinct name, in TOPICS (with a QoS kind) or rcl's."""
    constants = {k: v for k, v in vars(topics).items() if k.isupper() and isinstance(v, str)}
    assert len(set(constants.values())) == len(constants), 'two constants name one topic'
    assert set(constants.values()) == stack_names()
    assert len(topics.TOPICS) == len(topics.QOS) and not set(topics.TOPICS) & set(
        topics.RCL_TOPICS)


def test_relative_names_but_the_global_ones():
    """Names are relative to the node's namespace; ROS's global ones are absolute."""
    for name in stack_names():
        assert name.startswith('/') == (name in topics.GLOBAL_TOPICS), name
        assert name == name.strip() and not name.endswith('/') and '//' not in name, name
    assert topics.absolute(topics.SCAN) == '/scan'
    assert topics.absolute(topics.CAMERA) == '/camera/image_raw'
    assert topics.absolute(topics.TF) == '/tf'


def test_every_qos_kind_has_a_profile():
    """topics.QOS names kinds that nodes/qos.py builds and a bag records (tf: nodes only)."""
    assert set(topics.QOS.values()) <= set(qos.PROFILES)
    assert set(topics.QOS.values()) - {'tf', 'tf_static'} <= set(QOS_PROFILES)
    assert qos.of(topics.CAMERA) is qos.SENSOR and qos.of(topics.COMMAND) is qos.COMMAND
    assert qos.of(topics.GOAL) is qos.LATCHED and qos.of(topics.TF) is qos.TF
    assert qos.of(topics.TF_STATIC) is qos.TF_STATIC
    assert all(profile is qos.of(name) for name, _, profile, _ in foxglove_server.TOPICS)


def test_bringup_names_are_the_absolute_forms():
    """bringup.stack's bag names (CAMERA, SCAN, ...) are topics.py's in the root namespace."""
    assert (stack.CAMERA, stack.SCAN, stack.POSE, stack.MAP) == tuple(
        topics.absolute(n) for n in (topics.CAMERA, topics.SCAN, topics.POSE, topics.MAP))
    assert (stack.INITIAL_POSE, stack.GOAL, stack.LATENT) == tuple(
        topics.absolute(n) for n in (topics.INITIAL_POSE, topics.GOAL, topics.LATENT))


def _fields(cls):
    return [f.name for f in dataclasses.fields(cls)]


def test_collect_and_build_dataset_share_the_topic_config():
    """The topics collect records are build-dataset's, one dataclass with one set of defaults."""
    shared = collect.RecordingTopics
    assert issubclass(collect.CollectTopics, shared)
    assert issubclass(build_dataset.TopicsConfig, shared)
    assert build_dataset.RECORDING_FILE == collect.RECORDING_FILE
    # Each adds only its own: collect the scan, a driver's command and the safety driver's two
    # (MoNet's command, the board's mode: build-dataset's executed label reads them with the
    # same names), build-dataset TF frames.
    assert set(_fields(collect.CollectTopics)) - set(_fields(shared)) == {
        'scan', 'driven', 'monet_command', 'vehicle_mode'}
    label = build_dataset.LabelConfig()
    assert collect.CollectTopics().monet_command == label.monet_command
    assert collect.CollectTopics().vehicle_mode == label.vehicle_mode
    assert collect.CollectTopics().command == label.rc_command
    assert set(_fields(build_dataset.TopicsConfig)) - set(_fields(shared)) == {
        'map_frame', 'base_frame'}
    recorded, read = collect.CollectTopics(), build_dataset.TopicsConfig()
    assert all(getattr(recorded, f) == getattr(read, f) for f in _fields(shared))
    absolute = {topics.absolute(n) for n in topics.TOPICS}
    assert all(getattr(recorded, f) in absolute for f in _fields(collect.CollectTopics))
    # What a recording's collect.yaml holds, less what is collect's own, is build-dataset's.
    data = configio.to_dict(collect.CollectConfig().topics)
    for own in ('scan', 'driven', 'monet_command', 'vehicle_mode'):
        data.pop(own)
    assert configio.from_dict(build_dataset.TopicsConfig, data) == read
    # build-dataset's --ROLE-topic options set TopicsConfig keys; their defaults are its own.
    for key, name in cli_build_dataset.TOPIC_OPTIONS.values():
        assert getattr(read, key) == topics.absolute(name), key


@pytest.mark.parametrize('path, load, own', [
    ('config/collect.yaml', collect.load_collect_config,
     {'scan', 'driven', 'monet_command', 'vehicle_mode'}),
    ('config/dataset.yaml', build_dataset.load_dataset_config, {'map_frame', 'base_frame'})])
def test_config_files_keep_their_topic_keys(path, load, own):
    """config/collect.yaml and config/dataset.yaml load, with the keys they always had."""
    cfg = load(ROOT / path)
    keys = set(configio.load_yaml(ROOT / path)['topics'])
    assert keys == set(_fields(type(cfg.topics)))
    assert keys == set(_fields(collect.RecordingTopics)) | own


@pytest.mark.slow
def test_no_node_imports_another_node():
    """What nodes share is in helper modules (stamps, conversions, ...), never in a node."""
    nodes = set(stack.NODES)
    found = []
    for path in sorted(PKG.rglob('*.py')):
        for line, _, module in imports_in(path.read_text(), *module_of(path)).edges:
            parts = module.split('.')
            if parts[1:2] == ['nodes'] and parts[2:3] and parts[2] in nodes \
                    and path.stem != parts[2]:
                found.append(f'{path.relative_to(PKG)}:{line} imports {module}')
    assert not found, found


def test_one_message_class_lookup():
    """conversions.message_class: the builders', replay's and record's lookup of 'pkg/msg/Name'."""
    from std_msgs.msg import String

    from monet_ros.nodes import conversions as conv
    from monet_ros.nodes import record, replay
    assert conv.message_class('std_msgs/msg/String') is String
    assert conv.RCLPY['std_msgs/msg/String'] is String
    assert record.message_class is conv.message_class and not hasattr(replay, 'message_class')
    for bad in ('std_msgs/String', 'std_msgs/msg/', 'no_such_msgs/msg/X', 'std_msgs/msg/Nope'):
        with pytest.raises(ValueError):
            conv.message_class(bad)
