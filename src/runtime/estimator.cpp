#include "bayes_stereo/runtime/estimator.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <future>
#include <opencv2/imgproc.hpp>

#include "bayes_stereo/runtime/cpu_runtime.hpp"
#include "bayes_stereo/runtime/error.hpp"
#include "bayes_stereo/runtime/stage_profile.hpp"
#include "bayes_stereo/runtime/timing.hpp"

namespace bayes_stereo::core {

std::string uncertaintyModeName(UncertaintyMode mode) {
  return mode == UncertaintyMode::kPropagation ? "propagation" : "mc";
}

UncertaintyMode parseUncertaintyMode(const std::string& name) {
  if (name == "mc") return UncertaintyMode::kMonteCarlo;
  if (name == "propagation") return UncertaintyMode::kPropagation;
  throw ConfigError("uncertainty_mode = '" + name + "': expected mc or propagation");
}

void SamplerOptions::validate() const {
  if (num_samples < 1)
    throw ConfigError("SamplerOptions.num_samples = " + std::to_string(num_samples) +
                      ": must be >= 1");
  if (num_workers < 1 || num_workers > 64)
    throw ConfigError("SamplerOptions.num_workers = " + std::to_string(num_workers) +
                      ": must be in [1, 64]");
  if (threads_per_worker < 1 || threads_per_worker > 64)
    throw ConfigError("SamplerOptions.threads_per_worker = " + std::to_string(threads_per_worker) +
                      ": must be in [1, 64]");
  if (!(input_scale > 0.0 && input_scale <= 1.0))
    throw ConfigError("SamplerOptions.input_scale = " + std::to_string(input_scale) +
                      ": must be in (0, 1]");
  if (max_input_pixels != 0 && (max_input_pixels < 1024 || max_input_pixels > 100'000'000))
    throw ConfigError("SamplerOptions.max_input_pixels = " + std::to_string(max_input_pixels) +
                      ": must be 0 (no budget) or in [1024, 1e8] px");
  joint_bilateral.validate();
  sgbm_fusion.validate();
}

std::uint64_t sampleSeed(std::uint64_t seed, std::uint64_t index) {
  // SplitMix64 finaliser over a combination of both: nearby (seed, index) pairs give unrelated
  // streams, and (seed, i) never collides with (seed, j) for i != j.
  std::uint64_t z = seed * 0x9E3779B97F4A7C15ULL + (index + 1) * 0xD1B54A32D192ED03ULL;
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
  return z ^ (z >> 31);
}

std::string samplingName(bool antithetic) { return antithetic ? "antithetic" : "independent"; }

bool parseSampling(const std::string& name) {
  if (name == "antithetic") return true;
  if (name == "independent") return false;
  throw ConfigError("sampling = '" + name + "': expected antithetic or independent");
}

SampleDraw sampleDraw(std::uint64_t seed, std::uint64_t index, bool antithetic) {
  if (!antithetic) return {sampleSeed(seed, index), false};
  return {sampleSeed(seed, index / 2), index % 2 == 1};
}

void MonteCarloAccumulator::add(const cv::Mat& disparity, const cv::Mat& variance) {
  if (disparity.type() != CV_32FC1 || variance.type() != CV_32FC1 ||
      disparity.size() != variance.size())
    throw InputError("MonteCarloAccumulator::add: expected two CV_32FC1 maps of one size");
  if (count_ == 0) {
    mean_ = cv::Mat::zeros(disparity.size(), CV_64FC1);
    m2_ = cv::Mat::zeros(disparity.size(), CV_64FC1);
    var_sum_ = cv::Mat::zeros(disparity.size(), CV_64FC1);
  } else if (disparity.size() != mean_.size()) {
    throw InputError("MonteCarloAccumulator::add: sample size changed within a frame");
  }
  ++count_;
  const double inv_n = 1.0 / count_;
  for (int y = 0; y < disparity.rows; ++y) {
    const float* d = disparity.ptr<float>(y);
    const float* v = variance.ptr<float>(y);
    double* m = mean_.ptr<double>(y);
    double* s = m2_.ptr<double>(y);
    double* vs = var_sum_.ptr<double>(y);
    for (int x = 0; x < disparity.cols; ++x) {
      // Welford: numerically stable, one pass, memory independent of T.
      const double delta = d[x] - m[x];
      m[x] += delta * inv_n;
      s[x] += delta * (d[x] - m[x]);
      vs[x] += v[x];
    }
  }
}

void MonteCarloAccumulator::finish(StereoEstimate& out) const {
  if (count_ == 0) throw InputError("MonteCarloAccumulator::finish: no samples were added");
  mean_.convertTo(out.disparity, CV_32F);
  m2_.convertTo(out.epistemic_variance, CV_32F, 1.0 / count_);
  var_sum_.convertTo(out.aleatoric_variance, CV_32F, 1.0 / count_);
  // Rounding in Welford can leave -1e-17; a variance is never negative.
  out.epistemic_variance = cv::max(out.epistemic_variance, 0.0);
  out.aleatoric_variance = cv::max(out.aleatoric_variance, 0.0);
  out.variance = out.aleatoric_variance + out.epistemic_variance;
  out.samples = count_;
}

StereoEstimator::StereoEstimator(std::shared_ptr<SampleSource> source,
                                 const SamplerOptions& options)
    : source_(std::move(source)), options_(options) {
  if (!source_) throw ConfigError("StereoEstimator: no sample source given");
  options_.validate();
  if (options_.uncertainty_mode == UncertaintyMode::kPropagation && !source_->supportsPropagation())
    throw ConfigError("uncertainty_mode = propagation: the sample source does not support it");
  workers_.reserve(options_.num_workers);
  for (int w = 0; w < options_.num_workers; ++w)
    workers_.emplace_back(&StereoEstimator::workerLoop, this, w);
}

StereoEstimator::~StereoEstimator() {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    stop_ = true;
  }
  work_cv_.notify_all();
  for (auto& t : workers_) t.join();
}

