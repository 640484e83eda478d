#include "bayes_stereo/runtime/stereo_model.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <map>
#include <mutex>
#include <opencv2/core.hpp>
#include <optional>
#include <sstream>

#include "bayes_stereo/runtime/checkpoint.hpp"
#include "bayes_stereo/runtime/error.hpp"
#include "bayes_stereo/runtime/fast_ops.hpp"
#include "bayes_stereo/runtime/image_tensor.hpp"
#include "bayes_stereo/runtime/moment_propagation.hpp"
#include "bayes_stereo/runtime/stage_profile.hpp"
#include "bayes_stereo/runtime/uncertainty.hpp"

namespace bayes_stereo::core {

struct StereoModel::Impl {
  LoadedNetwork loaded;
  HintSource hint_source = HintSource::kSgbm;
  torch::Tensor left, right, hints;
  cv::Mat sgbm_hints;      // the hints' SGBM map of the prepared pair (empty without SGBM hints)
  int rows = 0, cols = 0;  // the prepared pair's size
  bool head_resolution = false;  // setHeadResolutionOutput()
  InferenceOptions inference;    // setInferenceOptions()
  /// The output grid's divisor: headScale() with head_resolution, else 1.
  int outputDivisor() const {
    return head_resolution ? std::max(1, loaded.options.headScale()) : 1;
  }
  int outRows() const { return (rows + outputDivisor() - 1) / outputDivisor(); }
  int outCols() const { return (cols + outputDivisor() - 1) / outputDivisor(); }
  // The prepared frame's GcNet inputs that no weight draw changes, made by the first forward of
  // the frame and shared by its samples (workers run forwardOnce side by side).
  std::mutex frame_mutex;
  std::optional<FrameInputs> frame;
  std::mutex propagator_mutex;
  std::unique_ptr<MomentPropagator> propagator;  // built on the first propagate()
  // MC: the weights of each draw (sample i of every frame has the same draw), kept up to
  // inference.weight_cache_bytes so later frames replay them instead of drawing again.
  std::mutex weight_mutex;
  std::map<SampleDraw, std::shared_ptr<const std::vector<torch::Tensor>>> weights;
  size_t weight_bytes = 0;

