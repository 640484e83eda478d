#pragma once

#include <ATen/core/Tensor.h>

#include <cstddef>
#include <memory>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "bayes_stereo/runtime/hints.hpp"
#include "bayes_stereo/runtime/model_options.hpp"
#include "bayes_stereo/runtime/sample_source.hpp"

namespace bayes_stereo::core {

/// \brief The propagation mode's correlation length of the cost perturbations along the head's
/// disparity levels (propagateSoftArgmin's l) for checkpoints that do not store one: the value
/// fitted against MC on the synthetic val split for the default model (docs/propagation.md).
constexpr double kDefaultPropagationLevelCorrelation = 8.0;
/// \brief The factor on the propagation mode's epistemic variance for checkpoints that do not
/// store one: MC T=64's pooled mean variance over the propagated one's (l = 8) on the synthetic
/// val split, for the default model (docs/propagation.md, "The variance's scale").
constexpr double kDefaultPropagationVarianceScale = 7.74;
/// \brief The largest accepted propagation level correlation (head levels) and variance scale.
constexpr double kMaxPropagationLevelCorrelation = 1000.0;
constexpr double kMaxPropagationVarianceScale = 1e6;

/// \brief Provenance stored in a checkpoint beside the options.
struct CheckpointMeta {
  int format_version = 1;
  std::string name;             ///< model name (file stem, or "random:<variant>:<preset>")
  bool random_weights = false;  ///< true for untrained models
  std::string training;         ///< free text: command, steps, data, date
  long long steps = 0;          ///< optimiser steps the weights have seen
  /// Post-hoc factor on every sigma (variances x sigma_scale^2), fitted by `calibrate` on the
  /// synthetic val split; optional in the file (absent = 1). Finite, > 0.
  double sigma_scale = 1.0;
  /// Propagation mode: the correlation length (head levels, in [0, 1000]; 0 = independent
  /// levels) of the soft-argmin's delta method; optional in the file (absent = the default).
  double propagation_level_correlation = kDefaultPropagationLevelCorrelation;
  /// Propagation mode: the factor on the propagated epistemic variance (finite, in (0, 1e6]);
  /// optional in the file (absent = the default).
  double propagation_variance_scale = kDefaultPropagationVarianceScale;
  /// Inference: the soft-argmin averages the head levels within this many of each pixel's most
  /// probable one (0 = all, as in training); in [0, kMaxSoftArgminWindow]; optional in the file
  /// (absent = 0).
  int softargmin_window = 0;
};

/// \brief The largest accepted soft-argmin window (head levels).
constexpr int kMaxSoftArgminWindow = 1024;

/// \brief Throws ConfigError naming the field and its value unless
/// meta.propagation_level_correlation is in [0, kMaxPropagationLevelCorrelation] and
/// meta.propagation_variance_scale in (0, kMaxPropagationVarianceScale]. The one check of both,
/// for loadCheckpoint() and the StereoModel setters.
void checkPropagationSettings(const CheckpointMeta& meta);

/// \brief Which moment propagation StereoModel::propagate() runs (docs/propagation.md).
enum class PropagationMethod {
  kChannelMeanField,  ///< "channel_mean_field": one pass, MomentPropagator::forwardFast
  kFull,              ///< "full": every channel's variance, MomentPropagator::forward (~4x dearer)
};
/// \brief "channel_mean_field" or "full".
std::string propagationMethodName(PropagationMethod method);
/// \brief Inverse of propagationMethodName(); throws ConfigError naming the unknown string.
PropagationMethod parsePropagationMethod(const std::string& name);

/// \brief The weight cache's default budget, bytes: 16 MiB, the fast preset's ~1.3 MB per sample,
/// so T <= 12 is replayed whole. The cache buys little speed
/// (docs/history/2026-12-benchmarks-zen5.md) and at 64 MiB it was what grew with T: peak RSS at
/// 640x480, W=2, T=2 812 MiB, T=50 893 MiB with a 64 MiB cache, 777 MiB without
/// (docs/history/2026-12-speed-log.md).
constexpr std::size_t kDefaultWeightCacheBytes = std::size_t{16} << 20;
/// \brief The largest accepted weight cache budget, bytes (1 GiB).
constexpr std::size_t kMaxWeightCacheBytes = std::size_t{1} << 30;

/// \brief How a StereoModel runs its network beyond the checkpoint's settings: switches for
/// the lab's comparisons, whose defaults are what the node runs. Plain data; validate() before
/// use (StereoModel::setInferenceOptions() does).
struct InferenceOptions {
  /// propagate()'s method: the one-pass channel mean field (default), or the full propagation
  /// for the fidelity comparison (the disparity and aleatoric variance then come from a
  /// mean-weights predict()).
  PropagationMethod propagation = PropagationMethod::kChannelMeanField;
  /// MC: the drawn weights of each sample draw are kept while their total stays within this many
  /// bytes, so later frames replay them instead of drawing again (the same bits); 0 = no cache.
  /// At most kMaxWeightCacheBytes.
  std::size_t weight_cache_bytes = kDefaultWeightCacheBytes;
  /// Throws ConfigError naming the field and the value.
  void validate() const;
};

/// \brief A (probabilistic) GC-Net ready for inference, as a SampleSource. LibTorch stays behind
/// this header, so the ROS layer can include it cheaply.
///
/// prepare() is not thread-safe; predict() is (the network is shared read-only by the workers).
class StereoModel : public SampleSource {
 public:
  /// Loads `spec`: a checkpoint path, or "random:<variant>:<preset>[:seed]" for untrained weights.
  /// With `expected`, the checkpoint's options must equal it. Throws ModelLoadError naming the
  /// file and the problem (missing, truncated, garbage, mismatch); ConfigError for a bad spec.
  static std::shared_ptr<StereoModel> load(const std::string& spec,
                                           const std::optional<ModelOptions>& expected = {});
  ~StereoModel() override;

