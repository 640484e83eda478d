#pragma once

#include <cstdint>
#include <opencv2/core.hpp>

namespace bayes_stereo::core {

/// \brief Which weights one Monte-Carlo prediction draws: the stream `seed`, and whether the
/// draw is the antithetic one (every standard-normal deviate negated: W = mu - sigma * eps for the
/// eps that `seed` gives). Both draws are samples of the posterior; a pair of them cancels the
/// part of the prediction that is linear in eps (antithetic variates, docs/design.md).
struct SampleDraw {
  SampleDraw(std::uint64_t s = 0, bool a = false) : seed(s), antithetic(a) {}  // NOLINT: implicit
  std::uint64_t seed;
  bool antithetic;
  bool operator<(const SampleDraw& o) const {
    return seed != o.seed ? seed < o.seed : antithetic < o.antithetic;
  }
};

/// \brief Something that yields Monte-Carlo predictions for one prepared stereo pair.
///
/// The estimator calls prepare() from one thread, then predict() concurrently from its workers.
/// A network implements it (StereoModel); tests use stubs with known per-sample outputs.
class SampleSource {
 public:
  virtual ~SampleSource() = default;
  /// Prepares the pair (CV_8UC1/3/4, same size, already scaled). Not thread-safe.
  virtual void prepare(const cv::Mat& left, const cv::Mat& right) = 0;
  /// One prediction with the weights of `draw`: disparity (px) and aleatoric variance (px^2,
  /// uncalibrated: before varianceScale()), both CV_32FC1 at the prepared size. Must depend only
  /// on (prepared pair, draw), never on the calling thread. Thread-safe between prepare() calls.
  virtual void predict(const SampleDraw& draw, cv::Mat& disparity, cv::Mat& variance) const = 0;
  /// False when every prediction is the same (deterministic networks): the estimator runs one.
  virtual bool stochastic() const = 0;
  /// True when propagate() is implemented (UncertaintyMode::kPropagation).
  virtual bool supportsPropagation() const { return false; }
  /// One sampling-free prediction of the prepared pair: disparity (px), aleatoric and epistemic
  /// variance (px^2), CV_32FC1 at the prepared size. The default throws ConfigError.
  virtual void propagate(cv::Mat& disparity, cv::Mat& aleatoric, cv::Mat& epistemic) const;
  /// The grid of the maps predict() and propagate() return, as a fraction of the prepared pair's
  /// (1 / k, k >= 1 an integer): 1 = the prepared size; 1 / k = ceil(rows / k) x ceil(cols / k)
  /// px, map pixel (i, j) centred on prepared pixel (k i + (k - 1) / 2, k j + (k - 1) / 2) (the
  /// k x k block it covers). The estimator upsamples from that grid to the input size.
  virtual double outputScale() const { return 1.0; }
  /// The disparities predictions cover at the prepared size, [0, range) px; 0 = not said.
  virtual int disparityRange() const { return 0; }
  /// Post-hoc calibration factor (> 0) the estimator multiplies both the aleatoric and the
  /// epistemic variance of every frame by (a checkpoint's sigma_scale^2); 1 = uncalibrated.
  virtual double varianceScale() const { return 1.0; }
  /// The left-right-checked SGBM disparity of the prepared pair (computeSgbmHints over `range`
  /// px, CV_32FC1 at the prepared size) when the last prepare() computed exactly that for itself
  /// (a guided network's hints), else an empty Mat. The estimator's SGBM fusion at the prepared
  /// size takes it instead of running the same SGBM again. Not thread-safe, as prepare().
  virtual cv::Mat preparedCheckedSgbm(int range) const {
    (void)range;
    return {};
  }
  /// Sets the calling thread's intra-op thread count: once on each worker thread when it starts,
  /// and on the estimator's calling thread whenever its count must change (one in MC mode, the
  /// workers' total in propagation mode).
  virtual void initWorkerThread(int threads) const { (void)threads; }
};

}  // namespace bayes_stereo::core
