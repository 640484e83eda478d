#include "bayes_stereo/lab/euroc.hpp"

#include <cmath>
#include <filesystem>
#include <fstream>
#include <opencv2/calib3d.hpp>

#include "bayes_stereo/runtime/error.hpp"

namespace bayes_stereo::core {

namespace fs = std::filesystem;

EurocCamera readEurocCamera(const std::string& yaml) {
  EurocCamera c;
  cv::FileStorage fsr;
  try {
    fsr.open(yaml, cv::FileStorage::READ);
  } catch (const cv::Exception&) {
  }
  if (!fsr.isOpened()) throw InputError("cannot read EuRoC calibration '" + yaml + "'");
  auto numbers = [&](const cv::FileNode& n, size_t count, const char* what) {
    std::vector<double> v;
    if (n.isSeq())
      for (const auto& x : n) v.push_back(static_cast<double>(x));
    if (v.size() != count)
      throw InputError("'" + yaml + "': " + what + " must hold " + std::to_string(count) +
                       " numbers, got " + std::to_string(v.size()));
    for (double x : v)
      if (!std::isfinite(x)) throw InputError("'" + yaml + "': " + what + " not finite");
    return v;
  };
  const auto in = numbers(fsr["intrinsics"], 4, "intrinsics");
  c.k = cv::Matx33d(in[0], 0, in[2], 0, in[1], in[3], 0, 0, 1);
  c.dist = cv::Mat(numbers(fsr["distortion_coefficients"], 4, "distortion_coefficients")).clone();
  const auto res = numbers(fsr["resolution"], 2, "resolution");
  c.size = cv::Size(static_cast<int>(res[0]), static_cast<int>(res[1]));
  if (c.size.width < 16 || c.size.height < 16 || c.size.width > 8192 || c.size.height > 8192)
    throw InputError("'" + yaml + "': resolution out of range");
  const auto t = numbers(fsr["T_BS"]["data"], 16, "T_BS.data");
  for (int i = 0; i < 16; ++i) c.t_bs(i / 4, i % 4) = t[i];
  return c;
}

EurocCalibration readEurocCalibration(const std::string& mav0_dir) {
  const fs::path root(mav0_dir);
  EurocCalibration cal;
  cal.left = readEurocCamera((root / "cam0" / "sensor.yaml").string());
  cal.right = readEurocCamera((root / "cam1" / "sensor.yaml").string());
  if (cal.left.size != cal.right.size) throw InputError("EuRoC: cam0 and cam1 resolutions differ");
  // Pose of cam0 in cam1's frame: T_c1_c0 = inv(T_B_c1) T_B_c0.
  const cv::Matx44d t = cal.right.t_bs.inv() * cal.left.t_bs;
  const cv::Matx33d r(t(0, 0), t(0, 1), t(0, 2), t(1, 0), t(1, 1), t(1, 2), t(2, 0), t(2, 1),
                      t(2, 2));
  const cv::Vec3d tr(t(0, 3), t(1, 3), t(2, 3));
  cv::Mat q;
  cv::stereoRectify(cal.left.k, cal.left.dist, cal.right.k, cal.right.dist, cal.left.size, r, tr,
                    cal.r1, cal.r2, cal.p1, cal.p2, q, cv::CALIB_ZERO_DISPARITY, 0.0);
  cal.baseline_m = cv::norm(tr);
  return cal;
}

std::vector<EurocImage> readEurocImageList(const std::string& cam_dir) {
  const fs::path csv_path = fs::path(cam_dir) / "data.csv";
  std::ifstream csv(csv_path);
  if (!csv) throw InputError("cannot read '" + csv_path.string() + "'");
  std::vector<EurocImage> out;
  std::string line;
  while (std::getline(csv, line)) {
    if (line.empty() || line[0] == '#') continue;
    const auto comma = line.find(',');
    if (comma == std::string::npos) continue;
    std::string file = line.substr(comma + 1);
    while (!file.empty() && (file.back() == '\r' || file.back() == ' ')) file.pop_back();
    out.push_back({line.substr(0, comma), file});
  }
  return out;
}

}  // namespace bayes_stereo::core
