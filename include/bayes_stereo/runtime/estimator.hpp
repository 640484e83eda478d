#pragma once

#include <condition_variable>
#include <cstdint>
#include <future>
#include <memory>
#include <mutex>
#include <opencv2/core.hpp>
#include <string>
#include <thread>
#include <vector>

#include "bayes_stereo/runtime/cpu_runtime.hpp"
#include "bayes_stereo/runtime/sample_source.hpp"
#include "bayes_stereo/runtime/sgbm_fusion.hpp"
#include "bayes_stereo/runtime/upsampling.hpp"

namespace bayes_stereo::core {

/// \brief Where the epistemic variance comes from.
enum class UncertaintyMode {
  kMonteCarlo,   ///< "mc": T sampled-weight predictions, their variance (the paper, Eq. 2)
  kPropagation,  ///< "propagation": one sampling-free pass (docs/propagation.md)
};
/// \brief "mc" or "propagation".
std::string uncertaintyModeName(UncertaintyMode mode);
/// \brief Inverse of uncertaintyModeName(); throws ConfigError naming the unknown string.
UncertaintyMode parseUncertaintyMode(const std::string& name);

/// \brief How a frame is sampled. Plain data; validate() before use.
struct SamplerOptions {
  int num_samples = 8;         ///< T >= 1 Monte-Carlo predictions per frame
  int num_workers = 2;         ///< W >= 1 threads sharing one frame's T samples
  int threads_per_worker = 1;  ///< intra-op threads of each worker (>= 1)
  std::uint64_t seed = 0;      ///< sample i of every frame draws sampleDraw(seed, i, antithetic)
  /// Antithetic pairs: samples 2k and 2k+1 use the same deviates eps, with opposite signs
  /// (W = mu + sigma * eps, mu - sigma * eps). Each is a posterior sample; the pair's mean has no
  /// term linear in eps, so the T-sample mean (Eq. 1) is less noisy. false: T independent draws.
  bool antithetic = false;
  double input_scale = 1.0;  ///< (0, 1]: the pair is resized by this before the network
  /// Pixel budget of the network's input (0 = none): a pair with more pixels at input_scale is
  /// scaled down further to fit, per pair (budgetScale(), the node's rule).
  long long max_input_pixels = 0;
  /// How the outputs return to the input size when the pair was scaled (upsampleMixture()).
  UpsampleMethod upsampling = UpsampleMethod::kBilinear;
  JointBilateralOptions joint_bilateral;  ///< kJointBilateral's settings
  /// After the upsampling, whatever the scale: the maps fused with SGBM's checked disparity of
  /// the input pair at its own size, over the network's range at that size
  /// (fuseCheckedDisparity(); off unless enabled).
  SgbmFusionOptions sgbm_fusion;
  /// kPropagation: one pass on the calling thread with num_workers * threads_per_worker intra-op
  /// threads (set on that thread); num_samples and seed are then unused.
  UncertaintyMode uncertainty_mode = UncertaintyMode::kMonteCarlo;
  /// Throws ConfigError naming the field and the value.
  void validate() const;
};

/// \brief Seed of sample `index` under base seed `seed` (SplitMix64 of both): independent streams.
std::uint64_t sampleSeed(std::uint64_t seed, std::uint64_t index);

/// \brief "antithetic" or "independent" (SamplerOptions::antithetic), as flags and parameters
/// spell it; parseSampling() throws ConfigError naming the value for anything else.
std::string samplingName(bool antithetic);
bool parseSampling(const std::string& name);

/// \brief The weight draw of sample `index`: {sampleSeed(seed, index), not antithetic}, or with
/// `antithetic` {sampleSeed(seed, index / 2), index odd}, so samples 2k and 2k+1 are a pair.
SampleDraw sampleDraw(std::uint64_t seed, std::uint64_t index, bool antithetic);

/// \brief One frame's result, all CV_32FC1 at the input resolution (owned, not shared).
struct StereoEstimate {
  cv::Mat disparity;           ///< mean disparity, px (Eq. 1); x_right = x_left - d
  cv::Mat aleatoric_variance;  ///< mean predicted variance, px^2 (Eq. 2, second term)
  cv::Mat epistemic_variance;  ///< variance of the T predictions, px^2 (Eq. 2, first term)
  cv::Mat variance;            ///< their sum, px^2
  // All three variances include the source's varianceScale() (post-hoc calibration).
  int samples = 0;     ///< predictions actually run (1 for deterministic networks and propagation)
  double scale = 1.0;  ///< the scale the pair had in the network (budgetScale())
  double total_ms = 0.0;       ///< wall time of estimate(), ms
  double ms_per_sample = 0.0;  ///< total_ms / samples
  double upsample_ms = 0.0;    ///< of total_ms, the upsampling to the input size (0: none)
  int fusion_levels = 0;  ///< the disparities the fusion's SGBM searched, [0, levels) px; 0: off
  double fused_fraction = 0.0;  ///< share of the pixels the fusion updated (0: off)
  /// The fusion took the source's prepared SGBM (SampleSource::preparedCheckedSgbm) instead of
  /// running its own.
  bool fusion_reused_sgbm = false;
  double fusion_sgbm_ms = 0.0;  ///< wall time of the fusion's own SGBM thread (0: reused or off)
};

/// \brief Streaming Monte-Carlo moments (Welford) of per-sample disparity and variance maps.
///
/// Memory does not grow with T. add() order determines the bits of the result, so callers that
/// need reproducibility add samples in index order.
class MonteCarloAccumulator {
 public:
  /// Adds one prediction (CV_32FC1, same size every time). Throws InputError on a size change.
  void add(const cv::Mat& disparity, const cv::Mat& variance);
  int count() const { return count_; }
  /// Writes mean, aleatoric, epistemic (population variance, 1/T) and their sum into `out`.
  void finish(StereoEstimate& out) const;

