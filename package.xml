<?xml version="1.0"?>
<package format="2">
  <name>bayes_stereo</name>
  <version>0.1.0</version>
  <description>
    Online stereo depth with uncertainty: a probabilistic GC-Net (Bayesian 2D/3D convolutions,
    aleatoric head, Monte-Carlo weight sampling) that publishes disparity plus aleatoric and
    epistemic variance images.
  </description>
  <maintainer email="dev@bayes-stereo.invalid">bayes_stereo developers</maintainer>
  <license>BSD</license>

  <buildtool_depend>catkin</buildtool_depend>

  <depend>roscpp</depend>
  <depend>nodelet</depend>
  <depend>image_transport</depend>
  <depend>cv_bridge</depend>
  <depend>image_geometry</depend>
  <depend>sensor_msgs</depend>
  <depend>stereo_msgs</depend>
  <depend>std_msgs</depend>
  <depend>std_srvs</depend>
  <depend>message_filters</depend>
  <depend>diagnostic_updater</depend>
  <depend>dynamic_reconfigure</depend>
  <depend>rosbag</depend>
  <depend>libtorch-dev</depend>
  <depend>libgloo-dev</depend>  <!-- c10d ProcessGroupGloo for data-parallel train -->
  <depend>libopencv-dev</depend>
  <depend>eigen</depend>
  <depend>nlohmann-json-dev</depend>
  <depend>libopenblas-dev</depend>
  <build_depend>message_generation</build_depend>
  <exec_depend>message_runtime</exec_depend>
  <exec_depend>image_proc</exec_depend>  <!-- launch/bayes_stereo_raw.launch rectifies with it -->
  <exec_depend>rviz</exec_depend>
  <test_depend>rostest</test_depend>
  <test_depend>depth_image_proc</test_depend>  <!-- test/ros/ros_user.test: a cloud of depth/image_rect -->
  <test_depend>gtest</test_depend>

  <export>
    <nodelet plugin="${prefix}/nodelet_plugins.xml"/>
  </export>
</package>