void StereoEstimator::setNumSamples(int num_samples) {
  if (num_samples < 1)
    throw ConfigError("SamplerOptions.num_samples = " + std::to_string(num_samples) +
                      ": must be >= 1");
  std::lock_guard<std::mutex> lock(mutex_);
  options_.num_samples = num_samples;
}

void StereoEstimator::setSgbmFusion(bool enabled) {
  std::lock_guard<std::mutex> lock(mutex_);
  options_.sgbm_fusion.enabled = enabled;
}

void StereoEstimator::setSgbmFusionReuse(bool reuse) {
  std::lock_guard<std::mutex> lock(mutex_);
  options_.sgbm_fusion.reuse_prepared_sgbm = reuse;
}

void StereoEstimator::setUncertaintyMode(UncertaintyMode mode) {
  if (mode == UncertaintyMode::kPropagation && !source_->supportsPropagation())
    throw ConfigError("uncertainty_mode = propagation: the sample source does not support it");
  std::lock_guard<std::mutex> lock(mutex_);
  options_.uncertainty_mode = mode;
}

SamplerOptions StereoEstimator::options() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return options_;
}

void StereoEstimator::workerLoop(int /*worker_index*/) {
  source_->initWorkerThread(options_.threads_per_worker);
  std::uint64_t seen_job = 0;
  std::unique_lock<std::mutex> lock(mutex_);
  while (true) {
    work_cv_.wait(lock,
                  [&] { return stop_ || (job_id_ != seen_job && next_sample_ < job_samples_); });
    if (stop_) return;
    const std::uint64_t job = job_id_;
    const int index = next_sample_++;
    if (next_sample_ >= job_samples_) seen_job = job_id_;
    const SampleDraw draw =
        sampleDraw(options_.seed, static_cast<std::uint64_t>(index), options_.antithetic);
    ++in_flight_;
    lock.unlock();
    Slot slot{job, index, {}, {}};
    std::string error;
    try {
      source_->predict(draw, slot.disparity, slot.variance);
    } catch (const std::exception& e) {
      error = "sample " + std::to_string(index) + ": " + firstLine(e.what());
    } catch (...) {
      error = "sample " + std::to_string(index) + ": unknown exception";
    }
    lock.lock();
    --in_flight_;
    if (!error.empty()) {
      // Cancel the frame: no worker takes another of its samples.
      if (worker_error_.empty()) worker_error_ = error;
      if (job == job_id_) next_sample_ = job_samples_;
    } else if (job == job_id_) {
      finished_.push_back(std::move(slot));
    }
    done_cv_.notify_all();
  }
}

