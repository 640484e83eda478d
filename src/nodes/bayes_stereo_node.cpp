// bayes_stereo_node: the bayes_stereo/disparity nodelet loaded in-process (as stereo_image_proc's
// node does), for users who do not run a nodelet manager. Exits 1 when the nodelet cannot start
// (bad parameter, missing or corrupt model): the nodelet has logged the reason as FATAL.
#include <nodelet/loader.h>
#include <ros/ros.h>

#include "bayes_stereo/runtime/cpu_runtime.hpp"
#include "bayes_stereo/runtime/stereo_model.hpp"

int main(int argc, char** argv) {
  ros::init(argc, argv, "bayes_stereo");
  // This process is the nodelet's alone: the process-wide CPU settings are ours to make. Per-thread
  // malloc arenas: with one, the ROS threads' messages fragment the workers' heap (RSS growth,
  // cpu_runtime.hpp).
  bayes_stereo::core::configureCpuRuntime(/*single_arena=*/false);
  nodelet::Loader manager(false);  // no manager services: just this one nodelet
  const nodelet::M_string remappings(ros::names::getRemappings());
  const nodelet::V_string my_argv(argv + 1, argv + argc);
  if (!manager.load(ros::this_node::getName(), "bayes_stereo/disparity", remappings, my_argv)) {
    ROS_FATAL("bayes_stereo_node: the bayes_stereo/disparity nodelet failed to start (see above)");
    return 1;
  }
  ros::spin();
  return 0;
}
