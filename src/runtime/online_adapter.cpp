#include "bayes_stereo/runtime/online_adapter.hpp"

#include <ATen/CPUGeneratorImpl.h>

#include <chrono>
#include <cmath>
#include <filesystem>
#include <opencv2/imgproc.hpp>
#include <random>

#include "bayes_stereo/runtime/error.hpp"
#include "bayes_stereo/runtime/estimator.hpp"
#include "bayes_stereo/runtime/hints.hpp"
#include "bayes_stereo/runtime/image_tensor.hpp"
#include "bayes_stereo/runtime/self_supervision.hpp"

namespace bayes_stereo::core {

namespace {

void requireRange(const char* field, double v, double lo, double hi) {
  if (!(v >= lo && v <= hi))
    throw ConfigError(std::string("OnlineAdaptationOptions.") + field + " = " + std::to_string(v) +
                      ": must be in [" + std::to_string(lo) + ", " + std::to_string(hi) + "]");
}

cv::Mat grey(const cv::Mat& bgr) {
  cv::Mat g;
  cv::cvtColor(bgr, g, cv::COLOR_BGR2GRAY);
  return g;
}

double meanAbsChange(const cv::Mat& a, const cv::Mat& b) {
  cv::Mat d;
  cv::absdiff(a, b, d);
  return cv::mean(d)[0];
}

double checkedShare(const cv::Mat& hints) {
  return static_cast<double>(cv::countNonZero(hints > 0.0f)) / std::max(1, hints.rows * hints.cols);
}

/// Mean |left - right(x - d)| (grey levels) over the pixels with a disparity d > 0 in `hints`.
double matchResidual(const cv::Mat& grey_left, const cv::Mat& grey_right, const cv::Mat& hints) {
  cv::Mat map_x(hints.size(), CV_32FC1), map_y(hints.size(), CV_32FC1);
  for (int y = 0; y < hints.rows; ++y)
    for (int x = 0; x < hints.cols; ++x) {
      map_x.at<float>(y, x) = static_cast<float>(x) - hints.at<float>(y, x);
      map_y.at<float>(y, x) = static_cast<float>(y);
    }
  cv::Mat warped, l, diff;
  cv::remap(grey_right, warped, map_x, map_y, cv::INTER_LINEAR, cv::BORDER_REPLICATE);
  warped.convertTo(warped, CV_32F);
  grey_left.convertTo(l, CV_32F);
  cv::absdiff(l, warped, diff);
  const cv::Mat on = hints > 0.0f;
  return cv::countNonZero(on) > 0 ? cv::mean(diff, on)[0] : 0.0;
}

/// [1,3,H,W] floats in [0, 1] (the photometric loss's input), BGR channel order as the network's.
torch::Tensor rawTensor(const cv::Mat& bgr8) {
  cv::Mat f;
  bgr8.convertTo(f, CV_32FC3, 1.0 / 255.0);
  return torch::from_blob(f.data, {f.rows, f.cols, 3}, torch::kFloat)
      .permute({2, 0, 1})
      .unsqueeze(0)
      .contiguous();
}

/// The network's inputs and the losses' references of one region of a frame.
struct Example {
  torch::Tensor left, right, left_raw, right_raw, proxy, mask, hints;
};

Example exampleOf(const cv::Mat& left, const cv::Mat& right, const cv::Mat& hints,
                  const cv::Rect& roi, const ModelOptions& model) {
  const cv::Mat lc = left(roi).clone(), rc = right(roi).clone(), hc = hints(roi).clone();
  Example e;
  e.left = imageToTensor(lc, model.sizeMultiple());
  e.right = imageToTensor(rc, model.sizeMultiple());
  e.left_raw = rawTensor(lc);
  e.right_raw = rawTensor(rc);
  e.proxy = hintsToTensor(hc, model.sizeMultiple()).squeeze(1);
  e.mask = (e.proxy > 0).to(torch::kFloat);
  if (model.hints) e.hints = e.proxy.unsqueeze(1);
  return e;
}

/// The largest region of `frame` of at most w x h px whose sides are multiples of `multiple`.
cv::Size usableSize(const cv::Size& frame, int w, int h, int multiple) {
  return {std::min(w, frame.width / multiple * multiple),
          std::min(h, frame.height / multiple * multiple)};
}

void copyState(GcNet& to, const GcNet& from) {
  torch::NoGradGuard no_grad;
  auto tp = to->named_parameters(), tb = to->named_buffers();
  for (const auto& kv : from->named_parameters()) tp[kv.key()].copy_(kv.value());
  for (const auto& kv : from->named_buffers()) tb[kv.key()].copy_(kv.value());
}

GcNet copyOf(const GcNet& net) {
  GcNet out(net->options());
  copyState(out, net);
  out->eval();
  return out;
}

/// The guard's signals of `net` (mean weights) over `frames`.
template <typename Frames>
GuardSignals judge(GcNet& net, const Frames& frames, const ModelOptions& model) {
  torch::NoGradGuard no_grad;
  net->eval();
  GuardSignals g;
  for (const auto& f : frames) {
    const cv::Size s =
        usableSize(f.left.size(), f.left.cols, f.left.rows, static_cast<int>(model.sizeMultiple()));
    const Example e = exampleOf(f.left, f.right, f.hints, cv::Rect({0, 0}, s), model);
    SampleContext ctx;  // mean weights
    const auto out = net->infer(e.left, e.right, ctx, e.hints);
    g.photometric += photometricLoss(e.left_raw, e.right_raw, out.disparity).item<double>();
    g.sgbm_error += maskedL1(out.disparity, e.proxy, e.mask).item<double>();
    if (out.log_var.defined())
      g.sgbm_nll += kendallLoss(out.disparity, out.log_var, e.proxy, e.mask).item<double>();
  }
  const double n = static_cast<double>(std::max<std::size_t>(1, frames.size()));
  g.photometric /= n;
  g.sgbm_error /= n;
  g.sgbm_nll /= n;
  return g;
}

/// The counter of `stats` that frames of verdict `v` add to.
long long* verdictCounter(OnlineAdaptationStats& stats, FrameVerdict v) {
  switch (v) {
    case FrameVerdict::kAccepted:
      return &stats.accepted;
    case FrameVerdict::kFlatView:
      return &stats.refused_flat;
    case FrameVerdict::kFrozenView:
      return &stats.refused_frozen;
    case FrameVerdict::kSwappedViews:
      return &stats.refused_swapped;
    case FrameVerdict::kUnmatched:
      return &stats.refused_unmatched;
  }
  return &stats.refused_unmatched;
}

}  // namespace

void OnlineAdaptationOptions::validate() const {
  requireRange("ring_frames", ring_frames, 1, 1024);
  requireRange("guard_frames", guard_frames, 1, 1024);
  requireRange("guard_every", guard_every, 2, 1024);
  requireRange("round_steps", round_steps, 1, 1e6);
  requireRange("learning_rate", learning_rate, 0.0, 1.0);
  requireRange("photometric_weight", photometric_weight, 0.0, 100.0);
  requireRange("proxy_weight", proxy_weight, 0.0, 100.0);
  if (photometric_weight + proxy_weight <= 0.0)
    throw ConfigError("OnlineAdaptationOptions: photometric_weight and proxy_weight are both 0");
  requireRange("kl_denominator", kl_denominator, 1.0, 1e15);
  requireRange("crop_width", crop_width, 16, 4096);
  requireRange("crop_height", crop_height, 16, 4096);
  requireRange("min_view_std", min_view_std, 0.0, 128.0);
  requireRange("frozen_change", frozen_change, 0.0, 255.0);
  requireRange("min_hint_density", min_hint_density, 0.0, 1.0);
  requireRange("swap_margin", swap_margin, 0.0, 1.0);
  requireRange("max_match_residual", max_match_residual, 0.0, 100.0);
  requireRange("guard_tolerance", guard_tolerance, 0.0, 1e9);
}

const char* frameVerdictName(FrameVerdict v) {
  switch (v) {
    case FrameVerdict::kAccepted:
      return "accepted";
    case FrameVerdict::kFlatView:
      return "flat view";
    case FrameVerdict::kFrozenView:
      return "frozen view";
    case FrameVerdict::kSwappedViews:
      return "swapped views";
    case FrameVerdict::kUnmatched:
      return "unmatched";
  }
  return "unknown";
}

FrameScreen screenFrame(const cv::Mat& left, const cv::Mat& right, const cv::Mat& previous_left,
                        const cv::Mat& previous_right, int max_disparity,
                        const OnlineAdaptationOptions& o) {
  if (left.empty() || left.size() != right.size() || left.type() != CV_8UC3 ||
      right.type() != CV_8UC3)
    throw InputError("screenFrame: left and right must be CV_8UC3 images of one size");
  FrameScreen s;
  const cv::Mat gl = grey(left), gr = grey(right);
  cv::Scalar mean, sl, sr;
  cv::meanStdDev(gl, mean, sl);
  cv::meanStdDev(gr, mean, sr);
  if (sl[0] < o.min_view_std || sr[0] < o.min_view_std) {
    s.verdict = FrameVerdict::kFlatView;
    return s;
  }
  if (!previous_left.empty() && previous_left.size() == left.size() &&
      previous_right.size() == right.size()) {
    const double dl = meanAbsChange(gl, grey(previous_left));
    const double dr = meanAbsChange(gr, grey(previous_right));
    // A static scene changes neither view; a stalled camera leaves one behind the other.
    if ((dl < o.frozen_change) != (dr < o.frozen_change)) {
      s.verdict = FrameVerdict::kFrozenView;
      return s;
    }
  }
  s.hints = computeSgbmHints(left, right, max_disparity);
  s.hint_density = checkedShare(s.hints);
  s.swapped_density = checkedShare(computeSgbmHints(right, left, max_disparity));
  s.match_residual = matchResidual(gl, gr, s.hints) / std::max(sl[0], 1e-6);
  if (s.swapped_density > s.hint_density + o.swap_margin)
    s.verdict = FrameVerdict::kSwappedViews;
  else if (s.hint_density < o.min_hint_density || s.match_residual > o.max_match_residual)
    s.verdict = FrameVerdict::kUnmatched;
  return s;
}

struct OnlineAdapter::Frame {
  cv::Mat left, right, hints;
};

OnlineAdapter::OnlineAdapter(const LoadedNetwork& shipped, const OnlineAdaptationOptions& options)
    : options_(options), shipped_(shipped) {
  options_.validate();
  if (!shipped.net) throw ConfigError("OnlineAdapter: no network");
  const int m = static_cast<int>(shipped.options.sizeMultiple());
  if (options_.crop_width % m || options_.crop_height % m)
    throw ConfigError(
        "OnlineAdaptationOptions.crop_width/crop_height = " + std::to_string(options_.crop_width) +
        "x" + std::to_string(options_.crop_height) + ": must be multiples of " + std::to_string(m));
  shipped_.net = copyOf(shipped.net);
  training_ = copyOf(shipped.net);
  in_use_ = copyOf(shipped.net);
  optimizer_ = std::make_unique<torch::optim::RMSprop>(
      training_->parameters(), torch::optim::RMSpropOptions(options_.learning_rate));
  published_ = snapshot(in_use_, 0);
  if (options_.anchor_to_shipped) anchor_ = PosteriorAnchor(training_, shipped_.net);
}

torch::Tensor OnlineAdapter::klTerm() const {
  return options_.anchor_to_shipped ? anchor_.kl() : training_->kl();
}

OnlineAdapter::~OnlineAdapter() = default;

void OnlineAdapter::offer(const cv::Mat& left, const cv::Mat& right) {
  const int m = static_cast<int>(shipped_.options.sizeMultiple());
  if (left.empty() || left.size() != right.size() || left.type() != CV_8UC3 ||
      right.type() != CV_8UC3 || left.cols < m || left.rows < m)
    throw InputError("OnlineAdapter::offer: left and right must be CV_8UC3 images of one size, " +
                     std::string("at least ") + std::to_string(m) + " px a side");
  std::lock_guard<std::mutex> lock(mutex_);
  pending_.emplace_back(left.clone(), right.clone());
  ++stats_.offered;
  while (static_cast<int>(pending_.size()) > options_.ring_frames) {
    pending_.pop_front();
    ++stats_.dropped;
  }
}

void OnlineAdapter::screenPending() {
  std::deque<std::pair<cv::Mat, cv::Mat>> batch;
  {
    std::lock_guard<std::mutex> lock(mutex_);
    batch.swap(pending_);
  }
  for (auto& [l, r] : batch) {
    FrameScreen s = screenFrame(l, r, previous_left_, previous_right_,
                                shipped_.options.max_disparity, options_);
    previous_left_ = l;
    previous_right_ = r;
    {
      std::lock_guard<std::mutex> lock(mutex_);
      ++*verdictCounter(stats_, s.verdict);
    }
    if (s.verdict != FrameVerdict::kAccepted) continue;
    auto& to = (++accepted_ % options_.guard_every == 0) ? guard_ : ring_;
    to.push_back(Frame{l, r, s.hints});
    const int cap = &to == &guard_ ? options_.guard_frames : options_.ring_frames;
    while (static_cast<int>(to.size()) > cap) to.pop_front();
  }
}

double OnlineAdapter::step() {
  const ModelOptions& model = shipped_.options;
  std::mt19937_64 rng(
      sampleSeed(options_.seed ^ 0x6f6e6c6eULL, static_cast<std::uint64_t>(steps_)));
  const Frame& f = ring_[rng() % ring_.size()];
  const cv::Size s = usableSize(f.left.size(), options_.crop_width, options_.crop_height,
                                static_cast<int>(model.sizeMultiple()));
  const int x0 = static_cast<int>(rng() % static_cast<std::uint64_t>(f.left.cols - s.width + 1));
  const int y0 = static_cast<int>(rng() % static_cast<std::uint64_t>(f.left.rows - s.height + 1));
  const Example e = exampleOf(f.left, f.right, f.hints, cv::Rect({x0, y0}, s), model);
  training_->train();
  if (options_.freeze_batch_norm) keepBatchNormStatistics(*training_);
  SampleContext ctx;
  ctx.mode = model.isBayesian() ? SampleMode::kFlipout : SampleMode::kMean;
  ctx.generator = at::make_generator<at::CPUGeneratorImpl>(
      sampleSeed(options_.seed ^ 0x666c6970ULL, static_cast<std::uint64_t>(steps_)));
  const auto out = training_->forward(e.left, e.right, ctx, e.hints);
  auto loss = torch::zeros({});
  if (options_.photometric_weight > 0)
    loss = loss +
           options_.photometric_weight * photometricLoss(e.left_raw, e.right_raw, out.disparity);
  // As adapt's default: the Laplace NLL of SGBM's checked disparities where the model predicts
  // its scale (the scale head learns from the proxy, as the disparity does), else L1.
  if (options_.proxy_weight > 0)
    loss =
        loss + options_.proxy_weight *
                   (out.log_var.defined() ? kendallLoss(out.disparity, out.log_var, e.proxy, e.mask)
                                          : maskedL1(out.disparity, e.proxy, e.mask));
  if (model.isBayesian()) loss = loss + klTerm() / options_.kl_denominator;
  optimizer_->zero_grad();
  loss.backward();
  optimizer_->step();
  ++steps_;
  ++adapted_steps_;
  return loss.item<double>();
}

GuardDecision OnlineAdapter::guardRound() {
  GuardDecision g;
  g.in_use = judge(in_use_, guard_, shipped_.options);
  g.candidate = judge(training_, guard_, shipped_.options);
  // "No worse": candidate <= in use + |in use| x tolerance (the NLL can be negative).
  const auto noWorse = [&](double candidate, double in_use) {
    return candidate <= in_use + std::abs(in_use) * options_.guard_tolerance;
  };
  g.published = noWorse(g.candidate.photometric, g.in_use.photometric) &&
                noWorse(g.candidate.sgbm_error, g.in_use.sgbm_error) &&
                noWorse(g.candidate.sgbm_nll, g.in_use.sgbm_nll);
  if (g.published) {
    copyState(in_use_, training_);
  } else {
    // Back to the weights in use, with a fresh optimiser: the next round starts from them.
    copyState(training_, in_use_);
    optimizer_ = std::make_unique<torch::optim::RMSprop>(
        training_->parameters(), torch::optim::RMSpropOptions(options_.learning_rate));
  }
  return g;
}

bool OnlineAdapter::work() {
  std::lock_guard<std::mutex> work_lock(work_mutex_);
  const auto t0 = std::chrono::steady_clock::now();
  screenPending();
  bool did = false;
  if (!ring_.empty()) {
    const double loss = step();
    did = true;
    std::lock_guard<std::mutex> lock(mutex_);
    stats_.steps = steps_;
    stats_.last_loss = loss;
  }
  if (did && !guard_.empty() && adapted_steps_ % options_.round_steps == 0) {
    const GuardDecision g = guardRound();
    if (g.published) publish();
    std::lock_guard<std::mutex> lock(mutex_);
    ++stats_.rounds;
    ++(g.published ? stats_.swaps : stats_.rollbacks);
    stats_.last_guard = g;
  }
  std::lock_guard<std::mutex> lock(mutex_);
  stats_.work_seconds +=
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return did;
}

std::shared_ptr<PublishedWeights> OnlineAdapter::snapshot(GcNet& net, long long version) const {
  torch::NoGradGuard no_grad;
  auto w = std::make_shared<PublishedWeights>();
  w->version = version;
  for (const auto& kv : net->named_parameters())
    w->state.emplace_back(kv.key(), kv.value().clone());
  for (const auto& kv : net->named_buffers()) w->state.emplace_back(kv.key(), kv.value().clone());
  return w;
}

void OnlineAdapter::publish() {
  long long version;
  {
    std::lock_guard<std::mutex> lock(mutex_);
    version = published_->version + 1;
  }
  auto w = snapshot(in_use_, version);
  std::lock_guard<std::mutex> lock(mutex_);
  published_ = std::move(w);
  stats_.version = version;
}

std::shared_ptr<const PublishedWeights> OnlineAdapter::published() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return published_;
}

