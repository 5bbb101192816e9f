"""Dependencies between the packages of monet_ros flow one way (docs/architecture.md).

Every import of a project module anywhere in a file (function-local imports included) is an
edge from the file's package to the module's package:

- ``import monet_ros.X``, ``from monet_ros.X import y``, ``from monet_ros import X``;
- relative imports (``from . import x``, ``from .foo import bar``, ``from ..sim import world``),
  resolved against the importing module's package to the absolute module, as Python does;
- dynamic imports (``importlib.import_module(...)``, ``__import__(...)``, aliases included)
  whose module name is known statically: a string constant, or an f-string, ``+``, ``%`` or
  ``.format`` whose constant head already names the package (``f'monet_ros.nodes.{stem}'``).

A dynamic import whose module cannot be told statically might import anything, so it is an
error unless DYNAMIC_ALLOWED lists it with its reason. A package may import its own modules,
the foundation modules, and packages of lower layers only: no edge runs back up, and packages
of one layer do not import each other, so the package graph has no circle.
"""
import ast
import dataclasses
import pathlib

import pytest

from monet_ros.bringup import stack

ROOT = 'monet_ros'
PKG = pathlib.Path(__file__).resolve().parents[1] / ROOT
# Bottom to top. Foundation modules (plain helpers with no project imports) sit below all.
LAYERS = (
    ('cachefile', 'configio', 'hashing', 'handoff', 'machine', 'realtime', 'stackdump',
     'topics'),
    ('vehicle', 'bags', 'navigation', 'sensors'),
    ('model', 'control'),
    ('sim',),
    ('training',),
    ('interpret', 'reference'),
    ('nodes', 'bringup', 'demo', 'study', 'bench', 'cli'),
)
LAYER_OF = {name: k for k, names in enumerate(LAYERS) for name in names}
# Top-layer peers that do call each other on purpose: the demo runs the stack (bringup) and
# reports its hops by the bench's figure code, the cli dispatches to every subcommand
# (write-config is nodes.config_files), the bench reads the config folder bringup finds.
PEER_EDGES = {('demo', 'bringup'), ('demo', 'bench'), ('cli', 'bringup'), ('cli', 'demo'),
              ('cli', 'study'), ('cli', 'bench'), ('cli', 'nodes'), ('bench', 'bringup')}
# The car's own nodes never import the simulator: a world reaches them as map files.
CAR_NODES = stack.CAR_NODES
# Dynamic imports whose module the checker cannot tell statically:
# (file, enclosing function, module-name expression) -> why it is not a hidden project edge.
DYNAMIC_ALLOWED = {
    ('monet_ros/cli.py', 'build_parser', 'module_name'):
        'a SUBCOMMANDS module; test_cli_subcommands_follow_the_layering checks each',
    ('monet_ros/cli.py', 'main', 'args._module'):
        'the chosen SUBCOMMANDS module (set by build_parser); checked as above',
    ('monet_ros/bench/harness.py', 'versions', 'module'):
        'third-party libraries (torch, onnxruntime, ...) from a literal tuple, for __version__',
    ('monet_ros/nodes/conversions.py', 'message_class', "f'{package}.{kind}'"):
        "a ROS message package (pkg/msg/Name: the builders', a bag's, the graph's), never a "
        'monet_ros module',
}


@dataclasses.dataclass
class Scan:
    """What one source file imports.

    edges: [(line, unit, module)] project imports, ``unit`` the monet_ros package imported.
    dynamic: [(line, function, expression, why)] dynamic imports of an unknown module.
    errors: [(line, text)] imports that cannot work (a relative import above monet_ros).
    named: [(line, module)] every statically named dynamic import (project or not).
    """

    edges: list = dataclasses.field(default_factory=list)
    dynamic: list = dataclasses.field(default_factory=list)
    errors: list = dataclasses.field(default_factory=list)
    named: list = dataclasses.field(default_factory=list)


def unit_of(path, pkg=PKG):
    """Return the package (or top-level module) a file of monet_ros belongs to."""
    rel = path.relative_to(pkg)
    return rel.parts[0] if len(rel.parts) > 1 else rel.stem


def module_of(path, pkg=PKG):
    """Return (dotted module name, whether it is a package's __init__) of a file under pkg."""
    parts = path.relative_to(pkg.parent).with_suffix('').parts
    if parts[-1] == '__init__':
        return '.'.join(parts[:-1]), True
    return '.'.join(parts), False