  /// One forward in `mode` (weights drawn as `draw` says when sampled, replayed from the cache
  /// when drawn before): the disparity (px) and aleatoric variance (px^2) of the prepared frame.
  void forwardOnce(SampleMode mode, const SampleDraw& draw, cv::Mat& disparity, cv::Mat& variance);
};

StereoModel::StereoModel(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
StereoModel::~StereoModel() = default;

std::shared_ptr<StereoModel> StereoModel::load(const std::string& spec,
                                               const std::optional<ModelOptions>& expected) {
  // No configureCpuRuntime() here: it changes the whole process (a nodelet manager shared with
  // other nodelets included). The tools and bayes_stereo_node call it; the nodelet on opt-in.
  auto impl = std::make_unique<Impl>();
  impl->loaded = loadNetwork(spec, expected);
  return std::shared_ptr<StereoModel>(new StereoModel(std::move(impl)));
}

const ModelOptions& StereoModel::options() const { return impl_->loaded.options; }
const CheckpointMeta& StereoModel::meta() const { return impl_->loaded.meta; }

void StereoModel::replaceWeights(const std::vector<std::pair<std::string, at::Tensor>>& state) {
  auto params = impl_->loaded.net->named_parameters(), buffers = impl_->loaded.net->named_buffers();
  if (state.size() != params.size() + buffers.size())
    throw ModelLoadError("replaceWeights: " + std::to_string(state.size()) +
                         " tensors for a network of " +
                         std::to_string(params.size() + buffers.size()));
  std::vector<torch::Tensor> targets;
  for (const auto& [name, t] : state) {
    torch::Tensor* to = params.find(name);
    if (!to) to = buffers.find(name);
    if (!to) throw ModelLoadError("replaceWeights: the network has no tensor '" + name + "'");
    if (!t.defined() || t.sizes() != to->sizes() || t.scalar_type() != to->scalar_type())
      throw ModelLoadError("replaceWeights: tensor '" + name + "' has another shape or dtype");
    targets.push_back(*to);
  }
  {
    torch::NoGradGuard no_grad;
    for (std::size_t i = 0; i < state.size(); ++i) targets[i].copy_(state[i].second);
  }
  std::lock_guard<std::mutex> weights_lock(impl_->weight_mutex);
  impl_->weights.clear();
  impl_->weight_bytes = 0;
  std::lock_guard<std::mutex> propagator_lock(impl_->propagator_mutex);
  impl_->propagator.reset();
  std::lock_guard<std::mutex> frame_lock(impl_->frame_mutex);
  impl_->frame.reset();
}
bool StereoModel::stochastic() const { return impl_->loaded.options.isBayesian(); }
void StereoModel::initWorkerThread(int threads) const { at::set_num_threads(threads); }
void StereoModel::setHintSource(HintSource source) { impl_->hint_source = source; }
HintSource StereoModel::hintSource() const {
  return impl_->loaded.options.hints ? impl_->hint_source : HintSource::kNone;
}

double StereoModel::varianceScale() const {
  return impl_->loaded.meta.sigma_scale * impl_->loaded.meta.sigma_scale;
}
void StereoModel::setSigmaScale(double sigma_scale) {
  if (!(std::isfinite(sigma_scale) && sigma_scale > 0.0))
    throw ConfigError("sigma_scale must be finite and > 0, got " + std::to_string(sigma_scale));
  impl_->loaded.meta.sigma_scale = sigma_scale;
}

void checkPropagationSettings(const CheckpointMeta& meta) {
  const double l = meta.propagation_level_correlation, k = meta.propagation_variance_scale;
  std::ostringstream why;
  if (!(std::isfinite(l) && l >= 0.0 && l <= kMaxPropagationLevelCorrelation))
    why << "propagation_level_correlation " << l << " (must be in [0, "
        << kMaxPropagationLevelCorrelation << "] levels)";
  else if (!(std::isfinite(k) && k > 0.0 && k <= kMaxPropagationVarianceScale))
    why << "propagation_variance_scale " << k << " (must be in (0, " << kMaxPropagationVarianceScale
        << "])";
  if (!why.str().empty()) throw ConfigError(why.str());
}

void StereoModel::setPropagationLevelCorrelation(double levels) {
  CheckpointMeta m = impl_->loaded.meta;
  m.propagation_level_correlation = levels;
  checkPropagationSettings(m);
  impl_->loaded.meta = m;
}

void StereoModel::setPropagationVarianceScale(double scale) {
  CheckpointMeta m = impl_->loaded.meta;
  m.propagation_variance_scale = scale;
  checkPropagationSettings(m);
  impl_->loaded.meta = m;
}

void StereoModel::setSoftArgminWindow(int levels) {
  if (levels < 0 || levels > kMaxSoftArgminWindow)
    throw ConfigError("softargmin_window = " + std::to_string(levels) + ": must be in [0, " +
                      std::to_string(kMaxSoftArgminWindow) + "] head levels");
  impl_->loaded.meta.softargmin_window = levels;
}

void StereoModel::setHeadResolutionOutput(bool on) { impl_->head_resolution = on; }

std::string propagationMethodName(PropagationMethod method) {
  return method == PropagationMethod::kFull ? "full" : "channel_mean_field";
}

PropagationMethod parsePropagationMethod(const std::string& name) {
  if (name == "channel_mean_field") return PropagationMethod::kChannelMeanField;
  if (name == "full") return PropagationMethod::kFull;
  throw ConfigError("propagation method '" + name + "': expected channel_mean_field or full");
}

void InferenceOptions::validate() const {
  if (propagation != PropagationMethod::kChannelMeanField &&
      propagation != PropagationMethod::kFull)
    throw ConfigError("InferenceOptions.propagation = " +
                      std::to_string(static_cast<int>(propagation)) + ": not a method");
  if (weight_cache_bytes > kMaxWeightCacheBytes)
    throw ConfigError(
        "InferenceOptions.weight_cache_bytes = " + std::to_string(weight_cache_bytes) +
        ": must be at most " + std::to_string(kMaxWeightCacheBytes) + " (1 GiB)");
}

void StereoModel::setInferenceOptions(const InferenceOptions& options) {
  options.validate();
  impl_->inference = options;
  std::lock_guard<std::mutex> lock(impl_->weight_mutex);
  impl_->weights.clear();
  impl_->weight_bytes = 0;
}

const InferenceOptions& StereoModel::inferenceOptions() const { return impl_->inference; }

double StereoModel::outputScale() const { return 1.0 / impl_->outputDivisor(); }

int StereoModel::disparityRange() const { return options().max_disparity; }

void StereoModel::prepare(const cv::Mat& left, const cv::Mat& right) {
  const int64_t m = impl_->loaded.options.sizeMultiple();
  impl_->left = imageToTensor(left, m);
  impl_->right = imageToTensor(right, m);
  impl_->hints = torch::Tensor();
  impl_->sgbm_hints.release();
  if (hintSource() == HintSource::kSgbm) {
    StageTimer t("frame.prepare.sgbm_hints");
    impl_->sgbm_hints = computeSgbmHints(left, right, impl_->loaded.options.max_disparity);
    impl_->hints = hintsToTensor(impl_->sgbm_hints, m);
  }
  impl_->rows = left.rows;
  impl_->cols = left.cols;
  std::lock_guard<std::mutex> lock(impl_->frame_mutex);
  impl_->frame.reset();
}

cv::Mat StereoModel::preparedCheckedSgbm(int range) const {
  if (range != impl_->loaded.options.max_disparity) return {};
  return impl_->sgbm_hints;
}

namespace {

/// Copies the top-left rows x cols of t[0] (a [1,H',W'] float tensor) into `out` (CV_32FC1).
void toMat(const torch::Tensor& t, int rows, int cols, cv::Mat& out) {
  using torch::indexing::Slice;
  const auto c = t.index({0, Slice(0, rows), Slice(0, cols)}).contiguous();
  out.create(rows, cols, CV_32FC1);
  std::memcpy(out.data, c.data_ptr<float>(), c.numel() * sizeof(float));
}
}  // namespace

namespace {

/// The head's log scale at its own grid without the transposed conv's checkerboard (period 2)
/// and the cost volume's (period 4 of that grid): the one filter of predict() and propagate().
torch::Tensor headLogScaleLowPass(const torch::Tensor& log_scale) {
  return lowPassNyquist(lowPassNyquist(log_scale), 2);
}

/// The aleatoric variance (px^2) of the head's log Laplace scale [1,H',W'] (top-left rows x cols),
/// or zeros for models without the head (undefined tensor). Used by predict() and propagate().
void aleatoricToMat(const torch::Tensor& log_scale, int rows, int cols, cv::Mat& variance) {
  if (!log_scale.defined()) {
    variance.create(rows, cols, CV_32FC1);
    variance.setTo(0.0f);
    return;
  }
  cv::Mat ls;
  toMat(log_scale, rows, cols, ls);
  aleatoricVarianceFromLogScale(ls, variance);
}

}  // namespace

void StereoModel::Impl::forwardOnce(SampleMode mode, const SampleDraw& draw, cv::Mat& disparity,
                                    cv::Mat& variance) {
  SampleContext ctx;
  ctx.mode = mode;
  ctx.generator = at::make_generator<at::CPUGeneratorImpl>(draw.seed);
  ctx.antithetic = draw.antithetic;
  ctx.softargmin_window = loaded.meta.softargmin_window;
  ctx.head_resolution = head_resolution;
  std::vector<torch::Tensor> drawn;  // this sample's weights
  bool cached = false;
  const bool use_cache = mode == SampleMode::kSampled && inference.weight_cache_bytes > 0;
  if (use_cache) {
    std::lock_guard<std::mutex> lock(weight_mutex);
    if (auto it = weights.find(draw); it != weights.end()) {
      drawn = *it->second;  // tensor handles, not data
      cached = true;
    }
    ctx.weight_cache = &drawn;
  }
  const FrameInputs* prepared = nullptr;
  {
    std::lock_guard<std::mutex> lock(frame_mutex);
    StageTimer t("sample.prepare_frame");
    if (!frame) frame = loaded.net->prepareFrame(left, hints);
    prepared = &*frame;
  }
  auto out = loaded.net->infer(left, right, ctx, hints, prepared);
  if (use_cache && !cached) {
    size_t bytes = 0;
    for (const auto& w : drawn) bytes += w.numel() * w.element_size();
    std::lock_guard<std::mutex> lock(weight_mutex);
    if (weight_bytes + bytes <= inference.weight_cache_bytes && !weights.count(draw)) {
      weight_bytes += bytes;
      weights.emplace(draw, std::make_shared<const std::vector<torch::Tensor>>(drawn));
    }
  }
  StageTimer t("sample.to_maps");
  toMat(out.disparity, outRows(), outCols(), disparity);
  aleatoricToMat(head_resolution ? headLogScaleLowPass(out.log_var) : out.log_var, outRows(),
                 outCols(), variance);
}

void StereoModel::predict(const SampleDraw& draw, cv::Mat& disparity, cv::Mat& variance) const {
  if (!impl_->left.defined()) throw InputError("StereoModel::predict called before prepare()");
  c10::InferenceMode guard;
  StageTimer t("sample");
  impl_->forwardOnce(stochastic() ? SampleMode::kSampled : SampleMode::kMean, draw, disparity,
                     variance);
}

bool StereoModel::supportsPropagation() const { return true; }

void StereoModel::propagate(cv::Mat& disparity, cv::Mat& aleatoric, cv::Mat& epistemic) const {
  if (!impl_->left.defined()) throw InputError("StereoModel::propagate called before prepare()");
  c10::InferenceMode guard;
  if (!stochastic()) {
    impl_->forwardOnce(SampleMode::kMean, 0, disparity, aleatoric);
    epistemic.create(impl_->outRows(), impl_->outCols(), CV_32FC1);
    epistemic.setTo(0.0f);
    return;
  }
  const MomentPropagator* prop = nullptr;
  {
    std::lock_guard<std::mutex> lock(impl_->propagator_mutex);
    if (!impl_->propagator)
      impl_->propagator = std::make_unique<MomentPropagator>(impl_->loaded.net);
    prop = impl_->propagator.get();
  }
  if (impl_->inference.propagation == PropagationMethod::kFull) {
    // Disparity and aleatoric variance: the mean-weights pass, exactly as a kMean predict();
    // the epistemic variance from the full moment propagation (a second, ~4x dearer pass).
    impl_->forwardOnce(SampleMode::kMean, 0, disparity, aleatoric);
    const auto m = prop->forward(impl_->left, impl_->right, impl_->hints,
                                 impl_->loaded.meta.propagation_level_correlation,
                                 impl_->loaded.meta.softargmin_window, impl_->head_resolution);
    toMat(m.var, impl_->outRows(), impl_->outCols(), epistemic);
    epistemic *= impl_->loaded.meta.propagation_variance_scale;  // in place, no second map
    return;
  }
  // One pass: its means are the mean-weights forward, so the disparity and the aleatoric head are
  // those of a kMean predict() (up to the folded BatchNorm's rounding).
  StageTimer t("propagation");
  torch::Tensor log_scale;
  const auto m = prop->forwardFast(impl_->left, impl_->right, impl_->hints, &log_scale,
                                   impl_->loaded.meta.propagation_level_correlation,
                                   impl_->loaded.meta.softargmin_window, impl_->head_resolution);
  const int rows = impl_->outRows(), cols = impl_->outCols();
  toMat(m.mean, rows, cols, disparity);
  toMat(m.var, rows, cols, epistemic);
  epistemic *= impl_->loaded.meta.propagation_variance_scale;
  aleatoricToMat(impl_->head_resolution ? headLogScaleLowPass(log_scale) : log_scale, rows, cols,
                 aleatoric);
}

void warmUpModel(StereoModel& model) { warmUp(model, model.options(), model.meta().name); }

void warmUp(SampleSource& source, const ModelOptions& o, const std::string& name) {
  const int m = o.sizeMultiple();
  // Wide enough for the whole disparity range, so every level of the cost volume is exercised.
  const int width = std::max(2 * m, (o.max_disparity + m - 1) / m * m);
  const int height = m;
  cv::Mat left(height, width, CV_8UC3), right = cv::Mat::zeros(height, width, CV_8UC3);
  cv::RNG rng(1);
  rng.fill(left, cv::RNG::UNIFORM, 0, 255);
  left(cv::Rect(2, 0, width - 2, height)).copyTo(right(cv::Rect(0, 0, width - 2, height)));
  cv::Mat d, v;
  try {
    source.prepare(left, right);
    source.predict(0, d, v);
  } catch (const std::exception& e) {
    throw ModelError("model '" + name + "' fails its warm-up forward (" + std::to_string(width) +
                     "x" + std::to_string(height) + "): " + firstLine(e.what()));
  }
  const int k = static_cast<int>(std::lround(1.0 / source.outputScale()));
  const cv::Size out((width + k - 1) / k, (height + k - 1) / k);
  if (d.type() != CV_32FC1 || v.type() != CV_32FC1 || d.size() != out || v.size() != out ||
      !cv::checkRange(d) || !cv::checkRange(v))
    throw ModelError("model '" + name +
                     "' gives non-finite or mis-sized maps in its warm-up forward (" +
                     std::to_string(width) + "x" + std::to_string(height) + ")");
}

}  // namespace bayes_stereo::core