namespace {
cv::Mat checkImage(const cv::Mat& img, const char* which) {
  if (img.empty()) throw InputError(std::string(which) + " image is empty");
  if (img.depth() != CV_8U || (img.channels() != 1 && img.channels() != 3 && img.channels() != 4))
    throw InputError(std::string(which) + " image has unsupported type " +
                     cv::typeToString(img.type()) + " (expected 8-bit mono, BGR or BGRA)");
  return img;
}
}  // namespace

void StereoEstimator::runSamples(const SamplerOptions& opts, StereoEstimate& out) {
  const int samples = source_->stochastic() ? opts.num_samples : 1;
  MonteCarloAccumulator acc;
  {
    std::unique_lock<std::mutex> lock(mutex_);
    finished_.clear();
    worker_error_.clear();
    job_samples_ = samples;
    next_sample_ = 0;
    ++job_id_;
    work_cv_.notify_all();
    // Reduce in index order so the bits do not depend on which worker finished first; at most
    // W results wait here, so memory stays independent of T.
    std::string reduce_error;
    for (int want = 0; want < samples; ++want) {
      std::vector<Slot>::iterator it;
      done_cv_.wait(lock, [&] {
        if (!worker_error_.empty()) return true;
        it = std::find_if(finished_.begin(), finished_.end(),
                          [&](const Slot& s) { return s.index == want && s.job == job_id_; });
        return it != finished_.end();
      });
      if (!worker_error_.empty()) break;
      Slot slot = std::move(*it);
      finished_.erase(it);
      lock.unlock();
      try {
        StageTimer t("frame.mc_reduce");
        acc.add(slot.disparity, slot.variance);
      } catch (const std::exception& e) {
        reduce_error =
            "sample " + std::to_string(want) + " cannot be reduced: " + firstLine(e.what());
      }
      lock.lock();
      if (!reduce_error.empty()) break;
    }
    if (!worker_error_.empty() || !reduce_error.empty()) {
      // Cancel what is left of this frame and wait for the samples in flight (they read the
      // prepared pair, which the next frame's prepare() replaces), so nothing of this frame
      // reaches the next one.
      next_sample_ = job_samples_;
      done_cv_.wait(lock, [&] { return in_flight_ == 0; });
      finished_.clear();
      const std::string what = !worker_error_.empty() ? worker_error_ : reduce_error;
      worker_error_.clear();
      throw ModelError("the model failed on a valid input (" + what + "); frame dropped");
    }
  }
  acc.finish(out);
  if (!source_->stochastic()) out.epistemic_variance.setTo(0.0f);
}

void StereoEstimator::setCallerThreads(int threads) {
  // Only when it changes: LibTorch's set_num_threads also rebuilds its pthreadpool.
  if (caller_thread_ == std::this_thread::get_id() && caller_threads_ == threads) return;
  source_->initWorkerThread(threads);
  caller_thread_ = std::this_thread::get_id();
  caller_threads_ = threads;
}

void StereoEstimator::runPropagation(StereoEstimate& out) {
  try {
    source_->propagate(out.disparity, out.aleatoric_variance, out.epistemic_variance);
  } catch (const Error&) {
    throw;
  } catch (const std::exception& e) {
    throw ModelError("the model failed on a valid input (" + firstLine(e.what()) +
                     "); frame dropped");
  }
  out.aleatoric_variance = cv::max(out.aleatoric_variance, 0.0);
  out.epistemic_variance = cv::max(out.epistemic_variance, 0.0);
  out.variance = out.aleatoric_variance + out.epistemic_variance;
  out.samples = 1;
}

