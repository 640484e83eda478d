#include "bag_writer.hpp"

#include <sensor_msgs/image_encodings.h>

#include <cstring>
#include <filesystem>
#include <map>
#include <stdexcept>

#include "bayes_stereo/lab/euroc.hpp"
#include "bayes_stereo/runtime/error.hpp"

namespace bayes_stereo {

namespace core = bayes_stereo::core;

sensor_msgs::CameraInfo makeCameraInfo(const cv::Size& size, const core::StereoCamera& c,
                                       bool right, const std::string& frame_id) {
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

void StereoBagWriter::write(const cv::Mat& left, const cv::Mat& right,
                            const core::StereoCamera& camera, Omit omit) {
  const ros::Time stamp = start_ + ros::Duration(frames_ / rate_);
  if (omit == Omit::kFrame) {
    ++frames_;
    return;
  }
  sensor_msgs::Image l = makeImage(left, frame_id_), r = makeImage(right, frame_id_);
  sensor_msgs::CameraInfo li = makeCameraInfo(left.size(), camera, false, frame_id_);
  sensor_msgs::CameraInfo ri = makeCameraInfo(right.size(), camera, true, frame_id_);
  l.header.stamp = r.header.stamp = li.header.stamp = ri.header.stamp = stamp;
  l.header.seq = r.header.seq = li.header.seq = ri.header.seq = frames_;
  if (omit != Omit::kLeftImage) bag_.write(ns_ + "/left/image_rect", stamp, l);
  bag_.write(ns_ + "/left/camera_info", stamp, li);
  bag_.write(ns_ + "/right/image_rect", stamp, r);
  bag_.write(ns_ + "/right/camera_info", stamp, ri);
  ++frames_;
}

void StereoBagWriter::writeRaw(const cv::Mat& left, const cv::Mat& right,
                               sensor_msgs::CameraInfo li, sensor_msgs::CameraInfo ri,
                               const ros::Time& stamp) {
  sensor_msgs::Image l = makeImage(left, frame_id_), r = makeImage(right, frame_id_);
  l.header.stamp = r.header.stamp = li.header.stamp = ri.header.stamp = stamp;
  l.header.seq = r.header.seq = li.header.seq = ri.header.seq = frames_;
  l.header.frame_id = li.header.frame_id;
  r.header.frame_id = ri.header.frame_id;
  bag_.write(ns_ + "/left/image_raw", stamp, l);
  bag_.write(ns_ + "/left/camera_info", stamp, li);
  bag_.write(ns_ + "/right/image_raw", stamp, r);
  bag_.write(ns_ + "/right/camera_info", stamp, ri);
  ++frames_;
}

namespace {

namespace fs = std::filesystem;

// stamp (ns, as text) -> image path; a stamp listed twice keeps its last file.
std::map<std::string, std::string> eurocIndex(const fs::path& cam) {
  std::map<std::string, std::string> out;
  for (const core::EurocImage& image : core::readEurocImageList(cam.string()))
    out[image.stamp_ns] = (cam / "data" / image.file).string();
  return out;
}

sensor_msgs::CameraInfo rectifiedInfo(const core::EurocCamera& c, const cv::Matx33d& R,
                                      const cv::Matx34d& P, const std::string& frame_id) {
  sensor_msgs::CameraInfo info;
  info.header.frame_id = frame_id;
  info.width = c.size.width;
  info.height = c.size.height;
  info.distortion_model = "plumb_bob";
  info.D = {c.dist.at<double>(0), c.dist.at<double>(1), c.dist.at<double>(2), c.dist.at<double>(3),
            0.0};
  for (int i = 0; i < 9; ++i) {
    info.K[i] = c.k(i / 3, i % 3);
    info.R[i] = R(i / 3, i % 3);
  }
  for (int i = 0; i < 12; ++i) info.P[i] = P(i / 4, i % 4);
  return info;
}

}  // namespace

EurocRig loadEurocRig(const std::string& dir_in, const std::string& frame_id) {
  fs::path dir = dir_in;
  if (fs::is_directory(dir / "mav0")) dir /= "mav0";
  if (!fs::is_directory(dir / "cam0") || !fs::is_directory(dir / "cam1"))
    throw core::InputError("'" + dir.string() + "' is not a EuRoC mav0 folder (no cam0/, cam1/)");
  const core::EurocCalibration cal = core::readEurocCalibration(dir.string());
  EurocRig rig;
  rig.baseline_m = cal.baseline_m;
  rig.left_info = rectifiedInfo(cal.left, cv::Matx33d(cal.r1), cv::Matx34d(cal.p1), frame_id);
  rig.right_info = rectifiedInfo(cal.right, cv::Matx33d(cal.r2), cv::Matx34d(cal.p2), frame_id);
  const auto left = eurocIndex(dir / "cam0"), right = eurocIndex(dir / "cam1");
  for (const auto& [stamp, file] : left) {
    const auto r = right.find(stamp);
    if (r == right.end()) continue;
    const std::uint64_t ns = std::stoull(stamp);
    EurocRig::Frame f;
    f.stamp.fromNSec(ns);
    f.left = file;
    f.right = r->second;
    rig.frames.push_back(f);
  }
  if (rig.frames.empty())
    throw core::InputError("'" + dir.string() + "': no stamp present in both cam0 and cam1");
  return rig;
}

}  // namespace bayes_stereo
