<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>tf2_msgs</name>
  <version>0.36.0</version>
  <description>Fallback for machines whose ROS 2 comes from PyPI wheels, which lack tf2_msgs:
    only TFMessage, with the definition of the system package, so it is wire-identical to it.
    A full ROS 2 install has the real package; colcon ignores this one (COLCON_IGNORE).</description>
  <maintainer email="team@s2l-slam.org">S2L-SLAM team</maintainer>
  <license>BSD-3-Clause</license>
  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>
  <depend>geometry_msgs</depend>
  <depend>builtin_interfaces</depend>
  <exec_depend>rosidl_default_runtime</exec_depend>
  <member_of_group>rosidl_interface_packages</member_of_group>
  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
