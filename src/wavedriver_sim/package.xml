<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>wavedriver_sim</name>
  <version>0.1.0</version>
  <description>WaveDriver environment physics (disturbances, photometry, LGS spacecraft, PSDs), telescope/spacecraft/recorder nodes, launcher and CLI.</description>
  <maintainer email="wavedriver-dev@example.org">WaveDriver developers</maintainer>
  <license>Apache-2.0</license>

  <!-- rclpy.experimental.EventsExecutor: in Jazzy from rclpy 7.1.4 (backport ros2/rclpy#1435) -->
  <depend version_gte="7.1.4">rclpy</depend>
  <depend>std_msgs</depend>
  <depend>geometry_msgs</depend>
  <depend>rosgraph_msgs</depend>
  <depend>diagnostic_msgs</depend>
  <depend>rcl_interfaces</depend>
  <depend>lifecycle_msgs</depend>
  <depend>wavedriver_msgs</depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-ruamel.yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <!-- pip-only (no system package; setup.py install_requires): rosbags, mcap, zstandard, foxglove-sdk,
       dask, distributed.  rosbags also has the rosdep pip key below.  aotpy (the AOT export) is an optional
       extra (setup.py extras_require "aot"; no rosdep key). -->
  <exec_depend>python3-rosbags-pip</exec_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
