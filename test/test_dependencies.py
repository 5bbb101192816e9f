"""Dependencies between the packages of monet_ros flow one way (docs/architecture.md).

Every ``import monet_ros.X`` anywhere in a file (function-local imports included) is an edge
from the file's package to X. A package may import its own modules, the foundation modules,
and packages of lower layers only: no edge runs back up, and packages of one layer do not
import each other, so the package graph has no circle.
"""
import ast
import pathlib

PKG = pathlib.Path(__file__).resolve().parents[1] / 'monet_ros'
# Bottom to top. Foundation modules (plain helpers with no project imports) sit below all.
LAYERS = (
    ('configio', 'hashing', 'handoff'),
    ('vehicle', 'bags', 'navigation', 'sensors'),
    ('model', 'control'),
    ('sim',),
    ('training',),
    ('interpret', 'reference'),
    ('nodes', 'bringup', 'demo', 'study', 'bench', 'cli'),
)
LAYER_OF = {name: k for k, names in enumerate(LAYERS) for name in names}
# Top-layer peers that do call each other on purpose: the demo runs the stack (bringup), the
# cli dispatches to every subcommand, the bench reads the config folder bringup finds.
PEER_EDGES = {('demo', 'bringup'), ('cli', 'bringup'), ('cli', 'demo'), ('cli', 'study'),
              ('cli', 'bench'), ('bench', 'bringup')}
# The car's own nodes never import the simulator: a world reaches them as map files.
CAR_NODES = ('pose', 'topology_map', 'monet', 'interpreter', 'serial_bridge', 'camera',
             'record', 'replay', 'controller', 'arbiter', 'foxglove_server')


def unit_of(path):
    """Return the package (or top-level module) a file of monet_ros belongs to."""
    rel = path.relative_to(PKG)
    return rel.parts[0] if len(rel.parts) > 1 else rel.stem


def imports_of(path):
    """Return [(line, imported monet_ros unit, module)] for every project import in the file."""
    tree = ast.parse(path.read_text(), filename=str(path))
    found = []
    for node in ast.walk(tree):
        modules = []
        if isinstance(node, ast.Import):
            modules = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            modules = [node.module]
            if node.module == 'monet_ros':
                modules = [f'monet_ros.{a.name}' for a in node.names]
        for module in modules:
            parts = module.split('.')
            if parts[0] == 'monet_ros' and len(parts) > 1:
                found.append((node.lineno, parts[1], module))
    return found


def violations():
    """Return the edges that break the layering, as readable strings."""
    bad = []
    for path in sorted(PKG.rglob('*.py')):
        src = unit_of(path)
        if src == '__init__':
            continue
        for line, dst, module in imports_of(path):
            if dst == src:
                continue
            where = f'{path.relative_to(PKG.parent)}:{line} imports {module}'
            if src not in LAYER_OF or dst not in LAYER_OF:
                bad.append(f'{where}: {src if src not in LAYER_OF else dst} has no layer')
            elif LAYER_OF[dst] > LAYER_OF[src]:
                bad.append(f'{where}: {src} (layer {LAYER_OF[src]}) reaches up to {dst} '
                           f'(layer {LAYER_OF[dst]})')
            elif LAYER_OF[dst] == LAYER_OF[src] and (src, dst) not in PEER_EDGES:
                bad.append(f'{where}: {src} and {dst} share layer {LAYER_OF[src]}')
            if src == 'nodes' and path.stem in CAR_NODES and dst == 'sim':
                bad.append(f'{where}: a car node imports the simulator')
    return bad


def test_every_package_has_a_layer():
    units = {unit_of(p) for p in PKG.rglob('*.py')} - {'__init__'}
    assert units <= set(LAYER_OF), f'packages without a layer: {sorted(units - set(LAYER_OF))}'


def test_detector_sees_every_import_form(tmp_path):
    f = tmp_path / 'x.py'
    f.write_text('import monet_ros.model.network\nfrom monet_ros import configio\n'
                 'def f():\n    from monet_ros.sim.world import load_world\n'
                 'from . import sibling\n')
    assert imports_of(f) == [(1, 'model', 'monet_ros.model.network'),
                             (2, 'configio', 'monet_ros.configio'),
                             (4, 'sim', 'monet_ros.sim.world')]


def test_dependencies_flow_one_way():
    bad = violations()
    assert not bad, 'package edges against the layering:\n' + '\n'.join(bad)