def resolve_relative(name, level, package):
    """Return the absolute module ``from <level dots><name>`` names inside ``package``.

    Python's rule (importlib.util.resolve_name): one dot is the package itself, each more dot
    one package up. None when the dots climb above the top-level package.
    """
    bits = package.split('.') if package else []
    if level > len(bits):
        return None
    base = '.'.join(bits[:len(bits) - level + 1])
    return f'{base}.{name}' if name else base


def _head(node):
    """Return (constant head of a str expression, whether the head is the whole string)."""
    if isinstance(node, ast.Constant):
        return (node.value, True) if isinstance(node.value, str) else ('', False)
    if isinstance(node, ast.JoinedStr):
        text = ''
        for value in node.values:
            if not isinstance(value, ast.Constant):
                return text, False
            text += value.value
        return text, True
    if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Add):
        left, whole = _head(node.left)
        if not whole:
            return left, False
        right, whole = _head(node.right)
        return left + right, whole
    template = None
    if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Mod):
        template, mark = node.left, '%'
    elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
          and node.func.attr == 'format'):
        template, mark = node.func.value, '{'
    if isinstance(template, ast.Constant) and isinstance(template.value, str):
        return template.value.split(mark)[0], False
    return '', False


def _classify(text, whole):
    """Sort a statically known head of an absolute module name.

    Returns ('other', top) for a module outside monet_ros, ('root', None) for monet_ros itself,
    ('unit', (unit, module)) for a module of a monet_ros package, ('unknown', None) when the
    head does not tell which package.
    """
    parts = text.split('.')
    if not whole and len(parts) == 1:
        return 'unknown', None
    if parts[0] != ROOT:
        return 'other', parts[0]
    if whole and len(parts) == 1:
        return 'root', None
    if whole or len(parts) > 2:
        return 'unit', (parts[1], text if whole else text + '...')
    return 'unknown', None


def _arg(call, index, keyword):
    if len(call.args) > index and not isinstance(call.args[index], ast.Starred):
        return call.args[index]
    for kw in call.keywords:
        if kw.arg == keyword:
            return kw.value
    return None


