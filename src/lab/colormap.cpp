#include "bayes_stereo/lab/colormap.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <opencv2/imgproc.hpp>
#include <vector>

namespace bayes_stereo::core {

namespace {
void finiteRange(const cv::Mat& v, double& lo, double& hi) {
  lo = INFINITY;
  hi = -INFINITY;
  for (int y = 0; y < v.rows; ++y)
    for (int x = 0; x < v.cols; ++x) {
      const float f = v.at<float>(y, x);
      if (std::isfinite(f)) {
        lo = std::min(lo, static_cast<double>(f));
        hi = std::max(hi, static_cast<double>(f));
      }
    }
  if (!std::isfinite(lo)) lo = 0.0, hi = 1.0;
  if (hi <= lo) hi = lo + 1.0;
}
}  // namespace

double upperPercentile(const cv::Mat& values, double percentile) {
  std::vector<float> f;
  f.reserve(values.total());
  for (int y = 0; y < values.rows; ++y)
    for (int x = 0; x < values.cols; ++x)
      if (std::isfinite(values.at<float>(y, x))) f.push_back(values.at<float>(y, x));
  if (f.empty()) return 1.0;
  const size_t k = std::min(f.size() - 1, static_cast<size_t>(percentile / 100.0 * f.size()));
  std::nth_element(f.begin(), f.begin() + k, f.end());
  return std::max(1e-6, static_cast<double>(f[k]));
}

cv::Mat colorize(const cv::Mat& values, double lo, double hi) {
  CV_Assert(values.type() == CV_32FC1);
  if (!(hi > lo)) finiteRange(values, lo, hi);
  cv::Mat u8(values.size(), CV_8UC1);
  cv::Mat bad(values.size(), CV_8UC1, cv::Scalar(0));
  const double s = 255.0 / (hi - lo);
  for (int y = 0; y < values.rows; ++y)
    for (int x = 0; x < values.cols; ++x) {
      const float f = values.at<float>(y, x);
      if (!std::isfinite(f)) {
        bad.at<uchar>(y, x) = 255;
        u8.at<uchar>(y, x) = 0;
      } else {
        u8.at<uchar>(y, x) = cv::saturate_cast<uchar>((f - lo) * s);
      }
    }
  cv::Mat out;
  cv::applyColorMap(u8, out, cv::COLORMAP_TURBO);
  out.setTo(cv::Scalar(0, 0, 0), bad);
  return out;
}

cv::Mat colorizeWithBar(const cv::Mat& values, double lo, double hi, const std::string& unit) {
  if (!(hi > lo)) finiteRange(values, lo, hi);
  const cv::Mat img = colorize(values, lo, hi);
  const int bar_w = 16, label_w = 64, h = img.rows;
  cv::Mat canvas(h, img.cols + bar_w + label_w + 6, CV_8UC3, cv::Scalar(255, 255, 255));
  img.copyTo(canvas(cv::Rect(0, 0, img.cols, h)));
  cv::Mat ramp(h, 1, CV_32FC1);
  for (int y = 0; y < h; ++y)
    ramp.at<float>(y) = static_cast<float>(hi - (hi - lo) * y / (h - 1.0));
  cv::Mat bar = colorize(ramp, lo, hi);
  cv::resize(bar, bar, cv::Size(bar_w, h), 0, 0, cv::INTER_NEAREST);
  bar.copyTo(canvas(cv::Rect(img.cols + 4, 0, bar_w, h)));
  const double scale = std::clamp(h / 400.0, 0.3, 0.6);
  for (int i = 0; i <= 4; ++i) {
    const double v = hi - (hi - lo) * i / 4.0;
    char buf[48];
    std::snprintf(buf, sizeof(buf), "%.3g%s", v, i == 0 ? (" " + unit).c_str() : "");
    const int y = std::clamp(static_cast<int>(i / 4.0 * (h - 1)), 10, h - 3);
    cv::putText(canvas, buf, cv::Point(img.cols + bar_w + 6, y), cv::FONT_HERSHEY_SIMPLEX, scale,
                cv::Scalar(0, 0, 0), 1, cv::LINE_AA);
  }
  return canvas;
}

}  // namespace bayes_stereo::core
