"""Shared test set-up: DDS on loopback with a domain id of this run's own."""
import os
import pathlib
import sys

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ.setdefault('ROS_DOMAIN_ID', str(os.getpid() % 90 + 5))

# The node-test harness (test/ros_harness.py) is imported by the node tests as a plain module.
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
