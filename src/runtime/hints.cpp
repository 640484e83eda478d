#include "bayes_stereo/runtime/hints.hpp"

#include <opencv2/calib3d.hpp>
#include <opencv2/core.hpp>
#include <string>

#include "bayes_stereo/runtime/error.hpp"
#include "bayes_stereo/runtime/sgbm_padded.hpp"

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
  // A pair smaller than a block (a warm-up forward, a tiny ROI) simply gets no hints.
  if (left.cols <= b || left.rows <= b) return cv::Mat::zeros(left.size(), CV_32FC1);
  // disp12MaxDiff 1 turns the left-right check on; uniqueness and speckle filtering drop the
  // ambiguous matches: the hints are meant to be few and right.
  auto sgbm = cv::StereoSGBM::create(0, nd, b, 8 * c * b * b, 32 * c * b * b, 1, 63, 10, 100, 2,
                                     cv::StereoSGBM::MODE_SGBM_3WAY);
  // OpenCV's SGBM gives no disparity in the leftmost nd columns (their search range would leave
  // the right image). Both views are padded on the left by nd replicated columns, so the columns
  // whose match is in view get hints too; matches into the padding are textureless there and
  // fail the uniqueness and left-right checks. On Middlebury 2001-2006 this took the default
  // model from 13.90% to 10.67% >3 px (docs/history/2026-12-accuracy-recipe.md, "hints in the
  // leftmost columns").
  cv::Mat raw;
  try {
    raw = computeLeftPadded(*sgbm, left, right, nd);  // CV_16S, 4 fractional bits; < 0 = invalid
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
