#pragma once

#include <bayes_stereo/BayesStereoConfig.h>
#include <diagnostic_updater/diagnostic_updater.h>
#include <dynamic_reconfigure/server.h>
#include <image_transport/image_transport.h>
#include <image_transport/subscriber_filter.h>
#include <message_filters/subscriber.h>
#include <message_filters/sync_policies/approximate_time.h>
#include <message_filters/sync_policies/exact_time.h>
#include <message_filters/synchronizer.h>
#include <nodelet/nodelet.h>
#include <ros/ros.h>
#include <sensor_msgs/CameraInfo.h>
#include <sensor_msgs/Image.h>

#include <atomic>
#include <boost/thread/recursive_mutex.hpp>
#include <chrono>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

#include "bayes_stereo/disparity_publisher.hpp"
#include "bayes_stereo/node_options.hpp"
#include "bayes_stereo/nodelet_diagnostics.hpp"
#include "bayes_stereo/online_adaptation.hpp"
#include "bayes_stereo/runtime/estimator.hpp"
#include "bayes_stereo/runtime/frame_time_log.hpp"
#include "bayes_stereo/runtime/frame_time_model.hpp"
#include "bayes_stereo/runtime/input_accounting.hpp"
#include "bayes_stereo/runtime/log_throttle.hpp"
#include "bayes_stereo/runtime/ordered_lanes.hpp"
#include "bayes_stereo/runtime/stereo_model.hpp"
#include "bayes_stereo/stereo_converter.hpp"

namespace bayes_stereo {

/// \brief `bayes_stereo/disparity`: synchronised rectified stereo in; mean disparity, aleatoric
/// and epistemic variance (px^2), a bundled DisparityUncertainty, a confident disparity, an
/// organised cloud with sigma_d / sigma_z and colour-mapped views out.
///
/// Topics are relative to the node's namespace, as stereo_image_proc: inputs
/// `left/image_rect_color` or `left/image_rect` and the right ones (image_topic; image_transport,
/// ~image_transport hint), `left/camera_info`, `right/camera_info`; outputs `disparity`,
/// `aleatoric_variance`, `epistemic_variance`, `variance`, `disparity_uncertainty`,
/// `disparity_confident`, `depth/image_rect` (REP-118 32FC1 m, NaN invalid), `depth/variance`
/// (32FC1 m^2), `depth/image_rect_confident`, `depth/camera_info`, `points2`, `viz/disparity`,
/// `viz/aleatoric_std`, `viz/epistemic_std`,
/// `viz/overview` (the left image and the three colour maps in one 2x2 picture). Inputs are
/// subscribed only while an output has a subscriber. Parameters: NodeOptions (config/default.yaml);
/// dynamic_reconfigure: RuntimeOptions.
///
/// Threading: the synchroniser callback (nodelet callback queue) converts and validates, then
/// submits the frame to a core::OrderedLanes pipeline (max_pending waiting; a newer frame
/// replaces the oldest waiting one). Its frames_in_flight lanes (default 1) take frames in
/// arrival order; each lane has its own model copy and core estimator (num_workers x
/// threads_per_worker threads); the pipeline publishes each frame only after every earlier one
/// was published or dropped, so outputs keep the arrival order. core::InputAccounting counts
/// every frame (and those lost upstream) once. No exception leaves a callback: a bad frame is
/// logged (throttled per distinct problem) and counted as dropped with its reason.
class DisparityNodelet : public nodelet::Nodelet {
 public:
  DisparityNodelet();
  /// Stops the subscriptions and the worker (the frame being processed finishes), counts queued
  /// frames as dropped (shutdown) and logs the final counters.
  ~DisparityNodelet() override;

 private:
  using Image = sensor_msgs::Image;
  using CameraInfo = sensor_msgs::CameraInfo;
  using ExactPolicy =
      message_filters::sync_policies::ExactTime<Image, CameraInfo, Image, CameraInfo>;
  using ApproximatePolicy =
      message_filters::sync_policies::ApproximateTime<Image, CameraInfo, Image, CameraInfo>;
  using Clock = std::chrono::steady_clock;

  /// One validated, converted pair waiting for the worker.
  using Frame = StereoFrame;

