#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "bayes_stereo/lab/dataset.hpp"

namespace bayes_stereo::core {

/// \brief A controlled change of a stereo pair that moves it away from the training domain while
/// keeping its ground truth (the domain-shift evaluation).
enum class DomainShift {
  kNone,    ///< the pair as it is
  kNoise,   ///< additive Gaussian noise, independent per view and pixel
  kBlur,    ///< Gaussian blur of both views
  kInvert,  ///< contrast inversion of both views: v -> 255 - v
  kFlip,    ///< left and right swapped and mirrored: still a valid pair, with mirrored geometry
  kGrey     ///< both views in grey (BGR -> luma, replicated): what a mono image_rect feeds the node
};

/// \brief Strength of the shifts. Plain data; validate() before use.
struct DomainShiftOptions {
  double noise_sigma = 20.0;  ///< std of the noise (grey levels of 255), > 0
  double blur_sigma = 2.0;    ///< std of the Gaussian blur kernel (px), > 0
  std::uint64_t seed = 0;     ///< noise seed (with the pair's index)
  /// Throws ConfigError naming the field and the value.
  void validate() const;
};

/// \brief "none", "noise", "blur", "invert", "flip", "grey".
std::string shiftName(DomainShift shift);
/// \brief Inverse of shiftName(); throws ConfigError naming the unknown string.
DomainShift parseShift(const std::string& name);
/// \brief Every shift except kNone, in declaration order.
std::vector<DomainShift> allShifts();

/// \brief Right-view ground truth from the left-view one: every left pixel x with disparity d
/// lands at x - d in the right view; neighbouring valid pixels of one surface (|delta d| <= 1 px)
/// are interpolated linearly between their landing points, and where several land on one right
/// pixel the nearest (largest d) wins. `left_valid` (CV_8UC1) marks the left pixels to use;
/// `left_visible` (CV_8UC1, may be empty) marks those seen in both views, and `right_visible`
/// (output, empty when `left_visible` is) is 255 where the winner was visible. Returns
/// CV_32FC1 (px), 0 where no left pixel lands; `right_valid` is 255 where one does.
cv::Mat warpDisparityToRight(const cv::Mat& left_disparity, const cv::Mat& left_valid,
                             const cv::Mat& left_visible, cv::Mat& right_valid,
                             cv::Mat& right_visible);

/// \brief The pair `sample` under `shift` (a copy; `index` seeds the noise). For kFlip, the new
/// left view is the mirrored right view and the new right view the mirrored left view; the ground
/// truth is warpDisparityToRight() of the old one, mirrored (disparities stay positive:
/// x_r = x_l - d in the new pair too). Throws ConfigError on bad options.
DatasetSample applyShift(const DatasetSample& sample, DomainShift shift,
                         const DomainShiftOptions& options, std::uint64_t index = 0);

}  // namespace bayes_stereo::core