class _Finder(ast.NodeVisitor):
    """Collects the project imports of one module into a Scan."""

    def __init__(self, tree, module, is_package):
        self.module = module
        self.package = module if is_package else module.rpartition('.')[0]
        self.scan = Scan()
        self.scope = []
        self.called = set()
        # Names that stand for importlib, builtins, import_module and __import__ in this file.
        self.importlib, self.builtins = {'importlib'}, {'builtins'}
        self.import_module, self.dunder = set(), {'__import__'}
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                for a in node.names:
                    if a.name.split('.')[0] == 'importlib':
                        self.importlib.add(a.asname or 'importlib')
                    elif a.name == 'builtins':
                        self.builtins.add(a.asname or 'builtins')
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                for a in node.names:
                    if node.module == 'importlib' and a.name == 'import_module':
                        self.import_module.add(a.asname or a.name)
                    elif node.module in ('importlib', 'builtins') and a.name == '__import__':
                        self.dunder.add(a.asname or a.name)

    # -- scopes, for the allow-list keys
    def _scoped(self, node):
        self.scope.append(node.name)
        self.generic_visit(node)
        self.scope.pop()

    visit_FunctionDef = visit_AsyncFunctionDef = visit_ClassDef = _scoped

    # -- static imports
    def _edge(self, line, module):
        parts = module.split('.')
        if parts[0] == ROOT and len(parts) > 1:
            self.scan.edges.append((line, parts[1], module))

    def visit_Import(self, node):
        for a in node.names:
            self._edge(node.lineno, a.name)

    def visit_ImportFrom(self, node):
        module = node.module
        if node.level:
            module = resolve_relative(node.module, node.level, self.package)
            if module is None:
                self.scan.errors.append(
                    (node.lineno, f'from {"." * node.level}{node.module or ""} import ... '
                                  f'climbs above {ROOT} (in package {self.package or "-"})'))
                return
        if module is None:
            return
        if node.module is None or module == ROOT:
            # from . import x, from monet_ros import x: each name is a module of the package.
            for a in node.names:
                self._edge(node.lineno, f'{module}.{a.name}')
        else:
            self._edge(node.lineno, module)

    # -- dynamic imports
    def _kind(self, func):
        if isinstance(func, ast.Name):
            if func.id in self.import_module:
                return 'import_module'
            if func.id in self.dunder:
                return '__import__'
        elif isinstance(func, ast.Attribute) and isinstance(func.value, ast.Name):
            if func.attr == 'import_module' and func.value.id in self.importlib:
                return 'import_module'
            if func.attr == '__import__' and func.value.id in self.importlib | self.builtins:
                return '__import__'
        return None

    def _unknown(self, line, expr, why):
        self.scan.dynamic.append((line, '.'.join(self.scope) or '<module>', expr, why))

    def visit_Call(self, node):
        kind = self._kind(node.func)
        if kind:
            self.called.add(id(node.func))
            self._dynamic(node, kind)
        self.generic_visit(node)

    def _dynamic(self, call, kind):
        line = call.lineno
        name = _arg(call, 0, 'name')
        if name is None:
            return self._unknown(line, '<no name>', f'{kind}() without a module name')
        expr = ast.unparse(name)
        text, whole = _head(name)
        level = 0
        if kind == 'import_module' and text.startswith('.'):
            level = len(text) - len(text.lstrip('.'))
            text = text[level:]
            if not (whole or text):
                # '.' + name: the name may start with more dots and climb out of the package.
                return self._unknown(line, expr, 'relative name, level not known statically')
            package = _arg(call, 1, 'package')
            if isinstance(package, ast.Constant) and isinstance(package.value, str):
                package = package.value
            elif isinstance(package, ast.Name) and package.id == '__package__':
                package = self.package
            else:
                return self._unknown(line, expr, 'relative name, package not known statically')
        elif kind == '__import__':
            node = _arg(call, 4, 'level')
            if node is not None:
                if not (isinstance(node, ast.Constant) and isinstance(node.value, int)):
                    return self._unknown(line, expr, 'level not known statically')
                level = node.value
            package = self.package
        if level:
            base = resolve_relative(None, level, package)
            if base is None:
                self.scan.errors.append((line, f'{kind}({expr}) climbs above {ROOT}'))
                return
            text = f'{base}.{text}' if text or not whole else base
        what, value = _classify(text, whole)
        if what == 'unknown':
            return self._unknown(line, expr, 'module name not known statically')
        self.scan.named.append((line, text if whole else text + '...'))
        if what == 'unit':
            self.scan.edges.append((line, *value))
        elif what == 'root' and kind == '__import__':
            fromlist = _arg(call, 3, 'fromlist')
            if fromlist is None or (isinstance(fromlist, ast.Constant)
                                    and fromlist.value is None):
                return
            names = getattr(fromlist, 'elts', None)
            if names is None or not all(isinstance(n, ast.Constant)
                                        and isinstance(n.value, str) for n in names):
                return self._unknown(line, ast.unparse(fromlist),
                                     f'fromlist of {ROOT} not known statically')
            for n in names:
                self._edge(line, f'{ROOT}.{n.value}')

    # -- an import function passed around escapes the checks above
    def _reference(self, node):
        if id(node) not in self.called and self._kind(node):
            self._unknown(node.lineno, ast.unparse(node), 'import function used as a value')
        self.generic_visit(node)

    visit_Name = visit_Attribute = _reference


def imports_in(source, module, is_package=False, filename='<string>'):
    """Return the Scan of ``source``, the text of module ``module`` (dotted)."""
    tree = ast.parse(source, filename=filename)
    finder = _Finder(tree, module, is_package)
    finder.visit(tree)
    return finder.scan


def imports_of(path, pkg=PKG):
    """Return the Scan of the file at ``path`` inside the package folder ``pkg``."""
    module, is_package = module_of(path, pkg)
    return imports_in(path.read_text(), module, is_package, filename=str(path))


def edge_problems(src, dst, stem):
    """Return why an import of package ``dst`` from file ``stem`` of ``src`` breaks layering."""
    if dst == src:
        return []
    if src not in LAYER_OF or dst not in LAYER_OF:
        return [f'{src if src not in LAYER_OF else dst} has no layer']
    bad = []
    if LAYER_OF[dst] > LAYER_OF[src]:
        bad.append(f'{src} (layer {LAYER_OF[src]}) reaches up to {dst} (layer {LAYER_OF[dst]})')
    elif LAYER_OF[dst] == LAYER_OF[src] and (src, dst) not in PEER_EDGES:
        bad.append(f'{src} and {dst} share layer {LAYER_OF[src]}')
    if src == 'nodes' and stem in CAR_NODES and dst == 'sim':
        bad.append('a car node imports the simulator')
    return bad


