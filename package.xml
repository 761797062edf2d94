<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>bevrender_ros</name>
  <version>0.1.0</version>
  <description>
    GNSS-free localization of an off-road ground vehicle: a small neural network (BEVRender) renders a
    bird's-eye view from three cameras and VIO, and normalized cross-correlation against a
    georeferenced aerial map turns it into a pose fix for the state estimator.
  </description>
  <maintainer email="bevrender-ros@example.org">bevrender_ros developers</maintainer>
  <license>MIT</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-pyproj</exec_depend>
  <exec_depend>python3-tifffile</exec_depend>
  <exec_depend>python3-rasterio</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-pil</exec_depend>
  <!-- torch==2.13.0 (CPU) and rosbags have no reliable rosdep keys: install them with pip
       (requirements.txt); see README "Installing on a ROS 2 Jazzy machine". -->

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
