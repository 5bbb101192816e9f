"""package.xml names every ROS package that monet_ros/ and launch/ import."""
import pathlib
import re
import xml.etree.ElementTree as ET

ROOT = pathlib.Path(__file__).resolve().parents[1]
# Top-level names that are ROS packages (rosdep keys of the same name) besides *_msgs and
# *_interfaces.
ROS_PACKAGES = {'rclpy', 'launch', 'launch_ros', 'ament_index_python'}
IMPORT = re.compile(r'^\s*(?:from|import)\s+([A-Za-z_][A-Za-z_0-9]*)', re.MULTILINE)


def _imported():
    names = set()
    for folder in ('monet_ros', 'launch'):
        for path in (ROOT / folder).rglob('*.py'):
            names.update(IMPORT.findall(path.read_text()))
    return names


def test_every_imported_ros_package_is_an_exec_depend():
    """Each *_msgs, *_interfaces and ROS Python package imported is a declared dependency."""
    ros = {n for n in _imported()
           if n in ROS_PACKAGES or n.endswith(('_msgs', '_interfaces'))}
    assert {'rclpy', 'std_msgs', 'launch_ros'} <= ros      # the scan sees the imports
    depends = {e.text.strip() for e in ET.parse(ROOT / 'package.xml').getroot()
               if e.tag in ('exec_depend', 'depend')}
    assert not ros - depends, f'package.xml lacks {sorted(ros - depends)}'
    # Announced by other parts of issue 8 (pose: Odometry and TF) before their imports land.
    assert {'nav_msgs', 'tf2_msgs', 'rosgraph_msgs'} <= depends