void StereoEstimator::toInputSize(const SamplerOptions& opts, const cv::Mat& left_in,
                                  const cv::Mat& left, double scale, StereoEstimate& out) const {
  const double k = source_->outputScale();
  if (scale == 1.0 && k == 1.0) return;
  StageTimer t("frame.upsample");
  const auto t0 = std::chrono::steady_clock::now();
  const cv::Point2d ratio(k * left.cols / left_in.cols, k * left.rows / left_in.rows);
  const cv::Mat guide = opts.upsampling == UpsampleMethod::kJointBilateral
                            ? coarseGuide(left, static_cast<int>(std::lround(1.0 / k)))
                            : cv::Mat();
  // At the head's grid the sampled disparities vary with the cost volume's phase: their
  // variance carries its grid (a pattern of 8 network px), which a local mean removes.
  if (k != 1.0) out.epistemic_variance = binomialLowPass(out.epistemic_variance);
  DisparityMaps m{out.disparity, out.aleatoric_variance, out.epistemic_variance};
  m = upsampleMixture(m, left_in.size(), 1.0 / scale, opts.upsampling, left_in, guide,
                      opts.joint_bilateral, ratio);
  out.disparity = m.disparity;
  out.aleatoric_variance = m.aleatoric_variance;
  out.epistemic_variance = m.epistemic_variance;
  out.variance = out.aleatoric_variance + out.epistemic_variance;
  out.upsample_ms = msSince(t0);
}

int StereoEstimator::fusionRange(double scale) const {
  // SGBM searches the range the network covers at the input's size (its range / the scale); a
  // source that does not say searches the largest range SGBM takes.
  const int range = source_->disparityRange();
  if (range <= 0) return 1024;
  return std::clamp(static_cast<int>(std::ceil(range / scale)), 16, 1024);
}

void StereoEstimator::fuseWithSgbm(const SamplerOptions& opts, const cv::Mat& measured,
                                   StereoEstimate& out) const {
  StageTimer t("frame.sgbm_fusion");
  DisparityMaps m{out.disparity, out.aleatoric_variance, out.epistemic_variance};
  const SgbmFusionStats s = fuseCheckedDisparity(m, measured, opts.sgbm_fusion);
  out.variance = out.aleatoric_variance + out.epistemic_variance;
  out.fused_fraction = s.pixels > 0 ? static_cast<double>(s.fused) / s.pixels : 0.0;
}

std::future<cv::Mat> StereoEstimator::startFusionSgbm(const cv::Mat& left_in,
                                                      const cv::Mat& right_in, int range,
                                                      bool beside, double* sgbm_ms) const {
  // The fusion's SGBM needs only the input pair. In MC mode it runs beside the network's samples
  // (their workers hold the cores, but SGBM fills their idle moments and the rounds'
  // stragglers), and is joined before the fusion. A propagation pass holds both cores with
  // intra-op threads that meet at every layer's barrier: while they spin there, an SGBM beside
  // them slows each barrier, so then it runs when joined, after the pass; with a passive wait
  // policy (the node's launch files) they sleep and it fills those moments
  // (docs/history/2026-12-25-fusion-reuses-the-hints.md).
  const auto policy = beside ? std::launch::async : std::launch::deferred;
  return std::async(policy, [&left_in, &right_in, range, sgbm_ms] {
    StageTimer t("frame.sgbm_fusion.sgbm");
    const auto t0 = std::chrono::steady_clock::now();
    cv::Mat m = checkedSgbmDisparity(left_in, right_in, range);
    *sgbm_ms = msSince(t0);
    return m;
  });
}