def scans(pkg=PKG):
    """Return [(path, Scan)] for every file of the package folder ``pkg`` but its root."""
    paths = (p for p in sorted(pkg.rglob('*.py')) if unit_of(p, pkg) != '__init__')
    return [(path, imports_of(path, pkg)) for path in paths]


def dynamic_unknown(pkg=PKG, scanned=None):
    """Return {(file, function, expression): [where]} for every unresolved dynamic import."""
    found = {}
    for path, scan in scans(pkg) if scanned is None else scanned:
        rel = path.relative_to(pkg.parent).as_posix()
        for line, function, expr, why in scan.dynamic:
            found.setdefault((rel, function, expr), []).append(f'{rel}:{line}: {why}')
    return found


def violations(pkg=PKG, allowed=None, scanned=None):
    """Return the edges that break the layering, as readable strings."""
    allowed = DYNAMIC_ALLOWED if allowed is None else allowed
    bad, scanned = [], scans(pkg) if scanned is None else scanned
    for path, scan in scanned:
        src, rel = unit_of(path, pkg), path.relative_to(pkg.parent)
        for line, dst, module in scan.edges:
            bad += [f'{rel}:{line} imports {module}: {why}'
                    for why in edge_problems(src, dst, path.stem)]
        bad += [f'{rel}:{line}: {text}' for line, text in scan.errors]
    for key, where in dynamic_unknown(pkg, scanned).items():
        if key not in allowed:
            bad += [f'{w} ({key[2]!r} in {key[1]}): a dynamic import that cannot be resolved; '
                    'name the module as a constant or add it to DYNAMIC_ALLOWED with a reason'
                    for w in where]
    return bad


def _fake_package(tmp_path, files):
    """Write {relative path: source} as a fake monet_ros tree under tmp_path; return its root."""
    pkg = tmp_path / ROOT
    for rel, source in {'__init__.py': '', **files}.items():
        path = pkg / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        for parent in path.relative_to(pkg).parents:
            (pkg / parent / '__init__.py').touch()
        path.write_text(source)
    return pkg


# --- the checker itself


def test_every_package_has_a_layer():
    units = {unit_of(p) for p in PKG.rglob('*.py')} - {'__init__'}
    assert units <= set(LAYER_OF), f'packages without a layer: {sorted(units - set(LAYER_OF))}'


def test_detector_sees_every_import_form():
    scan = imports_in('import monet_ros.model.network\nfrom monet_ros import configio\n'
                      'def f():\n    from monet_ros.sim.world import load_world\n'
                      'from . import sibling\nfrom ..bags.reader import Reader\n'
                      'import numpy\nfrom os import path\n', 'monet_ros.vehicle.x')
    assert scan.edges == [(1, 'model', 'monet_ros.model.network'),
                          (2, 'configio', 'monet_ros.configio'),
                          (4, 'sim', 'monet_ros.sim.world'),
                          (5, 'vehicle', 'monet_ros.vehicle.sibling'),
                          (6, 'bags', 'monet_ros.bags.reader')]
    assert scan.dynamic == scan.errors == []


@pytest.mark.parametrize('module, is_package, source, expected', [
    ('monet_ros.vehicle.link', False, 'from . import protocol', ['monet_ros.vehicle.protocol']),
    ('monet_ros.vehicle.link', False, 'from .foo import bar', ['monet_ros.vehicle.foo']),
    ('monet_ros.vehicle.link', False, 'from ..sim import world', ['monet_ros.sim']),
    ('monet_ros.vehicle.link', False, 'from .. import sim, model',
     ['monet_ros.sim', 'monet_ros.model']),
    ('monet_ros.vehicle', True, 'from . import protocol', ['monet_ros.vehicle.protocol']),
    ('monet_ros.vehicle', True, 'from ..sim.world import load', ['monet_ros.sim.world']),
    ('monet_ros.cli', False, 'from .sim import world', ['monet_ros.sim']),
    ('monet_ros.sim.worlds.x', False, 'from ...model import network', ['monet_ros.model']),
    ('monet_ros.sim.worlds.x', False, 'from ... import model', ['monet_ros.model']),
])
def test_relative_imports_resolve_against_the_package(module, is_package, source, expected):
    scan = imports_in(source, module, is_package)
    assert [m for _, _, m in scan.edges] == expected and scan.errors == []


def test_relative_import_above_the_top_package_is_an_error():
    scan = imports_in('from .. import x\n', 'monet_ros.cli')
    assert scan.edges == [] and len(scan.errors) == 1 and 'climbs above' in scan.errors[0][1]


