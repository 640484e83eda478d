// The EuRoC MAV calibration reader (sensor.yaml, data.csv) that adapt and make_bag share.
#include "bayes_stereo/lab/euroc.hpp"

#include <gtest/gtest.h>
#include <unistd.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <string>

#include "bayes_stereo/runtime/error.hpp"
#include "test_support.hpp"

namespace bayes_stereo::core {
namespace {

namespace fs = std::filesystem;

// A sensor.yaml as EuRoC writes it, with `field` replaced by `value` when given.
std::string sensorYaml(const std::string& field = "", const std::string& value = "") {
  auto line = [&](const std::string& name, const std::string& v) {
    return name + ": " + (name == field ? value : v) + "\n";
  };
  return "%YAML:1.0\n" + line("resolution", "[64, 32]") +
         line("intrinsics", "[40.0, 41.0, 31.5, 15.5]") +
         line("distortion_coefficients", "[0.1, -0.01, 0.001, 0.0002]") +
         "T_BS:\n  cols: 4\n  rows: 4\n  " +
         line("data", "[1, 0, 0, 0.05, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]");
}

std::string writeYaml(const std::string& text) {
  const fs::path p =
      fs::temp_directory_path() / ("bayes_euroc_" + std::to_string(getpid()) + "_sensor.yaml");
  std::ofstream(p) << text;
  return p.string();
}

std::string errorOf(const std::string& yaml_text) {
  const std::string path = writeYaml(yaml_text);
  try {
    readEurocCamera(path);
  } catch (const InputError& e) {
    fs::remove(path);
    return e.what();
  }
  fs::remove(path);
  return "";
}

TEST(EurocCalibration, ReadsTheFieldsOfOneSensorYaml) {
  const std::string path = writeYaml(sensorYaml());
  const EurocCamera c = readEurocCamera(path);
  fs::remove(path);
  EXPECT_EQ(c.size, cv::Size(64, 32));
  EXPECT_DOUBLE_EQ(c.k(0, 0), 40.0);
  EXPECT_DOUBLE_EQ(c.k(1, 1), 41.0);
  EXPECT_DOUBLE_EQ(c.k(0, 2), 31.5);
  EXPECT_DOUBLE_EQ(c.k(1, 2), 15.5);
  EXPECT_DOUBLE_EQ(c.k(2, 2), 1.0);
  ASSERT_EQ(c.dist.total(), 4u);
  EXPECT_DOUBLE_EQ(c.dist.at<double>(3), 0.0002);
  EXPECT_DOUBLE_EQ(c.t_bs(0, 3), 0.05);
  EXPECT_DOUBLE_EQ(c.t_bs(3, 3), 1.0);
}

TEST(EurocCalibration, MalformedSensorYamlIsRefusedNamingTheField) {
  EXPECT_NE(errorOf(sensorYaml("intrinsics", "[40.0, 41.0, 31.5]")).find("intrinsics must hold 4"),
            std::string::npos);
  EXPECT_NE(errorOf(sensorYaml("intrinsics", "[.Nan, 41.0, 31.5, 15.5]")).find("not finite"),
            std::string::npos);
  EXPECT_NE(errorOf(sensorYaml("resolution", "[8, 32]")).find("resolution out of range"),
            std::string::npos);
  EXPECT_NE(errorOf(sensorYaml("data", "[1, 0, 0]")).find("T_BS.data"), std::string::npos);
  EXPECT_NE(errorOf("not: [yaml").find("cannot read EuRoC calibration"), std::string::npos);
  EXPECT_THROW(readEurocCamera("/nonexistent/sensor.yaml"), InputError);
}

TEST(EurocCalibration, RectifiesTheRecordedRigToItsBaseline) {
  const std::string mav0 = test::sharedData() + "/euroc_micro/mav0";
  ASSERT_TRUE(fs::exists(mav0)) << "EuRoC excerpt missing under " << mav0;
  const EurocCalibration cal = readEurocCalibration(mav0);
  EXPECT_EQ(cal.left.size, cv::Size(752, 480));
  EXPECT_NEAR(cal.baseline_m, 0.110, 0.002);
  // Zero disparity at infinity: one focal length; the right projection carries -f x baseline.
  const double f = cal.p1.at<double>(0, 0);
  EXPECT_DOUBLE_EQ(cal.p2.at<double>(0, 0), f);
  EXPECT_NEAR(-cal.p2.at<double>(0, 3) / f, cal.baseline_m, 1e-9);
  EXPECT_DOUBLE_EQ(cal.p1.at<double>(0, 3), 0.0);
  // The rectifying rotations are rotations.
  for (const cv::Mat& r : {cal.r1, cal.r2}) EXPECT_NEAR(cv::determinant(r), 1.0, 1e-9);
  EXPECT_THROW(readEurocCalibration(test::sharedData() + "/nonexistent"), InputError);
}

TEST(EurocCalibration, ImageListKeepsFileOrderAndSkipsComments) {
  const fs::path cam = fs::temp_directory_path() / ("bayes_euroc_cam_" + std::to_string(getpid()));
  fs::create_directories(cam);
  std::ofstream(cam / "data.csv") << "#timestamp [ns],filename\n"
                                  << "20,20.png\r\n"
                                  << "\n"
                                  << "no comma here\n"
                                  << "10,10.png  \n";
  const auto list = readEurocImageList(cam.string());
  fs::remove_all(cam);
  ASSERT_EQ(list.size(), 2u);
  EXPECT_EQ(list[0].stamp_ns, "20");
  EXPECT_EQ(list[0].file, "20.png");
  EXPECT_EQ(list[1].stamp_ns, "10");
  EXPECT_EQ(list[1].file, "10.png");
  EXPECT_THROW(readEurocImageList(cam.string()), InputError);
  const auto recorded = readEurocImageList(test::sharedData() + "/euroc_micro/mav0/cam0");
  EXPECT_EQ(recorded.size(), 95u);  // data.csv: a header and 95 rows
}

}  // namespace
}  // namespace bayes_stereo::core
