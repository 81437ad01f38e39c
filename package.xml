<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ocra_torch</name>
  <version>0.1.0</version>
  <description>OCRA human-to-robot arm retargeting in PyTorch: camera tracker, hardware and simulation control nodes, fake skeleton publisher, rerun visualiser.</description>
  <maintainer email="ocra-torch@example.com">ocra-torch developers</maintainer>
  <license>BSD-3-Clause</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>control_msgs</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ament_index_python</exec_depend>  <!-- the launch files find config/ with it -->
  <!-- Python dependencies (torch, pytorch-kinematics, mediapipe, rerun-sdk, ...) are pip packages:
       pip install 'ocra-torch[camera,viz]' in the environment that runs the nodes (docs/ros.md). -->

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
