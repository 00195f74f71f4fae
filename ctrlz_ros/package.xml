<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ctrlz_ros</name>
  <version>0.1.0</version>
  <description>The ctrlz supervisor: continual-improvement test over checkpoints and the revert call.</description>
  <maintainer email="dev@ctrlz.invalid">ctrlz developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>ctrlz_msgs_py</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <!-- the `ctrlz record` subcommand writes MCAP (pip packages, pulled in by this key) -->
  <exec_depend>mcap-ros2-support</exec_depend>
  <!-- only for launch/supervisor.launch.py -->
  <exec_depend>ros2launch</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
