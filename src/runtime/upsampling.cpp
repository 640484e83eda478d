#include "bayes_stereo/runtime/upsampling.hpp"

#include <algorithm>
#include <cmath>
#include <opencv2/imgproc.hpp>
#include <vector>

#include "bayes_stereo/runtime/error.hpp"

namespace bayes_stereo::core {

std::string upsampleMethodName(UpsampleMethod method) {
  return method == UpsampleMethod::kJointBilateral ? "joint_bilateral" : "bilinear";
}

UpsampleMethod parseUpsampleMethod(const std::string& name) {
  if (name == "bilinear") return UpsampleMethod::kBilinear;
  if (name == "joint_bilateral") return UpsampleMethod::kJointBilateral;
  throw ConfigError("upsampling = '" + name + "': expected bilinear or joint_bilateral");
}

void JointBilateralOptions::validate() const {
  if (!(std::isfinite(sigma_space) && sigma_space > 0.0 && sigma_space <= 16.0))
    throw ConfigError("JointBilateralOptions.sigma_space = " + std::to_string(sigma_space) +
                      ": must be in (0, 16] px");
  if (!(std::isfinite(sigma_colour) && sigma_colour > 0.0 && sigma_colour <= 1000.0))
    throw ConfigError("JointBilateralOptions.sigma_colour = " + std::to_string(sigma_colour) +
                      ": must be in (0, 1000] grey levels");
}

namespace {

void checkMaps(const DisparityMaps& m) {
  const cv::Size s = m.disparity.size();
  for (const cv::Mat* p : {&m.disparity, &m.aleatoric_variance, &m.epistemic_variance})
    if (p->type() != CV_32FC1 || p->size() != s || p->empty())
      throw InputError("upsampleMixture: expected three non-empty CV_32FC1 maps of one size");
}

// Output pixel of the mixture sums (all divided by the weight sum already).
struct Mixed {
  double d, d2, a, e;
};

void store(const Mixed& m, double factor, float* d, float* a, float* e) {
  const double spread = std::max(0.0, m.d2 - m.d * m.d);
  d[0] = static_cast<float>(m.d * factor);
  a[0] = static_cast<float>((m.a + spread) * factor * factor);
  e[0] = static_cast<float>(m.e * factor * factor);
}

DisparityMaps bilinearMixture(const DisparityMaps& c, cv::Size full, double factor) {
  cv::Mat d, a, e;
  c.disparity.convertTo(d, CV_64F);
  c.aleatoric_variance.convertTo(a, CV_64F);
  c.epistemic_variance.convertTo(e, CV_64F);
  cv::Mat d2 = d.mul(d), ud, ud2, ua, ue;
  cv::resize(d, ud, full, 0, 0, cv::INTER_LINEAR);
  cv::resize(d2, ud2, full, 0, 0, cv::INTER_LINEAR);
  cv::resize(a, ua, full, 0, 0, cv::INTER_LINEAR);
  cv::resize(e, ue, full, 0, 0, cv::INTER_LINEAR);
  DisparityMaps out;
  out.disparity.create(full, CV_32FC1);
  out.aleatoric_variance.create(full, CV_32FC1);
  out.epistemic_variance.create(full, CV_32FC1);
  for (int y = 0; y < full.height; ++y)
    for (int x = 0; x < full.width; ++x)
      store({ud.at<double>(y, x), ud2.at<double>(y, x), ua.at<double>(y, x), ue.at<double>(y, x)},
            factor, &out.disparity.at<float>(y, x), &out.aleatoric_variance.at<float>(y, x),
            &out.epistemic_variance.at<float>(y, x));
  return out;
}

// The 4 coarse indices around output coordinate i (of n) on a grid of nc, and their spatial
// weights: the coarse position of i's centre is (i + 0.5) nc / n - 0.5.
struct Taps {
  int index[4];
  double weight[4];
};

std::vector<Taps> taps(int n, int nc, double sigma) {
  std::vector<Taps> t(static_cast<size_t>(n));
  const double s = static_cast<double>(nc) / n;
  for (int i = 0; i < n; ++i) {
    const double u = (i + 0.5) * s - 0.5;
    const int first = static_cast<int>(std::floor(u)) - 1;
    for (int k = 0; k < 4; ++k) {
      const double dist = (u - (first + k)) / sigma;
      t[i].index[k] = std::clamp(first + k, 0, nc - 1);
      t[i].weight[k] = std::exp(-0.5 * dist * dist);
    }
  }
  return t;
}

DisparityMaps jointBilateralMixture(const DisparityMaps& c, cv::Size full, double factor,
                                    cv::Mat guide_full, cv::Mat guide_coarse,
                                    const JointBilateralOptions& o) {
  o.validate();
  if (guide_full.type() == CV_8UC4 && guide_coarse.type() == CV_8UC4) {  // BGRA: drop alpha
    cv::cvtColor(guide_full, guide_full, cv::COLOR_BGRA2BGR);
    cv::cvtColor(guide_coarse, guide_coarse, cv::COLOR_BGRA2BGR);
  }
  const int ch = guide_full.channels();
  if (guide_full.depth() != CV_8U || guide_coarse.type() != guide_full.type() ||
      (ch != 1 && ch != 3) || guide_full.size() != full ||
      guide_coarse.size() != c.disparity.size())
    throw InputError(
        "upsampleMixture: joint_bilateral needs 8-bit 1- or 3-channel guides of the input and "
        "the network size, of one type");
  const std::vector<Taps> tx = taps(full.width, c.disparity.cols, o.sigma_space);
  const std::vector<Taps> ty = taps(full.height, c.disparity.rows, o.sigma_space);
  // Range weights by L1 colour difference; floored so a pixel unlike all its neighbours keeps
  // the spatial weights.
  std::vector<double> range(static_cast<size_t>(255 * ch + 1));
  for (size_t i = 0; i < range.size(); ++i) {
    const double z = static_cast<double>(i) / o.sigma_colour;
    range[i] = std::max(std::exp(-0.5 * z * z), 1e-6);
  }
  DisparityMaps out;
  out.disparity.create(full, CV_32FC1);
  out.aleatoric_variance.create(full, CV_32FC1);
  out.epistemic_variance.create(full, CV_32FC1);
  cv::parallel_for_(cv::Range(0, full.height), [&](const cv::Range& rows) {
    for (int y = rows.start; y < rows.end; ++y) {
      const std::uint8_t* g = guide_full.ptr<std::uint8_t>(y);
      for (int x = 0; x < full.width; ++x) {
        double sw = 0, sd = 0, sd2 = 0, sa = 0, se = 0;
        for (int j = 0; j < 4; ++j) {
          const int qy = ty[y].index[j];
          const std::uint8_t* gc = guide_coarse.ptr<std::uint8_t>(qy);
          const float* d = c.disparity.ptr<float>(qy);
          const float* a = c.aleatoric_variance.ptr<float>(qy);
          const float* e = c.epistemic_variance.ptr<float>(qy);
          for (int i = 0; i < 4; ++i) {
            const int qx = tx[x].index[i];
            int l1 = 0;
            for (int k = 0; k < ch; ++k) l1 += std::abs(g[x * ch + k] - gc[qx * ch + k]);
            const double w = ty[y].weight[j] * tx[x].weight[i] * range[l1];
            sw += w, sd += w * d[qx], sd2 += w * d[qx] * d[qx], sa += w * a[qx], se += w * e[qx];
          }
        }
        store({sd / sw, sd2 / sw, sa / sw, se / sw}, factor, out.disparity.ptr<float>(y) + x,
              out.aleatoric_variance.ptr<float>(y) + x, out.epistemic_variance.ptr<float>(y) + x);
      }
    }
  });
  return out;
}
}  // namespace

DisparityMaps upsampleMixture(const DisparityMaps& coarse, cv::Size full, double factor,
                              UpsampleMethod method, const cv::Mat& guide_full,
                              const cv::Mat& guide_coarse, const JointBilateralOptions& jbu) {
  checkMaps(coarse);
  if (full.width < 1 || full.height < 1 || !(std::isfinite(factor) && factor > 0.0))
    throw InputError("upsampleMixture: bad output size or factor");
  if (method == UpsampleMethod::kJointBilateral)
    return jointBilateralMixture(coarse, full, factor, guide_full, guide_coarse, jbu);
  return bilinearMixture(coarse, full, factor);
}

double budgetScale(int width, int height, double input_scale, long long max_input_pixels) {
  double scale = input_scale;
  const double pixels = static_cast<double>(width) * height;
  if (max_input_pixels > 0 && pixels * scale * scale > static_cast<double>(max_input_pixels))
    scale = std::sqrt(static_cast<double>(max_input_pixels) / pixels);
  return std::min(1.0, scale);
}

cv::Size scaledSize(cv::Size size, double scale) {
  if (scale == 1.0) return size;
  return {std::max(1, static_cast<int>(std::lround(size.width * scale))),
          std::max(1, static_cast<int>(std::lround(size.height * scale)))};
}

}  // namespace bayes_stereo::core