OnlineAdaptationStats OnlineAdapter::stats() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return stats_;
}

void OnlineAdapter::save(const std::string& path) {
  std::lock_guard<std::mutex> work_lock(work_mutex_);
  const OnlineAdaptationStats st = stats();
  CheckpointMeta meta = shipped_.meta;
  meta.name = std::filesystem::path(path).stem().string();
  meta.steps = shipped_.meta.steps + adapted_steps_;
  meta.training = shipped_.meta.training + "; adapted online (no ground truth) from '" +
                  (resumed_from_.empty() ? shipped_.meta.name : resumed_from_) +
                  "': " + std::to_string(adapted_steps_) + " steps on " +
                  std::to_string(st.accepted) + " accepted frames of the robot's own stream (" +
                  std::to_string(st.swaps) + " swaps, " + std::to_string(st.rollbacks) +
                  " rollbacks)";
  const std::string tmp = path + ".tmp";
  saveCheckpoint(tmp, in_use_, meta);
  std::error_code ec;
  std::filesystem::rename(tmp, path, ec);
  if (ec) {
    std::filesystem::remove(tmp, ec);
    throw ModelLoadError("OnlineAdapter::save: cannot rename '" + tmp + "' to '" + path +
                         "': " + ec.message());
  }
}

void OnlineAdapter::resume(const std::string& path) {
  std::lock_guard<std::mutex> work_lock(work_mutex_);
  const LoadedNetwork adapted = loadCheckpoint(path, shipped_.options);
  copyState(in_use_, adapted.net);
  copyState(training_, adapted.net);
  optimizer_ = std::make_unique<torch::optim::RMSprop>(
      training_->parameters(), torch::optim::RMSpropOptions(options_.learning_rate));
  adapted_steps_ = std::max<long long>(0, adapted.meta.steps - shipped_.meta.steps);
  resumed_from_ = adapted.meta.name;
  publish();
}

void OnlineAdapter::reset() {
  std::lock_guard<std::mutex> work_lock(work_mutex_);
  copyState(in_use_, shipped_.net);
  copyState(training_, shipped_.net);
  optimizer_ = std::make_unique<torch::optim::RMSprop>(
      training_->parameters(), torch::optim::RMSpropOptions(options_.learning_rate));
  adapted_steps_ = 0;
  resumed_from_.clear();
  publish();
  std::lock_guard<std::mutex> lock(mutex_);
  ++stats_.resets;
}

}  // namespace bayes_stereo::core
