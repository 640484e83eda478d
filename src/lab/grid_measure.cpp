#include "bayes_stereo/lab/grid_measure.hpp"

#include <algorithm>
#include <cmath>
#include <tuple>
#include <opencv2/imgproc.hpp>
#include <vector>

#include "bayes_stereo/runtime/error.hpp"

namespace bayes_stereo::core {

double GridRatios::worst() const { return std::max({x2, x4, y2, y4}); }

namespace {
constexpr double kPi = 3.14159265358979323846;

// Power at periods 2 and 4 of each row of `hp` (CV_64FC1, cols a multiple of 4), row-averaged,
// over the median of the neighbouring bins (k +- 2..m, inside (0, N/2]).
std::pair<double, double> rowRatios(const cv::Mat& hp) {
  const int n = hp.cols;
  cv::Mat windowed = hp.clone();
  for (int y = 0; y < windowed.rows; ++y) {
    double* r = windowed.ptr<double>(y);
    for (int x = 0; x < n; ++x) r[x] *= 0.5 - 0.5 * std::cos(2.0 * kPi * x / n);  // periodic Hann
  }
  cv::Mat spectrum;
  cv::dft(windowed, spectrum, cv::DFT_ROWS | cv::DFT_COMPLEX_OUTPUT);
  std::vector<double> power(n / 2 + 1, 0.0);
  for (int y = 0; y < spectrum.rows; ++y) {
    const cv::Vec2d* s = spectrum.ptr<cv::Vec2d>(y);
    for (int k = 0; k <= n / 2; ++k) power[k] += s[k][0] * s[k][0] + s[k][1] * s[k][1];
  }
  const int m = std::max(4, n / 32);
  auto ratio = [&](int k) {
    std::vector<double> around;
    for (int j = k - m; j <= k + m; ++j)
      if (std::abs(j - k) >= 2 && j > 0 && j <= n / 2) around.push_back(power[j]);
    std::nth_element(around.begin(), around.begin() + around.size() / 2, around.end());
    const double med = around[around.size() / 2];
    if (med <= 0.0) return power[k] > 0.0 ? 1e9 : 1.0;  // a constant map has no grid
    return power[k] / med;
  };
  return {ratio(n / 2), ratio(n / 4)};
}
}  // namespace

GridRatios gridRatios(const cv::Mat& map) {
  if (map.type() != CV_32FC1)
    throw InputError("gridRatios: expected a CV_32FC1 map, got " + cv::typeToString(map.type()));
  if (map.rows < 32 || map.cols < 32)
    throw InputError("gridRatios: the map is " + std::to_string(map.cols) + "x" +
                     std::to_string(map.rows) + " px, at least 32x32 needed");
  cv::Mat m = map(cv::Rect(0, 0, map.cols / 4 * 4, map.rows / 4 * 4)).clone();
  cv::patchNaNs(m, 0.0);
  m.setTo(0.0f, (m > 1e30f) | (m < -1e30f));  // infinities
  cv::Mat d, blur;
  m.convertTo(d, CV_64F);
  cv::GaussianBlur(d, blur, cv::Size(0, 0), 4.0, 4.0, cv::BORDER_REFLECT);
  const cv::Mat hp = d - blur;
  GridRatios r;
  std::tie(r.x2, r.x4) = rowRatios(hp);
  std::tie(r.y2, r.y4) = rowRatios(hp.t());
  return r;
}

void GridAccumulator::add(const GridRatios& r) {
  sum_.x2 += r.x2, sum_.x4 += r.x4, sum_.y2 += r.y2, sum_.y4 += r.y4;
  ++n_;
}

GridRatios GridAccumulator::mean() const {
  if (n_ == 0) return {};
  return {sum_.x2 / n_, sum_.x4 / n_, sum_.y2 / n_, sum_.y4 / n_};
}

}  // namespace bayes_stereo::core