@pytest.mark.parametrize('source, expected', [
    ("importlib.import_module('monet_ros.sim.world')", ('sim', 'monet_ros.sim.world')),
    ("import_module(f'monet_ros.nodes.{stem}')", ('nodes', 'monet_ros.nodes....')),
    ("il.import_module('monet_ros.' + 'sim')", ('sim', 'monet_ros.sim')),
    ("importlib.import_module('monet_ros.sim.{}'.format(x))", ('sim', 'monet_ros.sim....')),
    ("importlib.import_module('.world', 'monet_ros.sim')", ('sim', 'monet_ros.sim.world')),
    ("importlib.import_module('..sim', __package__)", ('sim', 'monet_ros.sim')),
    ("__import__('monet_ros.sim.world')", ('sim', 'monet_ros.sim.world')),
    ("__import__('monet_ros', fromlist=['sim'])", ('sim', 'monet_ros.sim')),
    ("builtins.__import__('monet_ros.sim')", ('sim', 'monet_ros.sim')),
    ("__import__('sim.world', globals(), None, [], 2)", ('sim', 'monet_ros.sim.world')),
])
def test_detector_resolves_dynamic_imports(source, expected):
    head = ('import importlib\nimport importlib as il\nimport builtins\n'
            'from importlib import import_module\n')
    scan = imports_in(head + source, 'monet_ros.vehicle.link')
    assert [e[1:] for e in scan.edges] == [expected] and scan.dynamic == []


@pytest.mark.parametrize('source', [
    "importlib.import_module('tensorrt')", "__import__('numpy')",
    "importlib.import_module(f'sensor_msgs.{kind}')", "importlib.import_module('monet_ros')",
])
def test_dynamic_imports_of_other_packages_are_no_edges(source):
    scan = imports_in('import importlib\n' + source, 'monet_ros.model.inference')
    assert scan.edges == scan.dynamic == [] and len(scan.named) == 1


# --- the layering rules on small fake packages


def test_relative_import_up_a_layer_fails(tmp_path):
    pkg = _fake_package(tmp_path, {
        'vehicle/link.py': 'from ..sim import world\n',
        'vehicle/bridge_core.py': 'def f():\n    from .. import sim\n',
        'sim/world.py': ''})
    bad = violations(pkg)
    assert len(bad) == 2, bad
    assert all('vehicle (layer 1) reaches up to sim (layer 3)' in b for b in bad), bad
    assert bad[0].startswith('monet_ros/vehicle/bridge_core.py:2 imports monet_ros.sim: ')
    assert bad[1].startswith('monet_ros/vehicle/link.py:1 imports monet_ros.sim: ')


def test_relative_import_to_a_peer_fails(tmp_path):
    pkg = _fake_package(tmp_path, {'vehicle/link.py': 'from ..bags.reader import Reader\n'})
    assert ['monet_ros/vehicle/link.py:1 imports monet_ros.bags.reader: '
            'vehicle and bags share layer 1'] == violations(pkg)


def test_relative_import_of_the_simulator_by_a_car_node_fails(tmp_path):
    pkg = _fake_package(tmp_path, {'nodes/pose.py': 'from ..sim import world\n',
                                   'nodes/sim.py': 'from ..sim import world\n'})
    assert ['monet_ros/nodes/pose.py:1 imports monet_ros.sim: '
            'a car node imports the simulator'] == violations(pkg)


def test_relative_import_within_a_layer_passes(tmp_path):
    pkg = _fake_package(tmp_path, {
        'vehicle/__init__.py': 'from .protocol import Mode\n',
        'vehicle/protocol.py': 'from .. import configio\n',
        'vehicle/link.py': 'from . import protocol\n',
        'vehicle/bridge_core.py': 'from .link import LinkConfig\nfrom .protocol import Mode\n',
        'model/network.py': 'from ..vehicle import protocol\n',
        'configio.py': ''})
    assert violations(pkg) == []


@pytest.mark.parametrize('source', [
    "import importlib\nimportlib.import_module('monet_ros.sim.world')\n",
    "from importlib import import_module as im\ndef f():\n    im('monet_ros.sim')\n",
    "import importlib\nimportlib.import_module(f'monet_ros.sim.{name}')\n",
    "import importlib\nimportlib.import_module('..sim.world', __package__)\n",
])
def test_import_module_of_an_upper_layer_fails(tmp_path, source):
    pkg = _fake_package(tmp_path, {'vehicle/link.py': source})
    bad = violations(pkg)
    assert len(bad) == 1 and 'vehicle (layer 1) reaches up to sim (layer 3)' in bad[0], bad


