<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>formation_ros</name>
  <version>0.1.0</version>
  <description>
    Leader-follower formation control of a convoy of Khepera robots from OptiTrack
    positions only, with an attitude observer and a state-dependent delay
    (Hirata-Acosta et al., Applied Sciences 11(12):5639, 2021).
  </description>
  <maintainer email="maintainers@users.noreply.formationros.example">formation_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- The bag tools read and write bags with the pure-Python rosbags and mcap
       libraries, which have no Debian/Ubuntu package. rosdep installs them with pip
       through these rosdistro keys (test/test_package_xml.py names their source):
       python3-rosbags-pip (rosbags), mcap-ros2-support (mcap-ros2-support, which pulls
       in mcap). By hand: `pip install rosbags mcap mcap-ros2-support`. -->
  <exec_depend>python3-rosbags-pip</exec_depend>
  <exec_depend>mcap-ros2-support</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <test_depend>python3-pytest-timeout</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
