#include "bayes_stereo/runtime/frame_time_model.hpp"

#include <algorithm>
#include <cmath>
#include <opencv2/imgproc.hpp>
#include <string>
#include <vector>

#include "bayes_stereo/runtime/error.hpp"
#include "bayes_stereo/runtime/upsampling.hpp"

namespace bayes_stereo::core {

namespace {
int rounds(int samples, int workers) {
  return (std::max(1, samples) + std::max(1, workers) - 1) / std::max(1, workers);
}
}  // namespace

double FrameTimeModel::fusionMs(double net_px, const cv::Size& output) const {
  if (ms_per_fusion_px_level <= 0.0 || net_px <= 0.0) return 0.0;
  if (fusion_free_at_scale_1 && (output.area() <= 0 || net_px >= output.area())) return 0.0;
  if (output.area() <= 0) return ms_per_fusion_px_level * net_px * fusion_levels_at_scale_1;
  const double scale = std::min(1.0, std::sqrt(net_px / output.area()));
  return ms_per_fusion_px_level * output.area() * fusion_levels_at_scale_1 / scale;
}

double FrameTimeModel::predict(const cv::Size& net, const cv::Size& output, int t, int w) const {
  const double k = propagation ? 1.0 : static_cast<double>(rounds(t, w)) / rounds(samples, workers);
  return k * (fixed_ms + ms_per_network_px * net.area()) + ms_per_output_px * output.area() +
         fusionMs(net.area(), output);
}

double FrameTimeModel::networkPixelsFor(double ms, const cv::Size& output, int t, int w) const {
  const double k = propagation ? 1.0 : static_cast<double>(rounds(t, w)) / rounds(samples, workers);
  // The fusion's part grows as the network shrinks (SGBM's range is the network's / the scale):
  // a few fixed-point steps from the budget without it.
  auto solve = [&](double fusion) {
    const double left = (ms - ms_per_output_px * output.area() - fusion) / k - fixed_ms;
    if (!(left > 0.0)) return 0.0;
    return ms_per_network_px > 0.0 ? left / ms_per_network_px : 1e12;
  };
  double px = solve(0.0);
  for (int i = 0; i < 8 && px > 0.0 && ms_per_fusion_px_level > 0.0; ++i)
    px = solve(fusionMs(px, output));
  return px;
}

FrameTimeModel fitFrameTimeModel(const TimedFrame& large, const TimedFrame& small, int samples,
                                 int workers, bool propagation) {
  for (const TimedFrame* f : {&large, &small})
    if (!(std::isfinite(f->total_ms) && std::isfinite(f->upsample_ms) && f->total_ms >= 0 &&
          f->upsample_ms >= 0 && f->upsample_ms <= f->total_ms && f->net.area() > 0))
      throw ConfigError("fitFrameTimeModel: a timed frame has no network size or bad times");
  if (large.net.area() <= small.net.area())
    throw ConfigError("fitFrameTimeModel: the frames need two network sizes, the first larger");
  FrameTimeModel m;
  m.samples = samples;
  m.workers = workers;
  m.propagation = propagation;
  const double nl = large.total_ms - large.upsample_ms, ns = small.total_ms - small.upsample_ms;
  const double px_l = large.net.area(), px_s = small.net.area();
  // Timings are noisy: the intercept is kept in [0, nl], so neither part is negative.
  m.fixed_ms = std::clamp(nl - (nl - ns) / (px_l - px_s) * px_l, 0.0, nl);
  m.ms_per_network_px = (nl - m.fixed_ms) / px_l;
  m.ms_per_output_px = large.output.area() > 0 ? large.upsample_ms / large.output.area() : 0.0;
  if (large.fusion_ms > 0.0 && large.fusion_levels > 0 && std::isfinite(large.fusion_ms)) {
    const cv::Size in = large.output.area() > 0 ? large.output : large.net;
    const double scale =
        std::min(1.0, std::sqrt(static_cast<double>(large.net.area()) / in.area()));
    // A slow moment in the frame with the fusion (or a fast one without) must not pass for
    // fusion: it cannot add more than its SGBM thread took.
    const double part = large.fusion_sgbm_ms > 0.0 && std::isfinite(large.fusion_sgbm_ms)
                            ? std::min(large.fusion_ms, large.fusion_sgbm_ms)
                            : large.fusion_ms;
    m.ms_per_fusion_px_level = part / (static_cast<double>(in.area()) * large.fusion_levels);
    m.fusion_levels_at_scale_1 = large.fusion_levels * scale;
  }
  // Known even when the timed part came out 0 (a noisy pair of frames, or a cheap SGBM).
  m.fusion_free_at_scale_1 = large.fusion_reused;
  return m;
}

namespace {

TimedFrame timedFrame(const cv::Mat& l, const StereoEstimate& e) {
  TimedFrame f;
  f.net = scaledSize(l.size(), e.scale);
  f.output = e.upsample_ms > 0 ? l.size() : cv::Size();
  f.total_ms = e.total_ms;
  f.upsample_ms = e.upsample_ms;
  return f;
}

double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  return v[v.size() / 2];
}

}  // namespace

