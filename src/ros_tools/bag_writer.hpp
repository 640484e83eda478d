#pragma once

#include <ros/time.h>
#include <rosbag/bag.h>
#include <sensor_msgs/CameraInfo.h>
#include <sensor_msgs/Image.h>

#include <opencv2/core.hpp>
#include <string>

#include "synthetic_sequence.hpp"

namespace bayes_stereo {

/// \brief Camera infos of a rectified pair as a calibrated driver publishes them: K, R = I,
/// P = [fx 0 cx Tx; 0 fx cy 0; 0 0 1 0] with Tx = 0 (left) or -fx * baseline (right), D = 0.
sensor_msgs::CameraInfo makeCameraInfo(const cv::Size& size, const StereoCamera& camera, bool right,
                                       const std::string& frame_id);

/// \brief BGR (CV_8UC3) or mono (CV_8UC1) image -> bgr8 / mono8 message (copy).
sensor_msgs::Image makeImage(const cv::Mat& image, const std::string& frame_id);

/// \brief Writes a rosbag of rectified stereo: `<ns>/left/image_rect`, `<ns>/left/camera_info`,
/// `<ns>/right/image_rect`, `<ns>/right/camera_info`, one set per frame at `rate` Hz (stamps and
/// bag times start at `start`). Not thread-safe.
class StereoBagWriter {
 public:
  /// Throws rosbag::BagException when `path` cannot be written.
  StereoBagWriter(const std::string& path, const std::string& ns, const std::string& frame_id,
                  double rate, const ros::Time& start);
  /// Appends one pair (same size, CV_8UC1 or CV_8UC3 BGR).
  void write(const cv::Mat& left, const cv::Mat& right, const StereoCamera& camera);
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
