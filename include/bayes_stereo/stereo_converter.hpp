#pragma once

#include <sensor_msgs/CameraInfo.h>
#include <sensor_msgs/Image.h>
#include <sensor_msgs/PointCloud2.h>
#include <std_msgs/Header.h>
#include <stereo_msgs/DisparityImage.h>

#include <cmath>
#include <opencv2/core.hpp>
#include <string>

#include "bayes_stereo/runtime/error.hpp"
#include "bayes_stereo/runtime/frame_counters.hpp"

namespace bayes_stereo {

/// \brief An input message the node cannot process; carries the core::DropReason it is counted
/// under. The message names the problem and the offending value.
class InputRejected : public core::InputError {
 public:
  InputRejected(core::DropReason reason, const std::string& what)
      : core::InputError(what), reason_(reason) {}
  core::DropReason reason() const { return reason_; }

 private:
  core::DropReason reason_;
};

/// \brief Rectified stereo geometry from a camera_info pair (P matrices), px and m.
struct StereoGeometry {
  double fx = 0, fy = 0;  ///< left focal lengths, px
  double cx = 0, cy = 0;  ///< left principal point, px
  double cx_right = 0;    ///< right principal point x, px
  double baseline = 0;    ///< T = -Tx_right / fx_right, world units (m)
  /// cx - cx_right, px: subtracted from x_l - x_r to give the DisparityImage's d (verged rigs).
  double cxOffset() const { return cx - cx_right; }
};

/// \brief Where a frame's disparity is meaningful and how it is encoded, px.
struct DisparityRange {
  float min_disparity = 0;  ///< smallest searched DisparityImage d (= -cxOffset())
  float max_disparity = 0;  ///< largest searched d (= D / input_scale - cxOffset())
  float delta_d = 0;        ///< reported increment (the estimate is continuous)
  cv::Rect valid_window;    ///< columns whose whole search range lies inside the right image
  float invalidValue() const { return min_disparity - 1.0f; }  ///< marks invalid pixels
};

/// \brief The one place where ROS messages become OpenCV / core types and back. Stateless; every
/// function is thread-safe. Functions returning messages copy the pixel data (no sharing).
class StereoConverter {
 public:
  /// Encodings accepted as input: mono8, mono16, bgr8, rgb8, bgra8, rgba8.
  static bool isSupportedEncoding(const std::string& encoding);

  /// \brief Converts an input image (through cv_bridge) to what the core takes: CV_8UC1 (mono8;
  /// mono16 with its full range: the image's own [min, max] stretched linearly to [0, 255], so a
  /// 12-bit camera keeps 8 significant bits instead of 4 with a plain >> 8; the network
  /// standardises each image, so the affine map changes nothing but quantisation), CV_8UC3 BGR
  /// (bgr8, rgb8) or CV_8UC4 BGRA (bgra8, rgba8). Always a deep copy.
  /// Throws InputRejected (kEmptyImage, kMalformedImage, kEncoding) naming `side` and the value.
  static cv::Mat toCoreImage(const sensor_msgs::Image& msg, const std::string& side);

  /// \brief The image size `info` describes (REP-104): the ROI (or the full width x height when
  /// the ROI is all zero) divided by binning_x, binning_y (0 counts as 1).
  static cv::Size expectedImageSize(const sensor_msgs::CameraInfo& info);

  /// \brief Checks that `info` describes `image` and is usable: image size = expectedImageSize()
  /// (binning and ROI supported), no NaN/Inf in K, R, P, D, P non-zero (rectified: fx, fy > 0).
  /// Throws InputRejected(kCameraInfo) naming `side` and the fields (width, height, binning_x,
  /// binning_y, roi) that disagree with the image.
  static void checkCameraInfo(const sensor_msgs::CameraInfo& info, const sensor_msgs::Image& image,
                              const std::string& side);

  /// \brief Geometry of a checked pair through image_geometry (a PinholeCameraModel per side, the
  /// quantities of StereoCameraModel, as stereo_image_proc): fx, fy, cx, cy of the current (binned
  /// / ROI) image, T = -Tx / fx of the right P. Throws InputRejected(kCameraInfo) for different
  /// left/right fx or cy (not a rectified pair) and for a baseline T <= 0, naming which camera_info
  /// is the left and which the right (their frame_ids) and the right P[3] (a positive Tx usually
  /// means swapped cameras).
  static StereoGeometry geometry(const sensor_msgs::CameraInfo& left,
                                 const sensor_msgs::CameraInfo& right);

