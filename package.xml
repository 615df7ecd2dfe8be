<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>delaystab_ros</name>
  <version>0.1.0</version>
  <description>
    Delay effects on the discontinuous (sign-switching) stabilization of the
    nonholonomic (Brockett) integrator and its so(n) generalization, as a ROS 2
    node graph: plant, controller, delay relay and monitor, with a deterministic
    sim-clock lockstep mode and a real-latency wall mode.
  </description>
  <maintainer email="delaystab@example.com">delaystab_ros developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>domain_coordinator</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- core/dde_kernel.py: the reference engine's compiled pass (optional at run time:
       without numba the engine runs its numpy path) -->
  <exec_depend>python3-numba</exec_depend>
  <!-- launch/*.launch.py: `ros2 launch delaystab_ros graph.launch.py` -->
  <exec_depend>ros2launch</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ament_index_python</exec_depend>

  <!-- bag_recorder also needs the `rosbags` library, which has no rosdep key:
       `pip install rosbags` (the venv install of requirements.txt has it).
       `distributed` (dask) is optional, imported only for `- -scheduler ADDRESS`:
       python3-distributed on apt, no rosdep key. -->
  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
