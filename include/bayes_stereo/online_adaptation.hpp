#pragma once

#include <diagnostic_updater/DiagnosticStatusWrapper.h>
#include <ros/node_handle.h>
#include <ros/service_server.h>
#include <std_srvs/Trigger.h>

#include <memory>
#include <opencv2/core.hpp>
#include <string>

#include "bayes_stereo/node_options.hpp"
#include "bayes_stereo/runtime/adaptation_lane.hpp"
#include "bayes_stereo/runtime/online_adapter.hpp"
#include "bayes_stereo/runtime/stereo_model.hpp"

namespace bayes_stereo {

/// \brief The nodelet's online adaptation (parameter online_adaptation): the core's adapter and
/// its background lane, the ~save_adapted_model and ~reset_adaptation services (std_srvs/Trigger)
/// and its diagnostics. The inference lanes call updateLane() before and frameProcessed() after
/// each frame: a lane changes weights only between two of its frames.
/// Thread-safe: every method may run on any thread (the core classes are).
class OnlineAdaptation {
 public:
  /// Builds the adapter from the network of `spec` (as the lanes loaded it) and starts its lane
  /// (one thread); with options.adapted_model_path set and present, resumes from it
  /// (core::ModelLoadError when it does not fit the model: fatal at start-up).
  OnlineAdaptation(ros::NodeHandle& private_nh, const std::string& spec,
                   const NodeOptions& options);
  /// Before a lane's frame: `model` takes the published weights when they are newer than
  /// `version` (the lane's, updated).
  void updateLane(core::StereoModel& model, long long& version) const;
  /// After a lane's frame: offers the pair at the network's input size (`scale` of the frame;
  /// CV_8UC1/3/4 as the lanes get them) and counts the frame.
  void frameProcessed(const cv::Mat& left, const cv::Mat& right, double scale);
  /// Steps, loss, swaps, rollbacks, refused frames and the share of CPU time spent.
  void diagnose(diagnostic_updater::DiagnosticStatusWrapper& stat) const;
  /// One line for the log at shutdown: "online adaptation: S steps, ... frames accepted of ...".
  std::string summary() const;
  /// The resolved save/resume path ("" = none).
  const std::string& path() const { return path_; }

 private:
  bool save(std_srvs::Trigger::Request& req, std_srvs::Trigger::Response& res);
  bool reset(std_srvs::Trigger::Request& req, std_srvs::Trigger::Response& res);

  std::shared_ptr<core::OnlineAdapter> adapter_;
  std::unique_ptr<core::AdaptationLane> lane_;
  std::string path_;
  ros::ServiceServer save_service_, reset_service_;
};

}  // namespace bayes_stereo
