#include "bayes_stereo/runtime/viz.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <opencv2/imgproc.hpp>
#include <stdexcept>

namespace bayes_stereo::core {

RunningRange::RunningRange(double lo_percentile, double hi_percentile, double smoothing)
    : lo_pct_(lo_percentile), hi_pct_(hi_percentile), smoothing_(smoothing) {
  if (!(lo_percentile >= 0.0 && lo_percentile < hi_percentile && hi_percentile <= 100.0) ||
      !(smoothing >= 0.0 && smoothing < 1.0))
    throw std::invalid_argument("RunningRange: need 0 <= lo < hi <= 100 and smoothing in [0, 1)");
}

double RunningRange::percentile(const cv::Mat& values, const cv::Mat& valid, double pct) {
  CV_Assert(values.type() == CV_32FC1 && (valid.empty() || valid.size() == values.size()));
  const std::size_t total = values.total();
  const std::size_t step = std::max<std::size_t>(1, total / 20000);
  std::vector<float> v;
  v.reserve(total / step + 1);
  std::size_t i = 0;
  for (int y = 0; y < values.rows; ++y) {
    const float* p = values.ptr<float>(y);
    const std::uint8_t* m = valid.empty() ? nullptr : valid.ptr<std::uint8_t>(y);
    for (int x = 0; x < values.cols; ++x, ++i) {
      if (i % step) continue;
      if ((m && !m[x]) || !std::isfinite(p[x])) continue;
      v.push_back(p[x]);
    }
  }
  if (v.empty()) return std::numeric_limits<double>::quiet_NaN();
  const std::size_t k =
      std::min(v.size() - 1, static_cast<std::size_t>(std::lround(pct / 100.0 * (v.size() - 1))));
  std::nth_element(v.begin(), v.begin() + k, v.end());
  return v[k];
}

void RunningRange::update(const cv::Mat& values, const cv::Mat& valid) {
  const double lo = percentile(values, valid, lo_pct_);
  double hi = percentile(values, valid, hi_pct_);
  if (!std::isfinite(lo) || !std::isfinite(hi)) return;
  const double min_span = std::max(std::abs(lo) * 1e-3, 1e-6);
  if (hi - lo < min_span) hi = lo + min_span;
  if (!initialised_) {
    lo_ = lo;
    hi_ = hi;
    initialised_ = true;
  } else {
    lo_ = smoothing_ * lo_ + (1.0 - smoothing_) * lo;
    hi_ = smoothing_ * hi_ + (1.0 - smoothing_) * hi;
  }
  if (hi_ - lo_ < min_span) hi_ = lo_ + min_span;
}

cv::Mat mosaic2x2(const std::vector<cv::Mat>& tiles, const std::vector<std::string>& captions,
                  int tile_width) {
  CV_Assert(tile_width >= 16 && tiles.size() <= 4);
  int tile_height = 16;
  for (const cv::Mat& t : tiles)
    if (!t.empty())
      tile_height = std::max(tile_height, static_cast<int>(std::lround(static_cast<double>(t.rows) *
                                                                       tile_width / t.cols)));
  cv::Mat out(2 * tile_height, 2 * tile_width, CV_8UC3, cv::Scalar(0, 0, 0));
  const double font = std::max(0.35, tile_width / 640.0);
  const int band = static_cast<int>(std::lround(22 * font / 0.6));
  for (std::size_t i = 0; i < tiles.size(); ++i) {
    if (tiles[i].empty()) continue;
    CV_Assert(tiles[i].type() == CV_8UC3);
    const cv::Rect cell(static_cast<int>(i % 2) * tile_width, static_cast<int>(i / 2) * tile_height,
                        tile_width, tile_height);
    cv::Mat resized;
    const int h =
        std::min(tile_height, static_cast<int>(std::lround(static_cast<double>(tiles[i].rows) *
                                                           tile_width / tiles[i].cols)));
    cv::resize(tiles[i], resized, cv::Size(tile_width, std::max(1, h)), 0, 0, cv::INTER_AREA);
    resized.copyTo(out(cv::Rect(cell.x, cell.y, resized.cols, resized.rows)));
    if (i < captions.size() && !captions[i].empty()) {
      cv::Mat top = out(cv::Rect(cell.x, cell.y, cell.width, std::min(band, cell.height)));
      top *= 0.35;  // darken under the text so it reads on any colour
      cv::putText(out, captions[i], cv::Point(cell.x + 6, cell.y + band - band / 4),
                  cv::FONT_HERSHEY_SIMPLEX, font, cv::Scalar(255, 255, 255), 1, cv::LINE_AA);
    }
  }
  return out;
}

}  // namespace bayes_stereo::core
