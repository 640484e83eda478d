#pragma once

#include <opencv2/core.hpp>
#include <vector>

namespace bayes_stereo::core {

/// \brief One rendered stereo pair with dense ground truth. The matrices own their data.
struct StereoSample {
  cv::Mat left;       ///< CV_8UC3 BGR
  cv::Mat right;      ///< CV_8UC3 BGR
  cv::Mat disparity;  ///< CV_32FC1 left-view ground truth (px), dense; x_right = x_left - d
  /// CV_8UC1: 255 = the left pixel has no correspondence in the right view (hidden behind a
  /// nearer surface there, or x - d < 0, outside the right image), 0 = visible in both views.
  cv::Mat occlusion;
};

/// \brief Disparity plane d(x, y) = a x + b y + c over left-image pixel coordinates (px).
/// a = b = 0 is a fronto-parallel plane. a must be < 1 (the right view must not fold).
struct DisparityPlane {
  double a = 0.0;  ///< px of disparity per px of x
  double b = 0.0;  ///< px of disparity per px of y
  double c = 0.0;  ///< px
  /// Disparity (px) at left pixel (x, y).
  double at(double x, double y) const { return a * x + b * y + c; }
  bool frontoParallel() const { return a == 0.0 && b == 0.0; }
};

/// \brief One surface of a layered scene, in left-image coordinates.
struct SceneLayer {
  /// Where mask and texture lie in left coordinates; may extend beyond the image (up to
  /// x = width + max_disparity is seen by the right camera).
  cv::Rect box;
  cv::Mat mask;     ///< CV_8UC1, box.size(): nonzero inside the shape
  cv::Mat texture;  ///< CV_8UC3, box.size(): colour of the surface, defined on the whole box
  DisparityPlane plane;
};

/// \brief Renders a layered scene into a stereo pair of `size`, without photometric changes.
///
/// Left: each pixel shows the covering layer of largest disparity (the nearest), with its texture
/// at that pixel; a pixel no layer covers is black with disparity 0. Right: each right pixel x_r
/// and each layer solve x_l = x_r + d(x_l, y) on the plane, sample mask and texture linearly at
/// x_l and keep the covering layer of largest disparity. A left pixel is occluded when x - d < 0
/// or another layer nearer by more than 0.01 px covers its right position x - d.
/// Throws InputError when a layer's mask/texture do not match its box or a plane has a >= 1.
StereoSample renderScene(const std::vector<SceneLayer>& layers, cv::Size size);

}  // namespace bayes_stereo::core
