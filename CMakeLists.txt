cmake_minimum_required(VERSION 3.16)
project(bayes_stereo CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

find_package(Torch REQUIRED)
find_package(OpenCV 4 REQUIRED COMPONENTS core imgproc imgcodecs calib3d)
find_package(Eigen3 REQUIRED)
find_package(nlohmann_json REQUIRED)
find_package(Threads REQUIRED)
# LibTorch's at::parallel_for is a header template: compiled without OpenMP (no _OPENMP) it runs
# its body on the calling thread, so every direct loop of the runtime (fast_ops, volume_conv,
# winograd_conv, ...) ran on one core whatever at::set_num_threads said. Torch's own kernels
# use libgomp already; this gives our loops the same thread pool (docs/history/2026-12-speed-log.md).
find_package(OpenMP REQUIRED COMPONENTS CXX)

# ---------------------------------------------------------------------------------------------
# ROS: catkin package declaration (the ROS layer section below adds messages/cfg/targets)
# ---------------------------------------------------------------------------------------------
find_package(catkin REQUIRED COMPONENTS
  roscpp nodelet image_transport cv_bridge sensor_msgs stereo_msgs message_filters
  image_geometry diagnostic_updater dynamic_reconfigure rosbag std_msgs std_srvs message_generation)

# ROS_LAYER_MESSAGES (messages and dynamic_reconfigure are declared here, before catkin_package)
include(cmake/ros_messages.cmake OPTIONAL)

catkin_package(
  INCLUDE_DIRS include
  LIBRARIES bayes_stereo_runtime bayes_stereo_lab
  CATKIN_DEPENDS roscpp nodelet image_transport cv_bridge sensor_msgs stereo_msgs message_filters
                 image_geometry diagnostic_updater dynamic_reconfigure std_msgs std_srvs message_runtime)

set(BAYES_WARNINGS -Wall -Wextra -Wpedantic)

# ---------------------------------------------------------------------------------------------
# The ROS-free core, two libraries (no catkin include directories: a #include <ros/...> in either
# must fail to compile):
#   bayes_stereo_runtime  src/runtime/  what the robot runs: model, Bayesian layers, fast ops,
#                                       estimator, checkpoint, CPU runtime settings
#   bayes_stereo_lab      src/lab/      what the lab uses: training, adaptation, data (generator,
#                                       readers), metrics, plots, colour maps, the CLI parser
# The node and the nodelet link the runtime only (checked below and by scripts/check_structure.py);
# the tools link both.
# ---------------------------------------------------------------------------------------------
function(bayes_core_library name folder)
  file(GLOB sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/${folder}/*.cpp)
  add_library(${name} SHARED ${sources})
  target_include_directories(${name} PUBLIC
    $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include> ${OpenCV_INCLUDE_DIRS})
  target_compile_options(${name} PRIVATE ${BAYES_WARNINGS})
  # No <target>_EXPORTS define, so tools and tests can reuse the PCH (flags must match).
  set_target_properties(${name} PROPERTIES DEFINE_SYMBOL ""
    LIBRARY_OUTPUT_DIRECTORY ${CATKIN_DEVEL_PREFIX}/${CATKIN_PACKAGE_LIB_DESTINATION})
  install(TARGETS ${name} LIBRARY DESTINATION ${CATKIN_PACKAGE_LIB_DESTINATION})
endfunction()

bayes_core_library(bayes_stereo_runtime runtime)
target_link_libraries(bayes_stereo_runtime PUBLIC ${TORCH_LIBRARIES} ${OpenCV_LIBS} Eigen3::Eigen
  nlohmann_json::nlohmann_json Threads::Threads OpenMP::OpenMP_CXX)
# torch/torch.h costs ~30 s per file here: compile it once.
target_precompile_headers(bayes_stereo_runtime PRIVATE <torch/torch.h>)

bayes_core_library(bayes_stereo_lab lab)
target_link_libraries(bayes_stereo_lab PUBLIC bayes_stereo_runtime)
# Data-parallel training (src/lab/distributed.cpp) uses c10d's ProcessGroupGloo, which LibTorch
# ships; its header needs Gloo's own (Debian: libgloo-dev).
find_library(GLOO_LIBRARY gloo REQUIRED)
target_link_libraries(bayes_stereo_lab PRIVATE ${GLOO_LIBRARY})
target_precompile_headers(bayes_stereo_lab REUSE_FROM bayes_stereo_runtime)
target_compile_options(bayes_stereo_lab PRIVATE -fPIC)  # same flags as the PCH

# Tools: one CLI per src/tools/*.cpp, linked to the runtime and the lab. Installed as `rosrun bayes_stereo X`.
file(GLOB TOOL_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/tools/*.cpp)
foreach(src ${TOOL_SOURCES})
  get_filename_component(name ${src} NAME_WE)
  add_executable(bayes_stereo_${name} ${src})
  target_link_libraries(bayes_stereo_${name} bayes_stereo_lab)
  target_compile_options(bayes_stereo_${name} PRIVATE ${BAYES_WARNINGS})
  target_precompile_headers(bayes_stereo_${name} REUSE_FROM bayes_stereo_runtime)
  target_compile_options(bayes_stereo_${name} PRIVATE -fPIC)  # same flags as the PCH
  set_target_properties(bayes_stereo_${name} PROPERTIES OUTPUT_NAME ${name}
    RUNTIME_OUTPUT_DIRECTORY ${CATKIN_DEVEL_PREFIX}/${CATKIN_PACKAGE_BIN_DESTINATION})
  install(TARGETS bayes_stereo_${name} RUNTIME DESTINATION ${CATKIN_PACKAGE_BIN_DESTINATION})
endforeach()

# ---------------------------------------------------------------------------------------------
# ROS layer (thin: converts messages and calls the core)
# ---------------------------------------------------------------------------------------------
include(cmake/ros_layer.cmake OPTIONAL)

# ---------------------------------------------------------------------------------------------
# Tests: test/core/*_test.cpp form one gtest binary (no roscore)
# ---------------------------------------------------------------------------------------------
find_package(GTest REQUIRED)
file(GLOB CORE_TEST_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/test/core/*_test.cpp)
if(CORE_TEST_SOURCES)
  add_executable(bayes_stereo_core_tests ${CORE_TEST_SOURCES})
  target_link_libraries(bayes_stereo_core_tests bayes_stereo_lab GTest::gtest GTest::gtest_main)
  target_compile_options(bayes_stereo_core_tests PRIVATE ${BAYES_WARNINGS})
  target_precompile_headers(bayes_stereo_core_tests REUSE_FROM bayes_stereo_runtime)
  target_compile_options(bayes_stereo_core_tests PRIVATE -fPIC)  # same flags as the PCH
  target_compile_definitions(bayes_stereo_core_tests PRIVATE
    BAYES_STEREO_SOURCE_DIR="${CMAKE_CURRENT_SOURCE_DIR}"
    BAYES_STEREO_TOOL_DIR="${CATKIN_DEVEL_PREFIX}/${CATKIN_PACKAGE_BIN_DESTINATION}")
  set_target_properties(bayes_stereo_core_tests PROPERTIES
    RUNTIME_OUTPUT_DIRECTORY ${CATKIN_DEVEL_PREFIX}/${CATKIN_PACKAGE_BIN_DESTINATION})
endif()

install(DIRECTORY include/ DESTINATION ${CATKIN_GLOBAL_INCLUDE_DESTINATION})
install(DIRECTORY config launch models rviz DESTINATION ${CATKIN_PACKAGE_SHARE_DESTINATION}
  OPTIONAL)

# Every test suite registered with catkin (catkin_make run_tests; scripts/test.sh calls it).
include(cmake/tests.cmake)
