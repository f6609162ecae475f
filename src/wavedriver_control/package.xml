<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>wavedriver_control</name>
  <version>0.1.0</version>
  <description>WaveDriver control: 1D error budget, requirement limits, GUI, controllers (integrator, LQG, NN), loop nodes.</description>
  <maintainer email="wavedriver-dev@example.org">WaveDriver developers</maintainer>
  <license>Apache-2.0</license>

  <!-- rclpy.experimental.EventsExecutor: in Jazzy from rclpy 7.1.4 (backport ros2/rclpy#1435) -->
  <depend version_gte="7.1.4">rclpy</depend>
  <depend>lifecycle_msgs</depend>
  <depend>wavedriver_msgs</depend>
  <depend>wavedriver_sim</depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tornado</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <!-- python-control: pip (rosdep pip key; also setup.py install_requires).  The NN controller needs
       PyTorch, an optional extra (setup.py extras_require "nn", rosdep key python3-torch). -->
  <exec_depend>python-control-pip</exec_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