@pytest.mark.parametrize('source', [
    "__import__('monet_ros.sim.world')\n",
    "def f():\n    return __import__('monet_ros', fromlist=['sim']).sim\n",
    "import builtins\nbuiltins.__import__('monet_ros.sim')\n",
    "__import__('sim', globals(), locals(), ['world'], 2)\n",
])
def test_dunder_import_of_an_upper_layer_fails(tmp_path, source):
    pkg = _fake_package(tmp_path, {'vehicle/link.py': source})
    bad = violations(pkg)
    assert len(bad) == 1 and 'vehicle (layer 1) reaches up to sim (layer 3)' in bad[0], bad


def test_constant_dynamic_imports_within_the_layering_pass(tmp_path):
    pkg = _fake_package(tmp_path, {'vehicle/link.py': (
        'import importlib\nimportlib.import_module("monet_ros.vehicle.protocol")\n'
        'importlib.import_module(".protocol", __package__)\n__import__("monet_ros.configio")\n'
        'importlib.import_module("tensorrt")\nimportlib.import_module(f"sensor_msgs.{k}")\n')})
    assert violations(pkg) == []


@pytest.mark.parametrize('source', [
    'import importlib\nimportlib.import_module(name)\n',
    "import importlib\nimportlib.import_module(f'{package}.{kind}')\n",
    "import importlib\nimportlib.import_module('monet_ros.' + name)\n",
    "import importlib\nimportlib.import_module(f'monet_ros.{unit}.world')\n",
    "import importlib\nimportlib.import_module('.' + name, __package__)\n",
    'import importlib\nimportlib.import_module(".world", package=pkg)\n',
    '__import__(name)\n',
    "__import__('monet_ros', fromlist=names)\n",
    'import importlib\nload = importlib.import_module\n',
    'from importlib import import_module\nloaders = [import_module]\n',
])
def test_unresolvable_dynamic_import_is_flagged(tmp_path, source):
    pkg = _fake_package(tmp_path, {'vehicle/link.py': source})
    bad = violations(pkg)
    assert len(bad) == 1 and 'cannot be resolved' in bad[0], bad
    assert bad[0].startswith(f'monet_ros/vehicle/link.py:{source.count(chr(10))}:'), bad


def test_allow_list_lets_a_listed_dynamic_import_through(tmp_path):
    pkg = _fake_package(tmp_path, {'vehicle/link.py': (
        'import importlib\ndef load(name):\n    return importlib.import_module(name)\n'
        'def other(name):\n    return importlib.import_module(name)\n')})
    allowed = {('monet_ros/vehicle/link.py', 'load', 'name'): 'a reason'}
    bad = violations(pkg, allowed)
    assert len(bad) == 1 and bad[0].startswith('monet_ros/vehicle/link.py:5:'), bad


# --- the real package


@pytest.fixture(scope='module')
def package_scans():
    return scans()


def test_dynamic_allow_list_is_current_and_explained(package_scans):
    """Each DYNAMIC_ALLOWED entry still matches a dynamic import and says why it is safe."""
    found = dynamic_unknown(PKG, package_scans)
    stale = sorted(set(DYNAMIC_ALLOWED) - set(found))
    assert not stale, f'DYNAMIC_ALLOWED entries that match no dynamic import: {stale}'
    assert all(reason.strip() for reason in DYNAMIC_ALLOWED.values())


def test_cli_subcommands_follow_the_layering():
    """The cli imports its subcommands by name (DYNAMIC_ALLOWED): each is a cli edge."""
    tree = ast.parse((PKG / 'cli.py').read_text())
    table = next(ast.literal_eval(n.value) for n in ast.walk(tree) if isinstance(n, ast.Assign)
                 and [ast.unparse(t) for t in n.targets] == ['SUBCOMMANDS'])
    bad = []
    for command, (module, _) in table.items():
        parts = module.split('.')
        assert parts[0] == ROOT and len(parts) > 1, f'{command}: {module} is not a project module'
        bad += [f'{command} -> {module}: {why}' for why in edge_problems('cli', parts[1], 'cli')]
    assert not bad, 'cli subcommands against the layering:\n' + '\n'.join(bad)


def test_dependencies_flow_one_way(package_scans):
    bad = violations(scanned=package_scans)
    assert not bad, 'package edges against the layering:\n' + '\n'.join(bad)
