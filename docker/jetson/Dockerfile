# syntax=docker/dockerfile:1
#
# monet_ros on the car: a Jetson Xavier NX on JetPack 5.1.x (L4T r35, Ubuntu 20.04).
# ROS 2 Jazzy targets Ubuntu 24.04 and Python 3.12, so this image starts from NVIDIA's L4T
# JetPack image (CUDA 11.4, cuDNN 8.6, TensorRT 8.5, trtexec) and builds on top of it:
#   1. CPython 3.12 from source (Ubuntu 20.04 has 3.8; Jazzy's Python code needs newer),
#   2. the part of ROS 2 Jazzy the stack uses, from source (ros_core + messages + Fast DDS +
#      urg_node for the Hokuyo),
#   3. TensorRT's Python bindings for 3.12 (JetPack ships them for 3.8 only), from NVIDIA's
#      open-source TensorRT repository against the JetPack libraries,
#   4. the stack's Python dependencies and monet_ros itself (colcon).
#
# Build on the Jetson from the repository root (docker/jetson/README.md; several hours on a
# Xavier NX, mostly step 2):
#   docker build -f docker/jetson/Dockerfile -t monet_ros:jetson .
# This recipe has not been built by the project (no Jetson in its CI); see the README.

ARG L4T_TAG=r35.4.1
FROM nvcr.io/nvidia/l4t-jetpack:${L4T_TAG}

ARG PYTHON_VERSION=3.12.8
ARG ROS_DISTRO=jazzy
# The TensorRT OSS branch that matches JetPack's TensorRT (8.5.2 on JetPack 5.1.x).
ARG TENSORRT_BRANCH=release/8.5
# Parallel jobs: the Xavier NX has 8 GB shared between CPU and GPU; more jobs run out of memory
# compiling rclcpp and Fast DDS.
ARG BUILD_JOBS=2

ENV DEBIAN_FRONTEND=noninteractive \
    LANG=C.UTF-8 \
    LC_ALL=C.UTF-8 \
    ROS_DISTRO=${ROS_DISTRO} \
    ROS_PYTHON_VERSION=3 \
    RMW_IMPLEMENTATION=rmw_fastrtps_cpp \
    PATH=/opt/python/bin:/usr/src/tensorrt/bin:${PATH}
SHELL ["/bin/bash", "-o", "pipefail", "-c"]

