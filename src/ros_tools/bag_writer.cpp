#include "bag_writer.hpp"

#include <sensor_msgs/image_encodings.h>

#include <cstring>
#include <filesystem>
#include <fstream>
#include <map>
#include <opencv2/calib3d.hpp>
#include <sstream>
#include <stdexcept>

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

void StereoBagWriter::write(const cv::Mat& left, const cv::Mat& right, const StereoCamera& camera,
                            Omit omit) {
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

struct EurocCamera {
  cv::Matx33d K;
  cv::Vec4d D;
  cv::Matx44d T_BS;
  cv::Size size;
};

EurocCamera readEurocCamera(const fs::path& yaml) {
  cv::FileStorage fs_in;
  try {
    fs_in.open(yaml.string(), cv::FileStorage::READ);
  } catch (const cv::Exception& e) {
    throw std::runtime_error("cannot parse '" + yaml.string() + "': " + e.what());
  }
  if (!fs_in.isOpened()) throw std::runtime_error("cannot read '" + yaml.string() + "'");
  auto numbers = [&](const cv::FileNode& n, std::size_t count, const char* name) {
    std::vector<double> v;
    for (const auto& x : n) v.push_back(static_cast<double>(x));
    if (v.size() != count)
      throw std::runtime_error("'" + yaml.string() + "': " + name + " needs " +
                               std::to_string(count) + " numbers, has " + std::to_string(v.size()));
    return v;
  };
  EurocCamera c;
  const auto in = numbers(fs_in["intrinsics"], 4, "intrinsics");
  c.K = cv::Matx33d(in[0], 0, in[2], 0, in[1], in[3], 0, 0, 1);
  const auto d = numbers(fs_in["distortion_coefficients"], 4, "distortion_coefficients");
  c.D = cv::Vec4d(d[0], d[1], d[2], d[3]);
  const auto t = numbers(fs_in["T_BS"]["data"], 16, "T_BS.data");
  for (int i = 0; i < 16; ++i) c.T_BS(i / 4, i % 4) = t[i];
  const auto r = numbers(fs_in["resolution"], 2, "resolution");
  c.size = cv::Size(static_cast<int>(r[0]), static_cast<int>(r[1]));
  return c;
}

std::map<std::string, std::string> eurocIndex(const fs::path& cam) {
  std::ifstream in(cam / "data.csv");
  if (!in) throw std::runtime_error("cannot read '" + (cam / "data.csv").string() + "'");
  std::map<std::string, std::string> out;  // stamp (ns, as text) -> file
  std::string line;
  while (std::getline(in, line)) {
    if (line.empty() || line[0] == '#') continue;
    const auto comma = line.find(',');
    if (comma == std::string::npos) continue;
    std::string file = line.substr(comma + 1);
    while (!file.empty() && (file.back() == '\r' || file.back() == ' ')) file.pop_back();
    out[line.substr(0, comma)] = (cam / "data" / file).string();
  }
  return out;
}

sensor_msgs::CameraInfo rectifiedInfo(const EurocCamera& c, const cv::Matx33d& R,
                                      const cv::Matx34d& P, const std::string& frame_id) {
  sensor_msgs::CameraInfo info;
  info.header.frame_id = frame_id;
  info.width = c.size.width;
  info.height = c.size.height;
  info.distortion_model = "plumb_bob";
  info.D = {c.D[0], c.D[1], c.D[2], c.D[3], 0.0};
  for (int i = 0; i < 9; ++i) {
    info.K[i] = c.K(i / 3, i % 3);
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
    throw std::runtime_error("'" + dir.string() + "' is not a EuRoC mav0 folder (no cam0/, cam1/)");
  const EurocCamera c0 = readEurocCamera(dir / "cam0" / "sensor.yaml");
  const EurocCamera c1 = readEurocCamera(dir / "cam1" / "sensor.yaml");
  if (c0.size != c1.size) throw std::runtime_error("cam0 and cam1 resolutions differ");
  // T_c1_c0 maps cam0 coordinates into cam1's: inv(T_B_c1) * T_B_c0.
  const cv::Matx44d T = c1.T_BS.inv() * c0.T_BS;
  const cv::Matx33d R(T(0, 0), T(0, 1), T(0, 2), T(1, 0), T(1, 1), T(1, 2), T(2, 0), T(2, 1),
                      T(2, 2));
  const cv::Vec3d t(T(0, 3), T(1, 3), T(2, 3));
  cv::Mat R1, R2, P1, P2, Q;
  cv::stereoRectify(cv::Mat(c0.K), cv::Mat(c0.D), cv::Mat(c1.K), cv::Mat(c1.D), c0.size, cv::Mat(R),
                    cv::Mat(t), R1, R2, P1, P2, Q, cv::CALIB_ZERO_DISPARITY, 0.0);
  EurocRig rig;
  rig.baseline_m = cv::norm(t);
  rig.left_info = rectifiedInfo(c0, cv::Matx33d(R1), cv::Matx34d(P1), frame_id);
  rig.right_info = rectifiedInfo(c1, cv::Matx33d(R2), cv::Matx34d(P2), frame_id);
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
    throw std::runtime_error("'" + dir.string() + "': no stamp present in both cam0 and cam1");
  return rig;
}

}  // namespace bayes_stereo
