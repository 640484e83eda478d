#include "bayes_stereo/runtime/frame_time_model.hpp"

#include <algorithm>
#include <cmath>
#include <opencv2/imgproc.hpp>
#include <string>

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
    m.ms_per_fusion_px_level =
        large.fusion_ms / (static_cast<double>(in.area()) * large.fusion_levels);
    m.fusion_levels_at_scale_1 = large.fusion_levels * scale;
  }
  return m;
}

FrameTimeModel measureFrameTimeModel(StereoEstimator& est, const cv::Mat& left,
                                     const cv::Mat& right) {
  const SamplerOptions so = est.options();
  auto timed = [&](const cv::Mat& l, const cv::Mat& r, StereoEstimate* kept) {
    est.estimate(l, r);  // the size's one-time costs (allocations, oneDNN primitives)
    // The faster of two: a shared host's slow moment lasts longer than one frame.
    StereoEstimate e = est.estimate(l, r);
    if (StereoEstimate again = est.estimate(l, r); again.total_ms < e.total_ms) e = again;
    if (kept) *kept = e;
    TimedFrame f;
    f.net = scaledSize(l.size(), e.scale);
    f.output = e.upsample_ms > 0 ? l.size() : cv::Size();
    f.total_ms = e.total_ms;
    f.upsample_ms = e.upsample_ms;
    return f;
  };
  cv::Mat ls, rs;
  const cv::Size half(std::max(16, left.cols / 2), std::max(16, left.rows / 2));
  cv::resize(left, ls, half, 0, 0, cv::INTER_AREA);
  cv::resize(right, rs, half, 0, 0, cv::INTER_AREA);
  TimedFrame large, small;
  if (so.sgbm_fusion.enabled) {
    StereoEstimate fused;
    const TimedFrame with = timed(left, right, &fused);
    est.setSgbmFusion(false);
    try {
      large = timed(left, right, nullptr);
      small = timed(ls, rs, nullptr);
    } catch (...) {
      est.setSgbmFusion(true);
      throw;
    }
    est.setSgbmFusion(true);
    large.fusion_ms = std::max(0.0, with.total_ms - large.total_ms);
    large.fusion_levels = fused.fusion_levels;
  } else {
    large = timed(left, right, nullptr);
    small = timed(ls, rs, nullptr);
  }
  const bool propagation = so.uncertainty_mode == UncertaintyMode::kPropagation;
  return fitFrameTimeModel(large, small, so.num_samples, so.num_workers, propagation);
}

}  // namespace bayes_stereo::core
