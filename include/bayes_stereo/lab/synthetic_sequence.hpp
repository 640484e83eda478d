#pragma once

#include <cstdint>
#include <opencv2/core.hpp>
#include <vector>

namespace bayes_stereo::core {

/// \brief Rectified pinhole pair shared by both cameras (px, m).
struct StereoCamera {
  double fx = 0, cx = 0, cy = 0;  ///< px (fy = fx)
  double baseline = 0;            ///< m; the right camera sits at +baseline along x
};

/// \brief One rendered frame: BGR images and the exact left disparity (x_l - x_r, px).
struct SyntheticFrame {
  cv::Mat left, right;  ///< CV_8UC3 BGR
  cv::Mat disparity;    ///< CV_32FC1, px
};

/// \brief A moving-camera stereo sequence of a textured scene (ground plane, boxes at several
/// depths, a far wall), ray-cast exactly so left, right and disparity are consistent.
///
/// Deterministic for a seed; frame(i) may be called in any order. Thread-safe (const).
class SyntheticSequence {
 public:
  /// `width` x `height` px; fx = 0.9 width, baseline 0.1 m, so disparities scale with the width
  /// (up to ~0.15 width px). The camera moves `speed` m per frame along x, with a slight bob.
  SyntheticSequence(int width, int height, std::uint64_t seed = 0, double speed = 0.02);
  const StereoCamera& camera() const { return camera_; }
  SyntheticFrame frame(int index) const;

 private:
  struct Box {
    double x0, x1, y0, y1, z;  // m, camera-0 coordinates (y down)
    cv::Vec3d colour;
    std::uint64_t texture_seed;
  };
  double shade(std::uint64_t seed, double u, double v) const;
  void render(double cam_x, double cam_y, cv::Mat& image, cv::Mat* disparity) const;

  int width_, height_;
  std::uint64_t seed_;
  double speed_;
  StereoCamera camera_;
  std::vector<Box> boxes_;
  double wall_z_ = 8.0, ground_y_ = 1.0;
};

}  // namespace bayes_stereo::core
