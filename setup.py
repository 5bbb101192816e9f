"""ament_python package definition: modules, data files and one console script per entry point."""
from glob import glob

from setuptools import find_packages, setup

package_name = 'monet_ros'

# One console script per node (``ros2 run monet_ros <name>``) and the ``monet-ros`` CLI.
console_scripts = [
    'monet-ros = monet_ros.cli:main',
    'monet = monet_ros.nodes.monet:main',
    'interpreter = monet_ros.nodes.interpreter:main',
    'serial_bridge = monet_ros.nodes.serial_bridge:main',
    'camera = monet_ros.nodes.camera:main',
    'pose = monet_ros.nodes.pose:main',
    'topology_map = monet_ros.nodes.topology_map:main',
    'replay = monet_ros.nodes.replay:main',
    'record = monet_ros.nodes.record:main',
    'sim = monet_ros.nodes.sim:main',
    'controller = monet_ros.nodes.controller:main',
    'arbiter = monet_ros.nodes.arbiter:main',
    'foxglove_server = monet_ros.nodes.foxglove_server:main',
    'flight_recorder = monet_ros.nodes.flight_recorder:main',
]

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    package_data={package_name: ['reference/*', 'sim/worlds/*.yaml', 'sim/scenarios/*.yaml']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml') + glob('config/*.xml')),
        ('share/' + package_name + '/launch', glob('launch/*.launch.py')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='monet_ros developers',
    maintainer_email='monet-ros@example.com',
    description='MoNet modular end-to-end autonomy stack for a 1/10-scale car on ROS 2 Jazzy.',
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={'console_scripts': console_scripts},
)