  const ModelOptions& options() const;
  const CheckpointMeta& meta() const;
  /// \brief Takes `state` (every parameter and buffer of the network by name, as
  /// OnlineAdapter publishes them) as the network's weights, and empties the weight cache and
  /// the propagator built from the old ones, so that no later frame mixes the two. Throws
  /// ModelLoadError naming the first tensor that is missing, unknown or of another shape or
  /// dtype; the model is then unchanged. Not thread-safe: call between frames, as prepare().
  void replaceWeights(const std::vector<std::pair<std::string, at::Tensor>>& state);
  /// \brief Where a guided model (options().hints) gets its hints from the next prepare() on:
  /// kSgbm (the default, as it was trained) or kNone. Ignored by models without hint channels.
  /// Not thread-safe (call between frames, like prepare()).
  void setHintSource(HintSource source);
  /// \brief The hint source prepare() uses: kNone for a model without hint channels.
  HintSource hintSource() const;

  void prepare(const cv::Mat& left, const cv::Mat& right) override;
  /// The hints' SGBM map of the last prepare() when `range` is the model's max_disparity (the
  /// range the hints searched) and the hint source is kSgbm; else an empty Mat.
  cv::Mat preparedCheckedSgbm(int range) const override;
  /// Disparity (px) and the aleatoric variance (px^2) aleatoricVarianceFromLogScale(s) of the
  /// head's log Laplace scale s (0 for models without the head); uncalibrated (see varianceScale).
  void predict(const SampleDraw& draw, cv::Mat& disparity, cv::Mat& variance) const override;
  bool stochastic() const override;
  /// Sampling-free mode (docs/propagation.md): disparity and aleatoric variance of the
  /// mean-weights pass, epistemic variance (px^2) from propagating the weight posterior's variance
  /// through the network in one pass (0 for deterministic variants).
  bool supportsPropagation() const override;
  void propagate(cv::Mat& disparity, cv::Mat& aleatoric, cv::Mat& epistemic) const override;
  /// meta().sigma_scale^2.
  double varianceScale() const override;
  /// Replaces meta().sigma_scale (finite, > 0, else ConfigError). Not thread-safe: call between
  /// frames, never while an estimator runs on this model.
  void setSigmaScale(double sigma_scale);
  /// Replaces meta().propagation_level_correlation (in [0, 1000], else ConfigError). Not
  /// thread-safe, as setSigmaScale().
  void setPropagationLevelCorrelation(double levels);
  /// Replaces meta().propagation_variance_scale (finite, in (0, 1e6], else ConfigError). Not
  /// thread-safe, as setSigmaScale().
  void setPropagationVarianceScale(double scale);
  /// Replaces meta().softargmin_window (in [0, kMaxSoftArgminWindow], else ConfigError). Not
  /// thread-safe, as setSigmaScale().
  void setSoftArgminWindow(int levels);
  /// \brief true: predict() and propagate() return the maps at the head's resolution (the
  /// network's own output grid, outputScale() = 1 / options().headScale()), for an estimator
  /// that upsamples them itself (UpsampleMethod::kJointBilateral), the head's log scale
  /// low-passed by [1, 2, 1] / 4 along x and y there (the head's transposed conv leaves a
  /// checkerboard at that grid's Nyquist frequency); false (the default): at the prepared size,
  /// bilinearly upsampled inside the network as in training. Not thread-safe, as
  /// setSigmaScale().
  void setHeadResolutionOutput(bool on);
  /// \brief Replaces the inference options (validate()d first: ConfigError) and empties the
  /// weight cache. Not thread-safe, as setSigmaScale().
  void setInferenceOptions(const InferenceOptions& options);
  const InferenceOptions& inferenceOptions() const;
  double outputScale() const override;
  /// options().max_disparity.
  int disparityRange() const override;
  void initWorkerThread(int threads) const override;

 private:
  struct Impl;  // defined in stereo_model.cpp
  explicit StereoModel(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

/// \brief One forward of `model` on a small synthetic pair (the full disparity range wide);
/// throws ModelError naming the model when it throws or gives non-finite or mis-sized maps.
/// Calls prepare(): not while an estimator is using the model.
void warmUpModel(StereoModel& model);
/// \brief warmUpModel() for any SampleSource with the options `o` it was built with (sizes the
/// pair); `name` labels the error.
void warmUp(SampleSource& source, const ModelOptions& o, const std::string& name);

}  // namespace bayes_stereo::core
