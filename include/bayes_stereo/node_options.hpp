#pragma once

#include <cstdint>
#include <opencv2/core/types.hpp>
#include <optional>
#include <string>
#include <vector>

#include "bayes_stereo/runtime/estimator.hpp"
#include "bayes_stereo/runtime/frame_time_log.hpp"
#include "bayes_stereo/runtime/frame_time_model.hpp"

namespace ros {
class NodeHandle;
}  // namespace ros
namespace XmlRpc {
class XmlRpcValue;
}  // namespace XmlRpc

namespace bayes_stereo {

/// \brief The parameters that dynamic_reconfigure may change while running (applied from the next
/// frame). Plain data; part of NodeOptions.
struct RuntimeOptions {
  int num_samples = 8;                 ///< T >= 1 Monte-Carlo samples per frame
  double max_sigma = 2.0;              ///< px: disparity_confident drops pixels with sigma above
  bool viz_auto_range = true;          ///< viz/*: running-percentile ranges, not the fixed ones
  double viz_disparity_min = 0.0;      ///< px, >= 0
  double viz_disparity_max = 0.0;      ///< px, > min; 0 = the model's max disparity
  double viz_aleatoric_std_max = 4.0;  ///< px, > 0
  double viz_epistemic_std_max = 2.0;  ///< px, > 0
  /// "mc" (T Monte-Carlo samples) or "propagation" (one sampling-free pass, docs/propagation.md)
  std::string uncertainty_mode = "mc";

  /// Throws core::ConfigError naming the parameter and the value.
  void validate() const;
  bool operator==(const RuntimeOptions& o) const;
};

/// \brief Every parameter of the disparity nodelet / bayes_stereo_node (private namespace).
///
/// Defaults equal config/default.yaml (a unit test keeps them equal). Plain data, no ROS types:
/// fill it with loadNodeOptions() or by hand, then validate().
struct NodeOptions {
  std::string model =
      "models/fast_probabilistic_guided_window3.pt";  ///< path (absolute or package-relative) or
                                                      ///< random:<variant>:<preset>[:seed]
  int num_workers = 2;         ///< W >= 1 threads sharing one frame's samples
  int threads_per_worker = 1;  ///< intra-op threads per worker, >= 1
  /// Frames processed at once, in [1, 8]: each has its own copy of the model and its own
  /// num_workers x threads_per_worker threads; results are still published in arrival order.
  /// 2 (with num_workers 1) raises the throughput of a 2-core machine at the cost of latency.
  int frames_in_flight = 1;
  int seed = 0;  ///< base seed of the sample streams, >= 0
  /// Guided models (options().hints): "sgbm" (SGBM's confident pixels, as trained) or "none".
  std::string hints = "sgbm";
  /// MC draws: "independent" (T independent weight samples) or "antithetic" (pairs of mirrored
  /// samples; a less noisy mean, a noisier epistemic variance:
  /// docs/history/2026-12-accuracy-recipe.md, "hints in the leftmost columns").
  std::string mc_sampling = "independent";
  /// 3D convolutions in bfloat16 (core::setBf16Conv3dEnabled, at start-up): faster, ~0.07 px.
  bool bf16_3d = false;
  bool approximate_sync = false;  ///< ApproximateTime instead of ExactTime synchronisation
  /// The image topic under left/ and right/: "auto" (image_rect_color while it is advertised,
  /// else image_rect: the network was trained on colour and image_proc publishes both) or a
  /// topic name such as image_rect (letters, digits, '_' and inner '/').
  std::string image_topic = "auto";
  int queue_size = 5;  ///< synchroniser queue, messages, >= 1
  /// Outgoing queue of every output topic, messages, >= 1: when a subscriber's connection falls
  /// behind, roscpp drops the oldest queued message beyond this many.
  int publish_queue_size = 2;
  /// s, >= 0: under approximate_sync, a left/right set whose stamps differ by more is dropped
  /// (unsynchronised) instead of processed; 0 = no limit. Exact sync needs equal stamps anyway.
  double max_stamp_skew = 0.5;
  int max_pending = 1;       ///< frames waiting for the worker, >= 1 (newest replaces oldest)
  double input_scale = 1.0;  ///< (0, 1]: pair scale before the network
  /// px budget; larger pairs are scaled down to fit (0 = none)
  int max_input_pixels = core::kDefaultMaxInputPixels;
  /// How the outputs reach the input size: "joint_bilateral" (from the network's own output
  /// grid, guided by the full-size left image) or "bilinear" (as trained, then resized).
  std::string upsampling = "joint_bilateral";
  /// Head levels the inference soft-argmin averages around each pixel's most probable level;
  /// -1 = the checkpoint's (its softargmin_window), 0 = every level.
  int softargmin_window = -1;
  /// Fuse the upsampled maps with SGBM's left-right-checked disparity of the pair at its own
  /// size (core::fuseCheckedDisparity(): a gated Kalman update, measurement variance below).
  bool sgbm_fusion = true;
  double fusion_measurement_variance = 1.0;  ///< px^2 of SGBM's checked disparity, (0, 100]
  /// Online self-supervised adaptation (core::OnlineAdapter): a background lane adapts a copy
  /// of the weights to the frames it sees and the inference lanes take a version only when a
  /// guard on held-back frames finds it no worse. Off by default.
  bool online_adaptation = false;
  int adaptation_period = 4;  ///< frames per adaptation step, in [1, 1000000]
  /// Where ~save_adapted_model writes the adapted checkpoint ("" = the service refuses); read
  /// at start-up when present (the adaptation resumes from it). Absolute or package-relative.
  std::string adapted_model_path;
  double diagnostic_period = 1.0;  ///< s between diagnostics updates, > 0
  double error_throttle = 5.0;     ///< s: one log per distinct input problem per period, >= 0
  /// Tune malloc and OpenBLAS for the whole process at start-up (core::configureCpuRuntime).
  /// Off by default: in a shared nodelet manager it changes the other nodelets too. Set by the
  /// launch files (their process_wide_cpu_settings argument), not in config/default.yaml.
  bool process_wide_cpu_settings = false;
  RuntimeOptions runtime;  ///< the dynamic_reconfigure part

