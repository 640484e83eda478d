#include "bag_writer.hpp"

#include <sensor_msgs/image_encodings.h>

#include <cstring>

namespace bayes_stereo {

sensor_msgs::CameraInfo makeCameraInfo(const cv::Size& size, const StereoCamera& c, bool right,
                                       const std::string& frame_id) {
  sensor_msgs::CameraInfo info;
  info.header.frame_id = frame_id;
  info.width = size.width;
  info.height = size.height;
  info.distortion_model = "plumb_bob";
  info.D.assign(5, 0.0);
  info.K = {c.fx, 0, c.cx, 0, c.fx, c.cy, 0, 0, 1};
  info.R = {1, 0, 0, 0, 1, 0, 0, 0, 1};
  info.P = {c.fx, 0, c.cx, right ? -c.fx * c.baseline : 0.0, 0, c.fx, c.cy, 0, 0, 0, 1, 0};
  return info;
}

sensor_msgs::Image makeImage(const cv::Mat& image, const std::string& frame_id) {
  CV_Assert(image.type() == CV_8UC3 || image.type() == CV_8UC1);
  sensor_msgs::Image msg;
  msg.header.frame_id = frame_id;
  msg.width = image.cols;
  msg.height = image.rows;
  msg.encoding = image.channels() == 3 ? sensor_msgs::image_encodings::BGR8
                                       : sensor_msgs::image_encodings::MONO8;
  msg.step = image.cols * image.channels();
  msg.data.resize(static_cast<std::size_t>(msg.step) * image.rows);
  for (int y = 0; y < image.rows; ++y)
    std::memcpy(&msg.data[static_cast<std::size_t>(y) * msg.step], image.ptr(y), msg.step);
  return msg;
}

StereoBagWriter::StereoBagWriter(const std::string& path, const std::string& ns,
                                 const std::string& frame_id, double rate, const ros::Time& start)
    : ns_(ns), frame_id_(frame_id), rate_(rate), start_(start) {
  while (!ns_.empty() && ns_.back() == '/') ns_.pop_back();
  bag_.open(path, rosbag::bagmode::Write);
}

void StereoBagWriter::write(const cv::Mat& left, const cv::Mat& right, const StereoCamera& camera) {
  const ros::Time stamp = start_ + ros::Duration(frames_ / rate_);
  sensor_msgs::Image l = makeImage(left, frame_id_), r = makeImage(right, frame_id_);
  sensor_msgs::CameraInfo li = makeCameraInfo(left.size(), camera, false, frame_id_);
  sensor_msgs::CameraInfo ri = makeCameraInfo(right.size(), camera, true, frame_id_);
  l.header.stamp = r.header.stamp = li.header.stamp = ri.header.stamp = stamp;
  l.header.seq = r.header.seq = li.header.seq = ri.header.seq = frames_;
  bag_.write(ns_ + "/left/image_rect", stamp, l);
  bag_.write(ns_ + "/left/camera_info", stamp, li);
  bag_.write(ns_ + "/right/image_rect", stamp, r);
  bag_.write(ns_ + "/right/camera_info", stamp, ri);
  ++frames_;
}

}  // namespace bayes_stereo
