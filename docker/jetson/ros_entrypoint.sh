#!/usr/bin/env bash
# Entry point of the monet_ros Jetson image: ROS 2 Jazzy, the monet_ros workspace and the
# monet-ros command (colcon puts it in lib/monet_ros), then the given command.
set -e
source "/opt/ros/${ROS_DISTRO:-jazzy}/setup.bash"
source /ws/install/setup.bash
export PATH="/ws/install/monet_ros/lib/monet_ros:${PATH}"
# DDS stays on this machine unless the caller says otherwise (as `make` does on the workstation).
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
exec "$@"