# ----- system packages: compilers, Python's build deps, the C/C++ libraries ROS 2 links ---------
RUN apt-get update && apt-get install -y --no-install-recommends \
        build-essential git wget curl ca-certificates pkg-config \
        libssl-dev zlib1g-dev libbz2-dev libreadline-dev libsqlite3-dev libffi-dev liblzma-dev \
        uuid-dev libncursesw5-dev libgdbm-dev \
        libasio-dev libtinyxml2-dev libyaml-dev libacl1-dev libeigen3-dev libxml2-dev \
        libxslt1-dev \
        v4l-utils usbutils iproute2 iputils-ping \
    && rm -rf /var/lib/apt/lists/*

# ----- 1. CPython 3.12 in /opt/python (python3 on PATH; the system 3.8 stays for apt) ------------
RUN cd /tmp \
    && wget -q https://www.python.org/ftp/python/${PYTHON_VERSION}/Python-${PYTHON_VERSION}.tgz \
    && tar xzf Python-${PYTHON_VERSION}.tgz && cd Python-${PYTHON_VERSION} \
    && ./configure --prefix=/opt/python --enable-shared --with-ensurepip=install \
        LDFLAGS=-Wl,-rpath,/opt/python/lib \
    && make -j${BUILD_JOBS} && make install \
    && cd /tmp && rm -rf Python-${PYTHON_VERSION}* \
    && ln -sf /opt/python/bin/python3 /opt/python/bin/python \
    && python3 -c 'import sys, ssl, sqlite3; assert sys.version_info[:2] == (3, 12)'

# Build tools and the Python packages ROS 2 Jazzy needs at build and run time (the versions
# Ubuntu 24.04 gives Jazzy where it matters: empy 3, setuptools 68).
RUN python3 -m pip install --no-cache-dir --upgrade pip wheel 'setuptools==68.2.2' \
    && python3 -m pip install --no-cache-dir \
        'cmake>=3.22,<4' colcon-common-extensions vcstool rosinstall-generator \
        'empy==3.3.4' lark catkin_pkg numpy pyyaml packaging psutil netifaces \
        argcomplete osrf-pycommon typing_extensions pybind11 lxml cryptography

# ----- 2. ROS 2 Jazzy from source: what the stack runs, not a desktop --------------------------
# ros_core (rclpy, ros2 run/launch, launch_ros, sros2), the message packages the nodes use,
# Fast DDS, and urg_node (Hokuyo UST-20LX over Ethernet) with its dependencies.
WORKDIR /opt/ros/src
RUN rosinstall_generator --rosdistro ${ROS_DISTRO} --deps --format repos \
        ros_core common_interfaces tf2_msgs rmw_fastrtps_cpp urg_node > ros2.repos \
    && mkdir -p src && vcs import --input ros2.repos src \
    && MAKEFLAGS=-j${BUILD_JOBS} colcon build --merge-install \
        --install-base /opt/ros/${ROS_DISTRO} --parallel-workers ${BUILD_JOBS} \
        --cmake-args -DCMAKE_BUILD_TYPE=Release -DBUILD_TESTING=OFF \
            -DPython3_EXECUTABLE=/opt/python/bin/python3 \
            -DPYTHON_EXECUTABLE=/opt/python/bin/python3 \
    && cd / && rm -rf /opt/ros/src

# ----- 3. TensorRT Python bindings for Python 3.12 ----------------------------------------------
# Against JetPack's libnvinfer (8.5) and headers; pybind11 and Python.h from this image.
RUN git clone --depth 1 -b ${TENSORRT_BRANCH} https://github.com/NVIDIA/TensorRT.git \
        /tmp/TensorRT \
    && mkdir -p /tmp/ext \
    && ln -s "$(python3 -c 'import os, pybind11; print(os.path.dirname(pybind11.__file__))')" \
        /tmp/ext/pybind11 \
    && ln -s /opt/python/include/python3.12 /tmp/ext/python3.12 \
    && ln -s /usr/include/aarch64-linux-gnu/NvOnnxParser.h /tmp/TensorRT/parsers/onnx/ \
    && cd /tmp/TensorRT/python \
    && TRT_OSSPATH=/tmp/TensorRT EXT_PATH=/tmp/ext TRT_LIBPATH=/usr/lib/aarch64-linux-gnu \
        PYTHON_MAJOR_VERSION=3 PYTHON_MINOR_VERSION=12 TARGET_ARCHITECTURE=aarch64 \
        TENSORRT_MODULE=tensorrt bash ./build.sh \
    && WHEEL="$(find /tmp/TensorRT/python/build -name 'tensorrt-*.whl' | head -n 1)" \
    && python3 -m pip install --no-cache-dir "${WHEEL}" \
    && cd / && rm -rf /tmp/TensorRT /tmp/ext \
    && python3 -c 'import tensorrt; print("TensorRT", tensorrt.__version__)'

# ----- 4. the stack ----------------------------------------------------------------------------
# The pinned requirements minus what does not belong on the car: the ROS wheels (ROS is built
# above), torch (the car runs ONNX Runtime or TensorRT; training stays on the workstation) and
# the test and lint tools.
COPY requirements.txt /tmp/requirements.txt
RUN grep -vE '^(ros-jazzy-|torch==|pytest|flake8|pydocstyle|websocket-client)' /tmp/requirements.txt \
        > /tmp/requirements-car.txt \
    && python3 -m pip install --no-cache-dir -r /tmp/requirements-car.txt \
    && rm /tmp/requirements*.txt

WORKDIR /ws
COPY . /ws/src/monet_ros
RUN source /opt/ros/${ROS_DISTRO}/setup.bash \
    && colcon build --base-paths src --packages-select monet_ros \
    && rm -rf build log

COPY docker/jetson/ros_entrypoint.sh /ros_entrypoint.sh
# Models and maps are mounted here (engines are built on the Jetson itself, see the README).
VOLUME ["/models", "/maps"]
ENTRYPOINT ["/ros_entrypoint.sh"]
CMD ["bash"]