  void onInit() override;
  void init();  // throws core::Error / std::exception; onInit turns it into a fatal message
  /// One model copy per lane (frames_in_flight), checked by a warm-up pass; logs the model.
  void loadLanes(const std::string& spec);
  /// The dynamic_reconfigure server (from the validated parameters) and the diagnostics timer.
  void startReconfigureAndDiagnostics();
  /// The input filters' callbacks: per-image stamps and seq, then the synchroniser.
  void setUpSynchroniser();
  /// One full frame (T samples, every worker) per lane on a synthetic pair of the pixel budget's
  /// size, so that the workers' buffers and malloc arenas exist before the first input. Before
  /// the lanes' threads start.
  void warmUpPipeline();
  /// Fits a frame-time model (core::measureFrameTimeModel: the pair and its half size) in each
  /// mode the model has (warm_): the base of frameSizeLog()'s estimate.
  void timeWarmFrames(const cv::Mat& left, const cv::Mat& right, const core::SamplerOptions& so);
  void connectCb();
  /// image_topic auto: whether left/image_rect_color (as remapped) is advertised on the master.
  bool colourAdvertised() const;
  /// Subscribes left/`topic` and right/`topic` (caller holds connect_mutex_).
  void subscribeImages(const std::string& topic);
  /// image_topic auto, once a second while on the mono images: moves to the colour images once
  /// they are advertised (the master is asked outside connect_mutex_).
  void recheckImageTopic();
  void imageCb(const sensor_msgs::ImageConstPtr& l_image,
               const sensor_msgs::CameraInfoConstPtr& l_info,
               const sensor_msgs::ImageConstPtr& r_image,
               const sensor_msgs::CameraInfoConstPtr& r_info);
  /// ExactTime gave up on an incomplete set (a message lost in transport or a stamp mismatch).
  void dropCb(const sensor_msgs::ImageConstPtr& l_image,
              const sensor_msgs::CameraInfoConstPtr& l_info,
              const sensor_msgs::ImageConstPtr& r_image,
              const sensor_msgs::CameraInfoConstPtr& r_info);
  /// Every image as it arrives, before synchronisation (registered before the synchroniser, so
  /// it runs first): the newest stamp of each side, so that a set the synchroniser gives up on
  /// can say how far apart the two streams are; and, for the left stream, header.seq gaps:
  /// frames that never reached the node are counted as lost_upstream (input_).
  void stampCb(bool left, const sensor_msgs::ImageConstPtr& image);
  /// " (the newest right/image_rect is +1.000 s from this stamp)" or "" when unknown.
  std::string skewNote(bool left_missing, const ros::Time& stamp);
  /// One frame at a time, with its own model copy and estimator: lane i of pipeline_ uses
  /// lanes_[i] only.
  struct Lane {
    std::shared_ptr<core::StereoModel> model;
    std::unique_ptr<core::StereoEstimator> estimator;
    double estimator_scale = 0.0;
    long long weights_version = 0;  // of the online adaptation's weights the model holds
  };
  /// A frame's estimate and what its publication needs, from its lane to its turn.
  struct Estimated {
    core::StereoEstimate estimate;
    RuntimeOptions rt;          // the runtime options it was estimated under
    PublishContext context;     // publish_context_ with this frame's scale, queue time and mode
    bool timing_frame = false;  // the first input size's timed frame (time_log_)
  };
  using Pipeline = core::OrderedLanes<Frame, Estimated>;
  /// A lane estimator's sampler options under `rt` for pairs scaled by `scale` (scaleFor()).
  core::SamplerOptions laneOptions(const RuntimeOptions& rt, double scale) const;
  /// The pipeline's parallel stage: estimates `frame` on lane `lane` (throws on failure; the
  /// pipeline counts the frame as estimate_failed).
  Estimated estimate(std::size_t lane, Frame& frame);
  /// The pipeline's in-turn stage (arrival order): publishes `frame`'s outputs and records it.
  void publish(const Frame& frame, const Estimated& estimated);
  void configCb(BayesStereoConfig& config, uint32_t level);
  void diagnose(diagnostic_updater::DiagnosticStatusWrapper& stat);
  void logDropped(core::DropReason reason, const std::string& what);
  /// Hands an estimated frame to the online adaptation (a failure there loses nothing else).
  void offerToAdaptation(const Frame& frame, double scale);

  NodeOptions options_;  // immutable after init() except runtime (see runtime_)
  std::shared_ptr<core::StereoModel> model_;  // lane 0's: the model's metadata and options
  std::string model_name_;

  std::mutex runtime_mutex_;
  RuntimeOptions runtime_;  // guarded by runtime_mutex_; read by the lanes at each frame

  core::InputAccounting input_;  // thread-safe: every frame counted once (input_.counters())
  // online_adaptation: made in init() before the pipeline, which uses it; thread-safe.
  std::unique_ptr<OnlineAdaptation> adaptation_;
  std::vector<std::unique_ptr<Lane>> lanes_;  // frames_in_flight of them; made in init()
  std::unique_ptr<Pipeline> pipeline_;        // made in init(), lanes started last; thread-safe

  // Wiring. connect_mutex_ guards the subscribe/unsubscribe state and the publishers' creation.
  std::mutex connect_mutex_;
  std::atomic<bool> subscribed_{false};  // written under connect_mutex_, read anywhere
  std::shared_ptr<image_transport::ImageTransport> it_;
  image_transport::SubscriberFilter sub_l_image_, sub_r_image_;
  message_filters::Subscriber<CameraInfo> sub_l_info_, sub_r_info_;
  std::shared_ptr<message_filters::Synchronizer<ExactPolicy>> exact_sync_;
  std::shared_ptr<message_filters::Synchronizer<ApproximatePolicy>> approximate_sync_;
  DisparityPublisher publisher_;    // advertised under connect_mutex_; publish() in turn only
  PublishContext publish_context_;  // set in init(), read-only after; each frame copies it

  // The warm-up frames' time models, the base of the frame-time estimate logged for each new
  // input size (written in init() before the workers start, read-only after; empty: not timed).
  WarmTimings warm_;

  core::FrameTimeLog time_log_;  // thread-safe: each input size's start-up and measured times

  boost::recursive_mutex reconfigure_mutex_;  // the server's; updateConfig() locks it itself
  std::shared_ptr<dynamic_reconfigure::Server<BayesStereoConfig>> reconfigure_;
  std::shared_ptr<diagnostic_updater::Updater> updater_;
  ros::WallTimer diagnostic_timer_;
  ros::WallTimer image_topic_timer_;
  std::string image_topic_;  // guarded by connect_mutex_: the image topic subscribed last

  NodeletDiagnostics diagnostics_;  // thread-safe
  core::LogThrottle log_throttle_;  // thread-safe: error logs, one per problem per error_throttle
};

}  // namespace bayes_stereo
