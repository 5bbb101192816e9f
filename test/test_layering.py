"""The cores stay ROS-free: only the node layer may import rclpy or message packages."""
import ast
import pathlib

# Dynamic imports (importlib.import_module, __import__) named by a constant: one resolver for
# both architecture tests. A dynamic import of an unknown module is test_dependencies' error.
import pytest
from test_dependencies import imports_in

PKG = pathlib.Path(__file__).resolve().parents[1] / 'monet_ros'
NODE_LAYER = {'nodes'}


ROS_MODULES = ('rclpy', 'rosidl_runtime_py', 'rosbag2_py', 'rcl_interfaces', 'builtin_interfaces',
               'ament_index_python', 'rosidl_parser', 'rpyutils')


def _is_ros(module):
    top = module.split('.')[0]
    return (top in ROS_MODULES or top.endswith('_msgs') or top.endswith('_interfaces')
            or top == 'launch' or top.startswith('launch_'))


def ros_imports(path):
    """Return the ROS modules imported anywhere in the file at ``path``, dynamic ones last."""
    source = path.read_text()
    tree = ast.parse(source, filename=str(path))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [a.name for a in node.names if _is_ros(a.name)]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            if _is_ros(node.module):
                found.append(node.module)
    named = imports_in(source, path.stem, filename=str(path)).named
    return found + [module for _, module in named if _is_ros(module)]


def test_detector_sees_ros_imports(tmp_path):
    """The check itself catches the import forms it is meant to catch."""
    f = tmp_path / 'x.py'
    f.write_text('import rclpy\nfrom sensor_msgs.msg import Image\n'
                 'from rcl_interfaces.msg import ParameterDescriptor\n'
                 'import builtin_interfaces.msg\nfrom launch_ros.actions import Node\n'
                 'import launch\nfrom ament_index_python.packages import get_package_prefix\n'
                 'import launcher_tool\n'
                 'def f():\n    from std_msgs import msg\n'
                 'import importlib\nimportlib.import_module("rclpy.node")\n'
                 '__import__(f"nav_msgs.{kind}")\nimportlib.import_module("tensorrt")\n')
    assert ros_imports(f) == ['rclpy', 'sensor_msgs.msg', 'rcl_interfaces.msg',
                              'builtin_interfaces.msg', 'launch_ros.actions', 'launch',
                              'ament_index_python.packages', 'std_msgs', 'rclpy.node',
                              'nav_msgs....']


@pytest.mark.slow
def test_no_ros_outside_node_layer():
    """No module outside monet_ros/nodes imports rclpy or a *_msgs package."""
    offenders = {}
    for path in PKG.rglob('*.py'):
        rel = path.relative_to(PKG)
        if rel.parts[0] in NODE_LAYER:
            continue
        found = ros_imports(path)
        if found:
            offenders[str(rel)] = found
    assert not offenders, f'ROS imports outside the node layer: {offenders}'
