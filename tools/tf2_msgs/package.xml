<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<!-- tf2_msgs reduced to tf2_msgs/msg/TFMessage, the one type that /tf and /tf_static carry.
     Origin: ros2/geometry2, tf2_msgs/ (package.xml, msg/TFMessage.msg; BSD licence). Built by
     tools/build_tf2_msgs.sh because tf2_msgs has no wheel on the package index. -->
<package format="3">
  <name>tf2_msgs</name>
  <version>0.36.0</version>
  <description>tf2_msgs/msg/TFMessage (the message of /tf and /tf_static) only</description>
  <maintainer email="monet_ros@example.com">monet_ros</maintainer>
  <license>BSD</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>

  <depend>builtin_interfaces</depend>
  <depend>geometry_msgs</depend>

  <exec_depend>rosidl_default_runtime</exec_depend>

  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
