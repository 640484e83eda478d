#include "bayes_stereo/lab/domain_shift.hpp"

#include <cmath>
#include <opencv2/imgproc.hpp>
#include <random>

#include "bayes_stereo/runtime/error.hpp"
#include "bayes_stereo/runtime/estimator.hpp"

namespace bayes_stereo::core {

void DomainShiftOptions::validate() const {
  if (!(std::isfinite(noise_sigma) && noise_sigma > 0.0))
    throw ConfigError("DomainShiftOptions.noise_sigma must be > 0 grey levels, got " +
                      std::to_string(noise_sigma));
  if (!(std::isfinite(blur_sigma) && blur_sigma > 0.0 && blur_sigma <= 50.0))
    throw ConfigError("DomainShiftOptions.blur_sigma must be in (0, 50] px, got " +
                      std::to_string(blur_sigma));
}

std::string shiftName(DomainShift shift) {
  switch (shift) {
    case DomainShift::kNone:
      return "none";
    case DomainShift::kNoise:
      return "noise";
    case DomainShift::kBlur:
      return "blur";
    case DomainShift::kInvert:
      return "invert";
    case DomainShift::kFlip:
      return "flip";
    case DomainShift::kGrey:
      return "grey";
  }
  return "?";
}

DomainShift parseShift(const std::string& name) {
  for (DomainShift s : {DomainShift::kNone, DomainShift::kNoise, DomainShift::kBlur,
                        DomainShift::kInvert, DomainShift::kFlip, DomainShift::kGrey})
    if (shiftName(s) == name) return s;
  throw ConfigError("unknown domain shift '" + name +
                    "' (expected none, noise, blur, invert, flip, grey)");
}

std::vector<DomainShift> allShifts() {
  return {DomainShift::kNoise, DomainShift::kBlur, DomainShift::kInvert, DomainShift::kFlip,
          DomainShift::kGrey};
}

cv::Mat warpDisparityToRight(const cv::Mat& left_disparity, const cv::Mat& left_valid,
                             const cv::Mat& left_visible, cv::Mat& right_valid,
                             cv::Mat& right_visible) {
  if (left_disparity.type() != CV_32FC1 || left_valid.type() != CV_8UC1 ||
      left_valid.size() != left_disparity.size() ||
      (!left_visible.empty() &&
       (left_visible.type() != CV_8UC1 || left_visible.size() != left_disparity.size())))
    throw InputError(
        "warpDisparityToRight: expected CV_32FC1 disparity and CV_8UC1 masks of one size");
  const int w = left_disparity.cols;
  cv::Mat out = cv::Mat::zeros(left_disparity.size(), CV_32FC1);
  right_valid = cv::Mat::zeros(left_disparity.size(), CV_8UC1);
  const bool vis = !left_visible.empty();
  if (vis)
    right_visible = cv::Mat::zeros(left_disparity.size(), CV_8UC1);
  else
    right_visible.release();
  for (int y = 0; y < left_disparity.rows; ++y) {
    const float* d = left_disparity.ptr<float>(y);
    const uchar* v = left_valid.ptr<uchar>(y);
    const uchar* s = vis ? left_visible.ptr<uchar>(y) : nullptr;
    float* o = out.ptr<float>(y);
    uchar* ov = right_valid.ptr<uchar>(y);
    uchar* os = vis ? right_visible.ptr<uchar>(y) : nullptr;
    auto put = [&](int xr, float dv, bool visible) {
      if (xr < 0 || xr >= w) return;
      if (ov[xr] && o[xr] >= dv) return;  // a nearer surface already holds it
      o[xr] = dv;
      ov[xr] = 255;
      if (os) os[xr] = visible ? 255 : 0;
    };
    bool joined_left = false;  // x - 1 and x formed a segment (x is covered by it)
    for (int x = 0; x < w; ++x) {
      const bool joined = joined_left;
      joined_left = false;
      if (!v[x] || !(d[x] > 0.0f)) continue;
      const double xr0 = x - static_cast<double>(d[x]);
      const bool vis0 = s ? s[x] != 0 : true;
      if (x + 1 < w && v[x + 1] && d[x + 1] > 0.0f && std::abs(d[x + 1] - d[x]) <= 1.0f) {
        // One surface between x and x + 1: its right-view pixels are those in [xr0, xr1].
        const double xr1 = x + 1 - static_cast<double>(d[x + 1]);
        const bool vis1 = s ? s[x + 1] != 0 : true;
        if (xr1 > xr0) {
          for (int xr = static_cast<int>(std::ceil(xr0)); xr <= std::floor(xr1); ++xr) {
            const double t = (xr - xr0) / (xr1 - xr0);
            put(xr, static_cast<float>(d[x] + t * (d[x + 1] - d[x])), t < 0.5 ? vis0 : vis1);
          }
          joined_left = true;
          continue;
        }
      }
      // An isolated pixel (no segment on either side): nearest right pixel.
      if (!joined) put(static_cast<int>(std::lround(xr0)), d[x], vis0);
    }
  }
  return out;
}

DatasetSample applyShift(const DatasetSample& sample, DomainShift shift,
                         const DomainShiftOptions& options, std::uint64_t index) {
  options.validate();
  DatasetSample out;
  out.name = sample.name;
  out.ndisp = sample.ndisp;
  out.left = sample.left.clone();
  out.right = sample.right.clone();
  out.disparity = sample.disparity.clone();
  out.valid = sample.valid.clone();
  out.nonoccluded = sample.nonoccluded.clone();
  switch (shift) {
    case DomainShift::kNone:
      break;
    case DomainShift::kNoise: {
      std::mt19937_64 rng(sampleSeed(options.seed ^ 0x6e6f697365ULL, index));
      std::normal_distribution<float> n(0.0f, static_cast<float>(options.noise_sigma));
      for (cv::Mat* m : {&out.left, &out.right}) {
        cv::Mat f;
        m->convertTo(f, CV_32F);
        for (int y = 0; y < f.rows; ++y) {
          float* p = f.ptr<float>(y);
          for (int x = 0; x < f.cols * f.channels(); ++x) p[x] += n(rng);
        }
        f.convertTo(*m, sample.left.type());  // saturating
      }
      break;
    }
    case DomainShift::kBlur:
      for (cv::Mat* m : {&out.left, &out.right})
        cv::GaussianBlur(*m, *m, cv::Size(0, 0), options.blur_sigma);
      break;
    case DomainShift::kInvert:
      for (cv::Mat* m : {&out.left, &out.right}) cv::bitwise_not(*m, *m);
      break;
    case DomainShift::kGrey:  // image_proc's mono image (luma), in the pair's own type
      for (cv::Mat* m : {&out.left, &out.right})
        if (m->channels() == 3) {
          cv::Mat grey;
          cv::cvtColor(*m, grey, cv::COLOR_BGR2GRAY);
          cv::cvtColor(grey, *m, cv::COLOR_GRAY2BGR);
        }
      break;
    case DomainShift::kFlip: {
      cv::flip(sample.right, out.left, 1);
      cv::flip(sample.left, out.right, 1);
      cv::Mat right_valid, right_visible;
      const cv::Mat rd = warpDisparityToRight(sample.disparity, sample.valid, sample.nonoccluded,
                                              right_valid, right_visible);
      cv::flip(rd, out.disparity, 1);
      cv::flip(right_valid, out.valid, 1);
      if (!right_visible.empty())
        cv::flip(right_visible, out.nonoccluded, 1);
      else
        out.nonoccluded.release();
      break;
    }
  }
  return out;
}

}  // namespace bayes_stereo::core
