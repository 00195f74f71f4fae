<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ctrlz_msgs_py</name>
  <version>0.1.0</version>
  <description>The ctrlz wire contract over standard ROS 2 interfaces: names, QoS profiles, records and message conversions.</description>
  <maintainer email="dev@ctrlz.invalid">ctrlz developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- safetensors has no rosdep key (neither apt nor -pip): `pip install safetensors`, as
       requirements.txt does; see the README's "Packaging" section. -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