  /// \brief Range and valid window of a `size` frame for a model searching `max_disparity_px`
  /// (network px) on a pair scaled by `input_scale`.
  static DisparityRange disparityRange(const cv::Size& size, const StereoGeometry& g,
                                       int max_disparity_px, double input_scale);

  /// \brief CV_32FC1 -> sensor_msgs/Image 32FC1 with `header`.
  static sensor_msgs::ImagePtr toImage(const cv::Mat& f32, const std_msgs::Header& header);

  /// \brief Mean disparity (x_l - x_r, CV_32FC1, px) -> DisparityImage: d adjusted by cxOffset(),
  /// f, T, range, delta_d and valid window filled. Non-finite pixels get range.invalidValue().
  static stereo_msgs::DisparityImagePtr toDisparity(const cv::Mat& disparity,
                                                    const std_msgs::Header& header,
                                                    const StereoGeometry& g,
                                                    const DisparityRange& range);

  /// \brief True where a DisparityImage d is a usable measurement: finite, >= min_disparity, > 0
  /// and inside the valid window (the pixels toPointCloud() and toDepth() turn into points).
  static bool isValid(float d, int x, int y, const DisparityRange& range) {
    return std::isfinite(d) && d >= range.min_disparity && d > 0.0f &&
           range.valid_window.contains(cv::Point(x, y));
  }

  /// \brief REP-118 depth of a DisparityImage and its first-order variance, both CV_32FC1 of the
  /// image size: depth Z = f T / d (m), depth_variance = (Z^2 / (f T))^2 sigma_d^2 (m^2, i.e.
  /// sigma_z = Z^2 / (f T) sigma_d) from `variance` (sigma_d^2, px^2). NaN in both where d is not
  /// isValid(). With `max_sigma` > 0, pixels whose sigma_d exceeds it are NaN as well (the
  /// depth_confident output, same rule as confident()).
  static void toDepth(const stereo_msgs::DisparityImage& disparity, const cv::Mat& variance,
                      const DisparityRange& range, double max_sigma, cv::Mat& depth,
                      cv::Mat& depth_variance);

  /// \brief Copy of `disparity` (a DisparityImage) with every pixel whose total sigma
  /// sqrt(variance) exceeds `max_sigma` px set to the invalid value.
  static stereo_msgs::DisparityImagePtr confident(const stereo_msgs::DisparityImage& disparity,
                                                  const cv::Mat& variance, double max_sigma,
                                                  const DisparityRange& range);

  /// \brief Organised cloud (width x height of the image): x, y, z (m), rgb (packed float, from
  /// `left`, CV_8UC1/3/4), sigma_d (px, sqrt of `variance`), sigma_z = z^2 / (f T) sigma_d (m).
  /// NaN where the DisparityImage d is invalid (< min_disparity, non-finite, <= 0) or outside
  /// the valid window.
  static sensor_msgs::PointCloud2Ptr toPointCloud(const stereo_msgs::DisparityImage& disparity,
                                                  const cv::Mat& variance, const cv::Mat& left,
                                                  const StereoGeometry& g,
                                                  const DisparityRange& range);

  /// \brief Colour-mapped bgr8 image of `values` (CV_32FC1) over [lo, hi] (lo < hi), black where
  /// `valid` (CV_8UC1, optional) is 0 or the value is not finite. `colormap` is a cv::COLORMAP_*.
  static sensor_msgs::ImagePtr colorize(const cv::Mat& values, double lo, double hi,
                                        const cv::Mat& valid, int colormap,
                                        const std_msgs::Header& header);

  /// \brief The finite range [lo, hi] of `values` where `valid` (optional) is set; hi > lo always
  /// (a constant or empty image gives [v, v + 1]).
  static void autoRange(const cv::Mat& values, const cv::Mat& valid, double& lo, double& hi);
};

}  // namespace bayes_stereo