FrameTimeModel measureFrameTimeModel(StereoEstimator& est, const cv::Mat& left,
                                     const cv::Mat& right) {
  const SamplerOptions so = est.options();
  auto timed = [&](const cv::Mat& l, const cv::Mat& r) {
    est.estimate(l, r);  // the size's one-time costs (allocations, oneDNN primitives)
    // The faster of two: a shared host's slow moment lasts longer than one frame.
    StereoEstimate e = est.estimate(l, r);
    if (StereoEstimate again = est.estimate(l, r); again.total_ms < e.total_ms) e = again;
    return timedFrame(l, e);
  };
  cv::Mat ls, rs;
  const cv::Size half(std::max(16, left.cols / 2), std::max(16, left.rows / 2));
  cv::resize(left, ls, half, 0, 0, cv::INTER_AREA);
  cv::resize(right, rs, half, 0, 0, cv::INTER_AREA);
  TimedFrame large, small;
  if (so.sgbm_fusion.enabled) {
    std::vector<double> part, sgbm;
    int levels = 0;
    bool reused = false;
    auto restore = [&] {
      est.setSgbmFusion(true);
      est.setSgbmFusionReuse(so.sgbm_fusion.reuse_prepared_sgbm);
    };
    try {
      // The fusion's own SGBM, as frames at any scale but 1 run it. One untimed frame each way,
      // then three pairs with and without it: the fusion's part is the median difference (a
      // slow moment of the shared host moves both frames of a pair, and one pair's outlier
      // does not carry), the frame without it the fastest of the three.
      est.setSgbmFusionReuse(false);
      est.estimate(left, right);
      est.setSgbmFusion(false);
      est.estimate(left, right);
      StereoEstimate without;
      for (int i = 0; i < 3; ++i) {
        est.setSgbmFusion(true);
        const StereoEstimate w = est.estimate(left, right);
        est.setSgbmFusion(false);
        const StereoEstimate o = est.estimate(left, right);
        part.push_back(w.total_ms - o.total_ms);
        sgbm.push_back(w.fusion_sgbm_ms);
        levels = w.fusion_levels;
        if (i == 0 || o.total_ms < without.total_ms) without = o;
      }
      large = timedFrame(left, without);
      small = timed(ls, rs);
      restore();
      reused = est.estimate(left, right).fusion_reused_sgbm;  // what frames at scale 1 do
    } catch (...) {
      restore();
      throw;
    }
    large.fusion_ms = std::max(0.0, median(part));
    large.fusion_levels = levels;
    large.fusion_reused = reused;
    large.fusion_sgbm_ms = median(sgbm);
  } else {
    large = timed(left, right);
    small = timed(ls, rs);
  }
  const bool propagation = so.uncertainty_mode == UncertaintyMode::kPropagation;
  return fitFrameTimeModel(large, small, so.num_samples, so.num_workers, propagation);
}

}  // namespace bayes_stereo::core
