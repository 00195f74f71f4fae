<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>agent_node</name>
  <version>0.1.0</version>
  <description>The ctrlz trainer node: TD3, DDPG and REINFORCE on Gymnasium MuJoCo, with evaluation, checkpoints and revert.</description>
  <maintainer email="dev@ctrlz.invalid">ctrlz developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>ctrlz_msgs_py</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-torch</exec_depend>
  <exec_depend>python3-gymnasium-pip</exec_depend>
  <exec_depend>python3-mujoco-pip</exec_depend>
  <!-- only for the launch files; supervised_training.launch.py also starts a supervisor, and
       says so when ctrlz_ros is not installed: agent_node does not depend on ctrlz_ros -->
  <exec_depend>ros2launch</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
