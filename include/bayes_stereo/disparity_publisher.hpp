#pragma once

#include <image_transport/image_transport.h>
#include <ros/ros.h>
#include <sensor_msgs/CameraInfo.h>
#include <std_msgs/Header.h>

#include <chrono>
#include <opencv2/core.hpp>
#include <string>

#include "bayes_stereo/node_options.hpp"
#include "bayes_stereo/runtime/estimator.hpp"
#include "bayes_stereo/runtime/viz.hpp"
#include "bayes_stereo/stereo_converter.hpp"

namespace bayes_stereo {

/// \brief One validated, converted stereo pair on its way from the callback to publish().
struct StereoFrame {
  std_msgs::Header header;  ///< the left image's
  cv::Mat left, right;      ///< CV_8UC1/3/4 as StereoConverter::toCoreImage gives them
  StereoGeometry geometry;
  sensor_msgs::CameraInfoConstPtr left_info;       ///< republished as depth/camera_info
  std::chrono::steady_clock::time_point received;  ///< arrival of the synchronised pair
};

/// \brief What the nodelet publishes for one frame, besides the estimate itself.
struct PublishContext {
  double scale = 1.0;     ///< input scale the estimate was computed at
  double queue_ms = 0.0;  ///< arrival -> start of the estimate, wall clock
  int max_disparity = 0;  ///< the model's D, px at network resolution
  std::string model_name;
  bool random_weights = false;
  /// "mc" or "propagation": the mode the estimate was computed in (core::uncertaintyModeName)
  std::string uncertainty_mode;
};

/// \brief The nodelet's outputs (topics in DisparityNodelet's doc): advertises them and turns one
/// core estimate into the messages of every output that has a subscriber (nothing is converted
/// for an output nobody listens to).
///
/// Threading: advertise() once, before any publish(); publish() from one thread (the nodelet's
/// worker: the adaptive viz ranges are its state); anySubscribers() from any thread.
class DisparityPublisher {
 public:
  /// Advertises every output on `nh` / `it` with an outgoing queue of `queue_size` messages;
  /// `cb` / `icb` run when a subscriber comes or goes.
  void advertise(ros::NodeHandle& nh, image_transport::ImageTransport& it, int queue_size,
                 const ros::SubscriberStatusCallback& cb,
                 const image_transport::SubscriberStatusCallback& icb);
  /// True while any output has a subscriber.
  bool anySubscribers() const;
  /// Publishes `e` (disparity px, variances px^2 at the frame's size) for `frame`. Returns the
  /// stamp -> publish latency (ms, ros::Time).
  double publish(const StereoFrame& frame, const core::StereoEstimate& e, const RuntimeOptions& rt,
                 const PublishContext& context);

 private:
  /// depth/image_rect, depth/variance, depth/image_rect_confident and depth/camera_info, for
  /// those with subscribers.
  void publishDepth(const StereoFrame& frame, const core::StereoEstimate& e,
                    const stereo_msgs::DisparityImage& disparity, const DisparityRange& range,
                    const RuntimeOptions& rt);
  /// The colour-mapped views and the 2x2 overview (viz/*), for those with subscribers.
  void publishViz(const StereoFrame& frame, const core::StereoEstimate& e,
                  const stereo_msgs::DisparityImage& disparity, const DisparityRange& range,
                  const RuntimeOptions& rt);

  ros::Publisher disparity_, confident_, bundle_, points_;
  image_transport::Publisher aleatoric_, epistemic_, variance_;
  image_transport::Publisher viz_disparity_, viz_aleatoric_, viz_epistemic_, viz_overview_;
  /// REP-118: depth/image_rect, depth/variance, depth/image_rect_confident beside
  /// depth/camera_info (the left camera's, with the depth image's header).
  image_transport::Publisher depth_, depth_variance_, depth_confident_;
  ros::Publisher depth_info_;

  // Adaptive viz ranges (viz_auto_range), publish() thread only.
  // The sigmas are heavy-tailed (occlusions, out-of-range near objects): their top 10% would
  // compress everything else into the darkest colours, so they saturate instead. (At 95% an
  // early model's EuRoC aleatoric map was nearly black: its occluded and too-near band at the
  // bottom of the frame is more than 5% of the pixels.)
  core::RunningRange range_disparity_{2.0, 98.0}, range_aleatoric_{1.0, 90.0},
      range_epistemic_{1.0, 90.0};
};

}  // namespace bayes_stereo
