<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>handtrack_ros</name>
  <version>0.1.0</version>
  <description>
    Real-time hand motion tracking from finger-mounted IMUs for closed-loop functional
    electrical stimulation: 23-DoF biomechanical hand model, dual-quaternion kinematics,
    per-segment VQF sensor fusion, initial-pose alignment, joint constraints, methods
    B, M1, M2 (Salchow-Hoemmen et al., Sensors 2019) and the drift-free M3.
  </description>
  <maintainer email="handtrack@example.org">handtrack_ros developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <!-- TF of publish_tf (nodes/tf_out.py; imported only when it is set) -->
  <exec_depend>tf2_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-serial</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- pip-only dependencies (no rosdep key): vqf (orientation filter, C++ core),
       rosbags (rosbag2 mcap/sqlite3 reading and writing). Install them with
       `pip install vqf==2.1.2 'rosbags>=0.11.0,<0.12'` on a ROS install; see README. -->

  <!-- optional C extension (handtrack_ros/core/_fastframe.c): the Python headers -->
  <build_depend>python3-dev</build_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
