# ROS layer (included by CMakeLists.txt after the core targets): the disparity nodelet and its
# standalone node, the rosbag tools, and the rostest gtest nodes. Never includes LibTorch headers.

# ros::package::getPath (resolves the package-relative default model) lives in roslib.
find_library(BAYES_STEREO_ROSLIB roslib REQUIRED)

set(BAYES_ROS_INCLUDES ${CMAKE_CURRENT_SOURCE_DIR}/include ${CATKIN_DEVEL_PREFIX}/include
    ${catkin_INCLUDE_DIRS})
set(BAYES_BIN_DIR ${CATKIN_DEVEL_PREFIX}/${CATKIN_PACKAGE_BIN_DESTINATION})

# The nodelet library (plugin `bayes_stereo/disparity`, see nodelet_plugins.xml).
file(GLOB ROS_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/ros/*.cpp)
add_library(bayes_stereo_ros SHARED ${ROS_SOURCES})
target_include_directories(bayes_stereo_ros PUBLIC ${BAYES_ROS_INCLUDES})
target_link_libraries(bayes_stereo_ros bayes_stereo_runtime ${catkin_LIBRARIES} ${BAYES_STEREO_ROSLIB})
target_compile_options(bayes_stereo_ros PRIVATE ${BAYES_WARNINGS})
add_dependencies(bayes_stereo_ros ${PROJECT_NAME}_generate_messages_cpp ${PROJECT_NAME}_gencfg)
set_target_properties(bayes_stereo_ros PROPERTIES
  LIBRARY_OUTPUT_DIRECTORY ${CATKIN_DEVEL_PREFIX}/${CATKIN_PACKAGE_LIB_DESTINATION})

# bayes_stereo_node: the nodelet loaded in-process (needs only nodelet at link time).
add_executable(bayes_stereo_node src/nodes/bayes_stereo_node.cpp)
target_include_directories(bayes_stereo_node PRIVATE ${catkin_INCLUDE_DIRS})
target_link_libraries(bayes_stereo_node bayes_stereo_runtime ${catkin_LIBRARIES})  # configureCpuRuntime
target_compile_options(bayes_stereo_node PRIVATE ${BAYES_WARNINGS})
add_dependencies(bayes_stereo_node bayes_stereo_ros)  # the plugin it loads
set_target_properties(bayes_stereo_node PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${BAYES_BIN_DIR})

# What the robot runs links the runtime library only: refuse the lab (training, data, plots) in
# the nodelet's or the node's link line, directly or through the runtime.
foreach(target bayes_stereo_ros bayes_stereo_node bayes_stereo_runtime)
  get_target_property(links ${target} LINK_LIBRARIES)
  if("bayes_stereo_lab" IN_LIST links)
    message(FATAL_ERROR "${target} links bayes_stereo_lab: the node must run on bayes_stereo_runtime")
  endif()
endforeach()

# Tools: rosbag writing (make_bag, from the lab's synthetic sequences), the demo report, bag pairs.
add_library(bayes_stereo_ros_tools STATIC src/ros_tools/bag_writer.cpp
  src/ros_tools/bag_reader.cpp)
target_include_directories(bayes_stereo_ros_tools PUBLIC ${BAYES_ROS_INCLUDES}
  ${CMAKE_CURRENT_SOURCE_DIR}/src/ros_tools)
target_link_libraries(bayes_stereo_ros_tools PUBLIC bayes_stereo_lab ${catkin_LIBRARIES})
target_compile_options(bayes_stereo_ros_tools PRIVATE ${BAYES_WARNINGS} -fPIC)
foreach(tool make_bag demo_report bag_pairs)
  add_executable(bayes_stereo_${tool} src/ros_tools/${tool}.cpp)
  target_link_libraries(bayes_stereo_${tool} bayes_stereo_ros_tools bayes_stereo_ros)
  target_compile_options(bayes_stereo_${tool} PRIVATE ${BAYES_WARNINGS})
  add_dependencies(bayes_stereo_${tool} ${PROJECT_NAME}_generate_messages_cpp)
  set_target_properties(bayes_stereo_${tool} PROPERTIES OUTPUT_NAME ${tool}
    RUNTIME_OUTPUT_DIRECTORY ${BAYES_BIN_DIR})
  install(TARGETS bayes_stereo_${tool} RUNTIME DESTINATION ${CATKIN_PACKAGE_BIN_DESTINATION})
endforeach()

install(TARGETS bayes_stereo_ros LIBRARY DESTINATION ${CATKIN_PACKAGE_LIB_DESTINATION})
install(TARGETS bayes_stereo_node RUNTIME DESTINATION ${CATKIN_PACKAGE_BIN_DESTINATION})
install(FILES nodelet_plugins.xml DESTINATION ${CATKIN_PACKAGE_SHARE_DESTINATION})

# rostest gtest nodes (test/ros/<name>_test.cpp, run by test/ros/*.test). Built with the package
# (not EXCLUDE_FROM_ALL) because scripts/test.sh runs rostest right after catkin_make.
if(CATKIN_ENABLE_TESTING)
  find_package(GTest REQUIRED)
  file(GLOB ROS_TEST_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/test/ros/*_test.cpp)
  foreach(src ${ROS_TEST_SOURCES})
    get_filename_component(name ${src} NAME_WE)
    add_executable(bayes_stereo_${name} ${src})
    target_link_libraries(bayes_stereo_${name} bayes_stereo_ros bayes_stereo_ros_tools
      GTest::gtest)
    target_compile_options(bayes_stereo_${name} PRIVATE ${BAYES_WARNINGS})
    target_compile_definitions(bayes_stereo_${name} PRIVATE
      BAYES_STEREO_SOURCE_DIR="${CMAKE_CURRENT_SOURCE_DIR}"
      BAYES_STEREO_BIN_DIR="${BAYES_BIN_DIR}")
    add_dependencies(bayes_stereo_${name} bayes_stereo_node)
    set_target_properties(bayes_stereo_${name} PROPERTIES OUTPUT_NAME ${name}
      RUNTIME_OUTPUT_DIRECTORY ${BAYES_BIN_DIR})
  endforeach()
endif()

# adapt reads rosbags directly (--bag) with the ROS tools' bag reader.
target_link_libraries(bayes_stereo_adapt bayes_stereo_ros_tools)
