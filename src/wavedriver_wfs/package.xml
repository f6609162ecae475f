<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>wavedriver_wfs</name>
  <version>0.1.0</version>
  <description>WaveDriver wavefront sensors on hcipy (ZWFS, pupil-chopping, Mach-Zehnder, photonic lantern), reconstructors, noise studies, WFS nodes.</description>
  <maintainer email="wavedriver-dev@example.org">WaveDriver developers</maintainer>
  <license>Apache-2.0</license>

  <!-- rclpy.experimental.EventsExecutor: in Jazzy from rclpy 7.1.4 (backport ros2/rclpy#1435) -->
  <depend version_gte="7.1.4">rclpy</depend>
  <depend>sensor_msgs</depend>
  <depend>lifecycle_msgs</depend>
  <depend>wavedriver_msgs</depend>
  <depend>wavedriver_sim</depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <!-- pip-only (no rosdep key; setup.py install_requires): hcipy -->
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
