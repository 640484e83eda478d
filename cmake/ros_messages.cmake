# ROS layer: messages and dynamic_reconfigure (included by CMakeLists.txt before catkin_package()).
add_message_files(DIRECTORY msg FILES DisparityUncertainty.msg)
generate_messages(DEPENDENCIES std_msgs sensor_msgs stereo_msgs)
generate_dynamic_reconfigure_options(cfg/BayesStereo.cfg)
