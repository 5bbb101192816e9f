#!/usr/bin/env bash
# Build tf2_msgs (tools/tf2_msgs/: msg/TFMessage.msg only) into the virtual environment, as
# colcon would install it: the generated libraries into VENV/lib (the rclpy wheel's
# ros_wheels_bootstrapper puts sys.prefix/lib on LD_LIBRARY_PATH of every ROS process, as for
# the other message packages' libraries there), the Python package into site-packages, and
# share/tf2_msgs plus the ament index entries into VENV/share.
# tf2_msgs has no wheel on the package index; the build uses the system cmake and C/C++ compiler
# and the Jazzy wheels of ament_cmake and rosidl_default_generators (requirements-build.txt).
# Usage: tools/build_tf2_msgs.sh [VENV]   (default: .venv; the Makefile's venv target runs it)
set -euo pipefail
ROOT=$(cd "$(dirname "$0")/.." && pwd)
VENV=$(cd "${1:-$ROOT/.venv}" && pwd)
BUILD=$ROOT/build/tf2_msgs
PY=$VENV/bin/python

for tool in cmake make cc c++; do
    if ! command -v "$tool" >/dev/null; then
        echo "build_tf2_msgs: $tool not found (apt-get install cmake build-essential)" >&2
        exit 1
    fi
done

# 1. Build-only wheels (ament_cmake, the rosidl generators' CMake side, catkin_pkg).
"$PY" -m pip install --quiet -r "$ROOT/requirements-build.txt"

# Run a step with its output in BUILD/NAME.log; on failure show the log's end.
logged() {
    local name=$1
    shift
    "$@" > "$BUILD/$name.log" 2>&1 || { tail -30 "$BUILD/$name.log" >&2; exit 1; }
}

# 2. Configure against the venv's prefix. Python3_EXECUTABLE makes the generators and the
#    include-directory fix in tools/tf2_msgs/CMakeLists.txt use this interpreter.
rm -rf "$BUILD"
mkdir -p "$BUILD"
export PATH="$VENV/bin:$PATH" AMENT_PREFIX_PATH="$VENV" CMAKE_PREFIX_PATH="$VENV"
logged configure cmake -S "$ROOT/tools/tf2_msgs" -B "$BUILD" -DCMAKE_BUILD_TYPE=Release \
    -DCMAKE_INSTALL_PREFIX="$VENV" -DPython3_EXECUTABLE="$PY" -DBUILD_TESTING=OFF

# 3. Build (two jobs: the machines have two cores) and install into the venv.
logged build cmake --build "$BUILD" -j 2
logged install cmake --install "$BUILD"

# 4. Check: the module imports and its type support loads, in a fresh process.
"$PY" -c 'from rclpy.type_support import check_for_type_support
from tf2_msgs.msg import TFMessage
check_for_type_support(TFMessage)'
echo "tf2_msgs built into $VENV"
