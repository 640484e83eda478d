#pragma once

#include <opencv2/core.hpp>
#include <string>
#include <vector>

namespace bayes_stereo::core {

/// \brief One camera of a EuRoC MAV recording as its `sensor.yaml` gives it (OpenCV's
/// FileStorage reads the %YAML:1.0 form). Plain data; the matrices own their data.
struct EurocCamera {
  cv::Matx33d k;     ///< pinhole intrinsics [fu 0 cu; 0 fv cv; 0 0 1] (px)
  cv::Mat dist;      ///< radial-tangential [k1 k2 p1 p2], 4x1 CV_64F
  cv::Matx44d t_bs;  ///< camera-to-body pose T_BS (rotation, translation in m)
  cv::Size size;     ///< resolution (px), 16..8192 a side
};

/// \brief Reads one `sensor.yaml` (intrinsics, distortion_coefficients, resolution, T_BS.data).
/// Throws InputError naming the file and the field when it cannot be read, a field does not hold
/// the right count of finite numbers, or the resolution is out of range.
EurocCamera readEurocCamera(const std::string& sensor_yaml);

/// \brief The stereo calibration of a EuRoC `mav0` folder: both cameras and their rectification
/// by cv::stereoRectify (zero disparity at infinity, alpha 0: only valid pixels), with
/// T_c1_c0 = inv(T_B_c1) T_B_c0 as the pose of cam0 in cam1's frame.
struct EurocCalibration {
  EurocCamera left;         ///< cam0
  EurocCamera right;        ///< cam1, same size as cam0
  cv::Mat r1, r2;           ///< rectifying rotations of cam0 and cam1, 3x3 CV_64F
  cv::Mat p1, p2;           ///< rectified projections, 3x4 CV_64F; p2(0,3) = -f x baseline
  double baseline_m = 0.0;  ///< |t| of T_c1_c0, the calibration's baseline (m)
};

/// \brief Reads `mav0_dir`/cam0/sensor.yaml and cam1/sensor.yaml and rectifies the pair.
/// Throws InputError (as readEurocCamera, or when the resolutions differ).
EurocCalibration readEurocCalibration(const std::string& mav0_dir);

/// \brief One row of a camera's data.csv: the stamp (ns since the epoch, as written) and the
/// image's file name under `<cam>/data/`.
struct EurocImage {
  std::string stamp_ns;
  std::string file;
};

/// \brief The rows of `cam_dir`/data.csv in file order: comment (#) and empty lines and lines
/// without a comma skipped, trailing spaces and CR removed from the file name. Throws InputError
/// when data.csv cannot be read.
std::vector<EurocImage> readEurocImageList(const std::string& cam_dir);

}  // namespace bayes_stereo::core
