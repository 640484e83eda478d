#pragma once

#include <ros/time.h>
#include <rosbag/bag.h>
#include <sensor_msgs/CameraInfo.h>
#include <sensor_msgs/Image.h>

#include <opencv2/core.hpp>
#include <string>
#include <vector>

#include "bayes_stereo/lab/synthetic_sequence.hpp"

namespace bayes_stereo {

/// \brief Camera infos of a rectified pair as a calibrated driver publishes them: K, R = I,
/// P = [fx 0 cx Tx; 0 fx cy 0; 0 0 1 0] with Tx = 0 (left) or -fx * baseline (right), D = 0.
sensor_msgs::CameraInfo makeCameraInfo(const cv::Size& size, const core::StereoCamera& camera,
                                       bool right, const std::string& frame_id);

/// \brief BGR (CV_8UC3) or mono (CV_8UC1) image -> bgr8 / mono8 message (copy).
sensor_msgs::Image makeImage(const cv::Mat& image, const std::string& frame_id);

/// \brief A raw (unrectified) EuRoC MAV stereo recording: `mav0/cam0` (left) and `mav0/cam1`
/// (right), each with data.csv, data/<stamp_ns>.png and sensor.yaml (pinhole [fu fv cu cv],
/// radial-tangential [k1 k2 p1 p2], T_BS camera-to-body 4x4).
struct EurocRig {
  sensor_msgs::CameraInfo left_info, right_info;  ///< plumb_bob D, K, R and P of cv::stereoRectify
  double baseline_m = 0;  ///< |t| of T_c1_c0 = inv(T_B_c1) T_B_c0 (the calibration's baseline)
  struct Frame {
    ros::Time stamp;
    std::string left, right;  ///< image paths
  };
  std::vector<Frame> frames;  ///< stamps present in both cameras, in time order
};

/// \brief Reads a EuRoC `mav0` folder (or the folder holding it) and rectifies its calibration
/// (cv::stereoRectify, zero disparity at infinity, alpha 0) into the CameraInfo pair a calibrated
/// ROS driver publishes with image_raw: the right P has P[3] = -fx T. Throws core::InputError
/// naming the missing or malformed file.
EurocRig loadEurocRig(const std::string& dir, const std::string& frame_id);

/// \brief Writes a rosbag of rectified stereo: `<ns>/left/image_rect`, `<ns>/left/camera_info`,
/// `<ns>/right/image_rect`, `<ns>/right/camera_info`, one set per frame at `rate` Hz (stamps and
/// bag times start at `start`). Not thread-safe.
class StereoBagWriter {
 public:
  /// Throws rosbag::BagException when `path` cannot be written.
  StereoBagWriter(const std::string& path, const std::string& ns, const std::string& frame_id,
                  double rate, const ros::Time& start);
  /// What write() leaves out of the bag, to stand for messages lost in transport (tests): the
  /// frame's stamp and header.seq are used up all the same.
  enum class Omit { kNothing, kLeftImage, kFrame };
  /// Appends one pair (same size, CV_8UC1 or CV_8UC3 BGR); header.seq is the frame's index.
  void write(const cv::Mat& left, const cv::Mat& right, const core::StereoCamera& camera,
             Omit omit = Omit::kNothing);
  /// Appends one raw pair with its camera_infos as a driver publishes them: `<ns>/left/image_raw`,
  /// `<ns>/left/camera_info`, `<ns>/right/...`, all stamped `stamp` (bag time = stamp).
  void writeRaw(const cv::Mat& left, const cv::Mat& right, sensor_msgs::CameraInfo left_info,
                sensor_msgs::CameraInfo right_info, const ros::Time& stamp);
  int frames() const { return frames_; }
  void close() { bag_.close(); }

 private:
  rosbag::Bag bag_;
  std::string ns_, frame_id_;
  double rate_;
  ros::Time start_;
  int frames_ = 0;
};

}  // namespace bayes_stereo
