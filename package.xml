<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>monet_ros</name>
  <version>0.1.0</version>
  <description>
    Onboard ROS 2 autonomy stack for a 1/10-scale car implementing MoNet, a modular end-to-end
    network with latent functional modularity (perception, planning, control), its self-supervised
    latent-guided contrastive training, and a post-hoc interpreter of latent decisions.
  </description>
  <maintainer email="monet-ros@example.com">monet_ros developers</maintainer>
  <license>Apache-2.0</license>

  <!-- Every ROS package the code imports (monet_ros/, launch/): check with
       grep -rhoE '^\s*(from|import) [a-z_0-9]+' monet_ros launch | sort -u -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>tf2_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <!-- launch/monet.launch.py, run by `ros2 launch` -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>ros2launch</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-serial</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-sklearn</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <!-- Not in rosdep's default keys: installed with pip on the car (see README). -->
  <!-- torch, onnxruntime, onnx, rosbags, foxglove-sdk (optional: the foxglove_server node) -->

  <test_depend>python3-pytest</test_depend>
  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