void StereoEstimator::startFusion(const SamplerOptions& opts, const cv::Mat& left_in,
                                  const cv::Mat& right_in, double scale, bool propagation,
                                  FusionJob& job) const {
  if (!opts.sgbm_fusion.enabled) return;
  job.levels = fusionRange(scale);
  // At the input's own size the fusion's SGBM is the guided network's hints' (the same function
  // of the same pair over the same range): taken from prepare() rather than run twice. A BGRA
  // pair is not: the fusion converts it, prepare() does not.
  if (opts.sgbm_fusion.reuse_prepared_sgbm && scale == 1.0 && left_in.channels() != 4)
    job.measured = source_->preparedCheckedSgbm(job.levels);
  job.reused = !job.measured.empty();
  if (!job.reused)
    job.pending =
        startFusionSgbm(left_in, right_in, job.levels, !propagation || passive_wait_, &job.sgbm_ms);
}

void StereoEstimator::finishFusion(const SamplerOptions& opts, FusionJob& job,
                                   StereoEstimate& out) const {
  if (job.pending.valid()) {
    try {
      job.measured = job.pending.get();
    } catch (const Error&) {
      throw;
    } catch (const std::exception& e) {
      throw InputError("the fusion's SGBM failed on the pair: " + firstLine(e.what()));
    }
  }
  fuseWithSgbm(opts, job.measured, out);
  out.fusion_levels = job.levels;
  out.fusion_reused_sgbm = job.reused;
  out.fusion_sgbm_ms = job.sgbm_ms;
}

StereoEstimate StereoEstimator::estimate(const cv::Mat& left_in, const cv::Mat& right_in) {
  const auto t0 = std::chrono::steady_clock::now();
  checkImage(left_in, "left");
  checkImage(right_in, "right");
  if (left_in.size() != right_in.size())
    throw InputError("left/right size mismatch: " + std::to_string(left_in.cols) + "x" +
                     std::to_string(left_in.rows) + " vs " + std::to_string(right_in.cols) + "x" +
                     std::to_string(right_in.rows));
  const SamplerOptions opts = options();
  cv::Mat left = left_in, right = right_in;
  const double scale =
      budgetScale(left_in.cols, left_in.rows, opts.input_scale, opts.max_input_pixels);
  StageTimer frame_timer("frame");
  if (scale != 1.0) {
    StageTimer t("frame.resize");
    const cv::Size scaled = scaledSize(left_in.size(), scale);
    cv::resize(left_in, left, scaled, 0, 0, cv::INTER_AREA);
    cv::resize(right_in, right, scaled, 0, 0, cv::INTER_AREA);
  }
  // The calling thread's intra-op threads: in propagation mode it runs the pass with the
  // threads of all the workers; in MC mode the workers own the cores, and it keeps one, because
  // OpenMP's idle threads busy-wait for a while after each parallel region: a caller with two
  // threads had its idle one spinning beside the workers, ~3% of the cores in a T=8 frame
  // (docs/history/2026-12-speed-log.md).
  const bool propagation =
      opts.uncertainty_mode == UncertaintyMode::kPropagation && source_->stochastic();
  setCallerThreads(propagation ? opts.num_workers * opts.threads_per_worker : 1);
  try {
    StageTimer t("frame.prepare");
    source_->prepare(left, right);
  } catch (const Error&) {
    throw;
  } catch (const std::exception& e) {
    throw InputError("cannot prepare the pair: " + firstLine(e.what()));
  }

  FusionJob fusion;
  startFusion(opts, left_in, right_in, scale, propagation, fusion);
  StereoEstimate out;
  {
    StageTimer t(propagation ? "frame.propagation" : "frame.mc_samples");
    if (propagation)
      runPropagation(out);
    else
      runSamples(opts, out);
  }
  // Post-hoc calibration (sigma_scale^2 of the checkpoint): one factor for both terms, so the
  // published variances are the calibrated ones and their sum stays the total.
  const double vscale = source_->varianceScale();
  if (vscale != 1.0) {
    out.aleatoric_variance *= vscale;
    out.epistemic_variance *= vscale;
    out.variance = out.aleatoric_variance + out.epistemic_variance;
  }
  toInputSize(opts, left_in, left, scale, out);
  if (opts.sgbm_fusion.enabled) finishFusion(opts, fusion, out);
  out.scale = scale;
  out.total_ms = msSince(t0);
  out.ms_per_sample = out.total_ms / out.samples;
  return out;
}

}  // namespace bayes_stereo::core
