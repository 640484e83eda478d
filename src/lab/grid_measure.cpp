#include "bayes_stereo/lab/grid_measure.hpp"

#include <algorithm>
#include <cmath>
#include <opencv2/imgproc.hpp>
#include <vector>

#include "bayes_stereo/runtime/error.hpp"

namespace bayes_stereo::core {

double GridRatios::worst() const { return std::max({x2, x4, x8, y2, y4, y8}); }

namespace {
constexpr double kPi = 3.14159265358979323846;

// The row-averaged periodogram of `hp` (CV_64FC1, each row Hann-windowed) at frequency f
// (cycles per row, need not be a whole number).
double powerAt(const cv::Mat& hp, double f) {
  const int n = hp.cols;
  std::vector<double> c(n), s(n);
  for (int x = 0; x < n; ++x) {
    const double w = 0.5 - 0.5 * std::cos(2.0 * kPi * x / n);  // periodic Hann
    c[x] = w * std::cos(2.0 * kPi * f * x / n);
    s[x] = w * std::sin(2.0 * kPi * f * x / n);
  }
  double p = 0.0;
  for (int y = 0; y < hp.rows; ++y) {
    const double* r = hp.ptr<double>(y);
    double re = 0.0, im = 0.0;
    for (int x = 0; x < n; ++x) re += r[x] * c[x], im += r[x] * s[x];
    p += re * re + im * im;
  }
  return p;
}

// The power at period `period` px over the median power at the neighbouring frequencies
// f +- 2..m (inside (0, n/2]); 1 when the row is too short to hold that period 8 times.
double ratioAt(const cv::Mat& hp, double period) {
  const int n = hp.cols;
  const double f = n / period;
  if (f < 8.0 || f > n / 2.0 + 1e-9) return 1.0;
  const int m = std::max(4, n / 32);
  std::vector<double> around;
  for (int j = -m; j <= m; ++j) {
    const double g = f + j;
    if (std::abs(j) >= 2 && g > 0.0 && g <= n / 2.0 + 1e-9) around.push_back(powerAt(hp, g));
  }
  if (around.empty()) return 1.0;
  std::nth_element(around.begin(), around.begin() + around.size() / 2, around.end());
  const double med = around[around.size() / 2], p = powerAt(hp, f);
  if (med <= 0.0) return p > 0.0 ? 1e9 : 1.0;  // a constant map has no grid
  return p / med;
}
}  // namespace

GridRatios gridRatios(const cv::Mat& map, double period_scale) {
  if (map.type() != CV_32FC1)
    throw InputError("gridRatios: expected a CV_32FC1 map, got " + cv::typeToString(map.type()));
  if (map.rows < 32 || map.cols < 32)
    throw InputError("gridRatios: the map is " + std::to_string(map.cols) + "x" +
                     std::to_string(map.rows) + " px, at least 32x32 needed");
  if (!(std::isfinite(period_scale) && period_scale > 0.0 && period_scale <= 1.0))
    throw InputError("gridRatios: period_scale " + std::to_string(period_scale) +
                     " must be in (0, 1]");
  cv::Mat m = map.clone();
  cv::patchNaNs(m, 0.0);
  m.setTo(0.0f, (m > 1e30f) | (m < -1e30f));  // infinities
  cv::Mat d, blur;
  m.convertTo(d, CV_64F);
  cv::GaussianBlur(d, blur, cv::Size(0, 0), 4.0, 4.0, cv::BORDER_REFLECT);
  const cv::Mat hp = d - blur, hpt = hp.t();
  const double k = 1.0 / period_scale;
  GridRatios r;
  r.x2 = ratioAt(hp, 2 * k), r.x4 = ratioAt(hp, 4 * k), r.x8 = ratioAt(hp, 8 * k);
  r.y2 = ratioAt(hpt, 2 * k), r.y4 = ratioAt(hpt, 4 * k), r.y8 = ratioAt(hpt, 8 * k);
  return r;
}

void GridAccumulator::add(const GridRatios& r) {
  sum_.x2 += r.x2, sum_.x4 += r.x4, sum_.x8 += r.x8;
  sum_.y2 += r.y2, sum_.y4 += r.y4, sum_.y8 += r.y8;
  ++n_;
}

GridRatios GridAccumulator::mean() const {
  if (n_ == 0) return {};
  return {sum_.x2 / n_, sum_.x4 / n_, sum_.x8 / n_, sum_.y2 / n_, sum_.y4 / n_, sum_.y8 / n_};
}

}  // namespace bayes_stereo::core
