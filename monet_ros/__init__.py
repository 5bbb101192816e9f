"""MoNet on ROS 2: a modular end-to-end driving network and the onboard stack around it."""

__version__ = '0.1.0'