 private:
  int count_ = 0;
  cv::Mat mean_, m2_, var_sum_;  // CV_64FC1
};

/// \brief Runs T predictions of a SampleSource on a pool of W long-lived workers per frame.
///
/// Output is bitwise identical for a given seed whatever W is: sample i uses sampleDraw(seed, i,
/// antithetic) and results are accumulated in index order. estimate() is not reentrant (one caller
/// at a time); setNumSamples() may be called between frames from any thread.
class StereoEstimator {
 public:
  /// Starts the workers. Throws ConfigError on bad options.
  StereoEstimator(std::shared_ptr<SampleSource> source, const SamplerOptions& options);
  ~StereoEstimator();
  StereoEstimator(const StereoEstimator&) = delete;
  StereoEstimator& operator=(const StereoEstimator&) = delete;

  /// Estimates disparity and uncertainty of a rectified pair (CV_8UC1, CV_8UC3 BGR or CV_8UC4
  /// BGRA, same size, non-empty). Throws InputError naming the problem when the pair is bad, and
  /// ModelError when a sample (or its reduction) fails on a valid pair: the frame's remaining
  /// samples are then cancelled and the samples in flight awaited, so the next call starts clean.
  StereoEstimate estimate(const cv::Mat& left, const cv::Mat& right);
  /// Changes T from the next frame on (>= 1, else ConfigError).
  void setNumSamples(int num_samples);
  /// Changes the uncertainty mode from the next frame on. ConfigError for kPropagation when the
  /// source does not support it.
  void setUncertaintyMode(UncertaintyMode mode);
  /// Turns SamplerOptions::sgbm_fusion on or off from the next frame on (its settings kept).
  void setSgbmFusion(bool enabled);
  /// Sets SamplerOptions::sgbm_fusion.reuse_prepared_sgbm from the next frame on.
  void setSgbmFusionReuse(bool reuse);
  SamplerOptions options() const;

 private:
  void workerLoop(int worker_index);
  void runSamples(const SamplerOptions& opts, StereoEstimate& out);  // the T predictions
  void runPropagation(StereoEstimate& out);  // the one sampling-free pass, on this thread
  /// The prepared pair's (or the head's) output grid back to left_in's size: disparities x
  /// 1/scale, variances as the interpolation mixture's. left: the pair as prepared.
  void toInputSize(const SamplerOptions& opts, const cv::Mat& left_in, const cv::Mat& left,
                   double scale, StereoEstimate& out) const;
  // The fusion's SGBM of the input pair over [0, range) px: on its own thread when `beside`,
  // else when the future is joined; its wall time (ms) is written to *sgbm_ms before the future
  // is ready.
  std::future<cv::Mat> startFusionSgbm(const cv::Mat& left_in, const cv::Mat& right_in, int range,
                                       bool beside, double* sgbm_ms) const;
  // One frame's fusion map: the source's prepared SGBM, or the frame's own SGBM, pending.
  struct FusionJob {
    int levels = 0;  // the SGBM's range, [0, levels) px
    bool reused = false;
    cv::Mat measured;
    double sgbm_ms = 0.0;  // written by the SGBM before `pending` is ready (declared first)
    std::future<cv::Mat> pending;
  };
  // Starts the frame's fusion map in `job` (nothing when the fusion is off); `job` must outlive
  // its future, and left_in / right_in too.
  void startFusion(const SamplerOptions& opts, const cv::Mat& left_in, const cv::Mat& right_in,
                   double scale, bool propagation, FusionJob& job) const;
  // Joins `job` and fuses `out` with its map (the fusion on).
  void finishFusion(const SamplerOptions& opts, FusionJob& job, StereoEstimate& out) const;
  // SGBM's range for the fusion at the input's size: the source's range / scale, in [16, 1024].
  int fusionRange(double scale) const;
  // SamplerOptions::sgbm_fusion of the upsampled maps with `measured` (SGBM of the input pair).
  void fuseWithSgbm(const SamplerOptions& opts, const cv::Mat& measured, StereoEstimate& out) const;
  void setCallerThreads(int threads);  // the calling thread's intra-op threads

  std::shared_ptr<SampleSource> source_;
  SamplerOptions options_;  // guarded by mutex_ for num_samples
  // OMP_WAIT_POLICY is passive (read at construction, as libgomp reads it at start): a
  // propagation pass's idle threads sleep, and the fusion's SGBM runs beside it.
  const bool passive_wait_ = ompWaitIsPassive();
  std::vector<std::thread> workers_;
  mutable std::mutex mutex_;
  std::condition_variable work_cv_;
  std::condition_variable done_cv_;
  // Current job (guarded by mutex_).
  std::uint64_t job_id_ = 0;
  int job_samples_ = 0;
  int next_sample_ = 0;
  int in_flight_ = 0;  // samples being predicted now
  bool stop_ = false;
  struct Slot {
    std::uint64_t job;
    int index;
    cv::Mat disparity, variance;
  };
  std::vector<Slot> finished_;  // out-of-order results waiting for the reducer
  std::string worker_error_;    // first failure of the current job ("" = none)
  // The calling thread whose intra-op thread count setCallerThreads() set last, and to what.
  std::thread::id caller_thread_;
  int caller_threads_ = 0;
};

}  // namespace bayes_stereo::core