  /// Throws core::ConfigError naming the first bad parameter and its value.
  void validate() const;
  /// The core sampler options these imply (input_scale is decided per frame size, see scaleFor()).
  core::SamplerOptions samplerOptions() const;
  /// The image topic to subscribe under left/ and right/ (image_topic; under "auto",
  /// image_rect_color when `colour_advertised`, else image_rect).
  std::string imageTopicFor(bool colour_advertised) const;
  /// Scale the pair of `width` x `height` px gets: min(input_scale, sqrt(budget / pixels)).
  double scaleFor(int width, int height) const;
  /// Size of the pair the network sees (the core's rounding of width, height x scaleFor()).
  cv::Size networkSize(int width, int height) const;
  /// \brief Expected ms per frame of the default (`fast`) model at network size `net` with T
  /// samples on `workers` single-thread workers of the project's 2-core reference machine:
  /// ceil(T / workers) rounds of one forward, each kMsPerMegapixelForward ms per Mpx (the MC
  /// T = 8 frames of docs/benchmarks.md over their 4 rounds). Only when no warm-up timing
  /// exists; a guide for the startup log, not a promise.
  static double expectedFrameMs(const cv::Size& net, int samples, int workers);
  /// ms of one `fast` forward per network megapixel on one core of the reference machine.
  static constexpr double kMsPerMegapixelForward = 340.0;
};

/// \brief Reads NodeOptions from `private_nh` (absent parameters keep their defaults), then
/// validates. Throws core::ConfigError for a parameter of the wrong type or value. Warns (does
/// not fail) about unknown parameters in the namespace, which are usually typos.
NodeOptions loadNodeOptions(const ros::NodeHandle& private_nh);

/// \brief The part of loadNodeOptions() that needs no ROS master: NodeOptions from `params`, the
/// private namespace's parameters as one struct (absent keys keep their defaults; not a struct:
/// all defaults). Does not validate. Throws core::ConfigError for a value of the wrong type,
/// naming it `ns`/<key>. If `unknown` is given, it receives the keys nobody reads (nested
/// namespaces and the ones image_transport and nodelet write are not unknown).
NodeOptions nodeOptionsFromParams(const XmlRpc::XmlRpcValue& params, const std::string& ns,
                                  std::vector<std::string>* unknown = nullptr);

/// \brief `model` made loadable: "random:..." and absolute paths unchanged, a relative path
/// resolved against the bayes_stereo package directory (ros::package::getPath).
std::string resolveModelSpec(const std::string& model);

/// \brief The start-up estimate of the first input size, timed on its first frame.
struct FrameSizeTiming {
  double own_ms = 0.0;    ///< the frame's mode: the mean of its timed frames, ms (0: not timed)
  double other_ms = 0.0;  ///< the other uncertainty mode's timed frame, ms (0: not timed)
  /// What the SGBM fusion's own SGBM added to the frame, ms (own_ms minus a frame without it);
  /// < 0: not measured (the fusion off, or at the input's own size, where it reuses the hints').
  double fusion_ms = -1.0;
};

/// \brief The first size's timing from core::primeInputSize's frames and the frame's own
/// estimate (`frame_ms`): own_ms the mean of the primed own-mode frame and that one, other_ms
/// the primed other mode's, fusion_ms own_ms minus the primed frame without the fusion (>= 0;
/// unmeasured when that frame was not run). Empty (not timed) when `primed` timed nothing.
FrameSizeTiming startupTiming(const core::PrimedTimes& primed, double frame_ms);

/// \brief The warm-up timings the estimate for a new input size comes from (empty: not timed).
struct WarmTimings {
  std::optional<core::FrameTimeModel> mc, propagation;
};

/// \brief The lines the node logs (INFO) at the first frame of a new input size `input` seen at
/// `scale` (NodeOptions::scaleFor) under `rt`: the network size and the expected ms per frame
/// (`timed` when timed, else the warm-up model's figure, else NodeOptions::expectedFrameMs),
/// then, when a warm-up model exists and a frame takes over 100 ms, the max_input_pixels that
/// hold 10 Hz and 5 Hz at this camera size. Where the size was timed with the fusion's part
/// measured: the warm-up model's frame without its fusion part, scaled to the timed frame without
/// it, plus the measured part, its SGBM levels growing as 1 / scale; where only the frame was
/// timed: the warm-up model's times scaled by modelled / timed; else the model as it is.
std::vector<std::string> frameSizeLog(const NodeOptions& options, const RuntimeOptions& rt,
                                      const cv::Size& input, double scale, const WarmTimings& warm,
                                      const FrameSizeTiming& timed);

}  // namespace bayes_stereo
