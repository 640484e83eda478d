#include "bayes_stereo/runtime/hints.hpp"

#include <opencv2/calib3d.hpp>
#include <string>

#include "bayes_stereo/runtime/error.hpp"

namespace bayes_stereo::core {

const char* hintSourceName(HintSource s) { return s == HintSource::kSgbm ? "sgbm" : "none"; }

HintSource parseHintSource(const std::string& name) {
  if (name == "none") return HintSource::kNone;
  if (name == "sgbm") return HintSource::kSgbm;
  throw ConfigError("unknown hint source '" + name + "' (expected none or sgbm)");
}

cv::Mat computeSgbmHints(const cv::Mat& left, const cv::Mat& right, int max_disparity) {
  if (max_disparity < 16 || max_disparity > 1024)
    throw ConfigError("hints: max_disparity = " + std::to_string(max_disparity) +
                      ": must be in [16, 1024]");
  if (left.empty() || left.size() != right.size() || left.type() != right.type() ||
      (left.type() != CV_8UC1 && left.type() != CV_8UC3))
    throw InputError("hints: need two non-empty CV_8UC1 or CV_8UC3 images of one size");
  const int nd = (max_disparity + 15) / 16 * 16;
  const int b = 5, c = left.channels();
  // SGBM needs the image wider than its search range (and taller than a block): a smaller pair
  // (a warm-up forward, a tiny ROI) simply gets no hints.
  if (left.cols <= nd + b || left.rows <= b) return cv::Mat::zeros(left.size(), CV_32FC1);
  // disp12MaxDiff 1 turns the left-right check on; uniqueness and speckle filtering drop the
  // ambiguous matches: the hints are meant to be few and right.
  auto sgbm = cv::StereoSGBM::create(0, nd, b, 8 * c * b * b, 32 * c * b * b, 1, 63, 10, 100, 2,
                                     cv::StereoSGBM::MODE_SGBM_3WAY);
  cv::Mat raw;
  try {
    sgbm->compute(left, right, raw);  // CV_16S, 4 fractional bits; < 0 = invalid
  } catch (const cv::Exception& e) {
    throw InputError(std::string("hints: SGBM failed on a ") + std::to_string(left.cols) + "x" +
                     std::to_string(left.rows) + " pair: " + e.err);
  }
  cv::Mat out(raw.size(), CV_32FC1);
  for (int y = 0; y < raw.rows; ++y) {
    const short* r = raw.ptr<short>(y);
    float* o = out.ptr<float>(y);
    for (int x = 0; x < raw.cols; ++x) {
      const float d = r[x] / 16.0f;
      o[x] = (r[x] > 0 && d < static_cast<float>(max_disparity)) ? d : 0.0f;
    }
  }
  return out;
}

}  // namespace bayes_stereo::core
