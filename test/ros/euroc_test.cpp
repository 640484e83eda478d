// Real rig (test/ros/euroc.test): raw EuRoC MAV frames, rectified by image_proc inside
// bayes_stereo_raw.launch, through the default model. Checks the DisparityImage's f and T against
// the calibration, REP-118 depth against disparity (Z d = f T), finite non-negative variances, the
// frame accounting, and that launch arguments reached the node (its diagnostics list every
// parameter in effect).
#include <gtest/gtest.h>
#include <ros/ros.h>
#include <sensor_msgs/Image.h>
#include <stereo_msgs/DisparityImage.h>

#include <cmath>
#include <cstdlib>
#include <filesystem>

#include "bag_writer.hpp"
#include "test_helpers.hpp"

namespace fs = std::filesystem;
using bayes_stereo::test::Collector;
using bayes_stereo::test::diagInt;
using bayes_stereo::test::diagValue;

namespace {

ros::NodeHandle* nh = nullptr;
// The nodelet is named without the leading slash in its diagnostics ("stereo/bayes_stereo: ...").
constexpr const char* kNode = "stereo/bayes_stereo";
constexpr int kFrames = 6;

// The shared validation data is part of the project's environment: absent, the test fails naming
// the folder. BAYES_STEREO_DATA overrides the location.
std::string sharedData() {
  if (const char* env = std::getenv("BAYES_STEREO_DATA")) return env;
  const std::string beside = BAYES_STEREO_SOURCE_DIR "/../shared/data";
  return fs::is_directory(beside) ? beside : std::string("/work/shared/data");
}

cv::Mat view(const sensor_msgs::Image& m) {
  return cv::Mat(static_cast<int>(m.height), static_cast<int>(m.width), CV_32FC1,
                 const_cast<uint8_t*>(m.data.data()), m.step);
}

}  // namespace

TEST(Euroc, RawFramesThroughTheRawLaunchFile) {
  const std::string euroc = sharedData() + "/euroc_micro";
  ASSERT_TRUE(fs::is_directory(euroc)) << euroc << " is absent (set BAYES_STEREO_DATA)";
  const auto rig = bayes_stereo::loadEurocRig(euroc, "stereo_optical");
  // The calibration's own numbers (sensor.yaml): ~0.110 m baseline, fu ~458 px.
  ASSERT_NEAR(rig.baseline_m, 0.110, 0.002);
  const double f_expected = rig.left_info.P[0];
  ASSERT_GT(f_expected, 300.0);
  ASSERT_NEAR(-rig.right_info.P[3] / rig.right_info.P[0], rig.baseline_m, 1e-9 * rig.baseline_m);

  // The bag is made by the tool a user runs, into build/ (never committed).
  const std::string dir = BAYES_STEREO_SOURCE_DIR "/build/test_data";
  fs::create_directories(dir);
  const std::string bag = dir + "/euroc_micro_" + std::to_string(kFrames) + ".bag";
  const std::string make = std::string(BAYES_STEREO_BIN_DIR) + "/make_bag --euroc " + euroc +
                           " --frames " + std::to_string(kFrames) + " --out " + bag;
  ASSERT_EQ(std::system(make.c_str()), 0) << make;

  Collector<diagnostic_msgs::DiagnosticArray> diags(*nh, "/diagnostics", 1000);
  Collector<stereo_msgs::DisparityImage> disparities(*nh, "/stereo/disparity", 100);
  Collector<sensor_msgs::Image> depths(*nh, "/stereo/depth/image_rect", 100);
  Collector<sensor_msgs::Image> depth_vars(*nh, "/stereo/depth/variance", 100);
  Collector<sensor_msgs::Image> aleatoric(*nh, "/stereo/aleatoric_variance", 100);
  Collector<sensor_msgs::Image> epistemic(*nh, "/stereo/epistemic_variance", 100);
  auto up =
      diags.waitFor([](const auto& a) { return !diagValue(a, kNode, "rss (MiB)").empty(); }, 60.0);
  ASSERT_TRUE(up) << "the node is not up (a relative camera:=stereo must work)";

  // Launch arguments reached the node (what it runs with, not just the parameter server).
  EXPECT_EQ(diagInt(*up, kNode, "param max_pending"), 4);
  EXPECT_EQ(diagInt(*up, kNode, "param queue_size"), 7);
  EXPECT_EQ(diagInt(*up, kNode, "param seed"), 3);
  EXPECT_EQ(diagValue(*up, kNode, "param model"), "models/fast_probabilistic_guided_window3.pt");

  // 20 Hz recording at -r 0.1: 2 Hz, the rate of the acceptance run.
  const std::string play = "rosbag play -q --wait-for-subscribers -r 0.1 " + bag +
                           " __name:=euroc_player >/dev/null 2>&1";
  ASSERT_EQ(std::system(play.c_str()), 0) << play;

  diags.clear();
  auto settled = diags.waitFor(
      [](const auto& a) {
        const long long received = diagInt(a, kNode, "received");
        return diagInt(a, kNode, "pending") == 0 && received > 0 &&
               received == diagInt(a, kNode, "processed") + diagInt(a, kNode, "dropped");
      },
      120.0);
  ASSERT_TRUE(settled) << "the node did not drain its queue";
  const long long received = diagInt(*settled, kNode, "received");
  const long long processed = diagInt(*settled, kNode, "processed");
  const long long dropped = diagInt(*settled, kNode, "dropped");
  std::cout << "euroc: received " << received << ", processed " << processed << ", dropped "
            << dropped << "; arrival->publish mean "
            << diagValue(*settled, kNode, "latency arrival->publish mean (ms)") << " ms\n";
  EXPECT_EQ(received, processed + dropped);
  EXPECT_EQ(received, kFrames) << "every played pair is synchronised and reaches the node";
  EXPECT_EQ(diagValue(*settled, kNode, "left image topic"), "/stereo/left/image_rect_color")
      << "image_topic auto takes image_proc's colour output";
  EXPECT_EQ(dropped, diagInt(*settled, kNode, "dropped: replaced"))
      << "good frames are dropped only by the queue";
  EXPECT_GT(processed, 0);

  // Outputs of one frame, matched by stamp (each output is published before the frame counts as
  // processed; transport may still be on its way, hence the waits).
  const size_t delivered = disparities.waitForCount(static_cast<size_t>(processed), 10.0);
  const auto all = disparities.all();
  auto of = [](Collector<sensor_msgs::Image>& c, const ros::Time& stamp) {
    return c.waitFor([&](const sensor_msgs::Image& m) { return m.header.stamp == stamp; }, 10.0);
  };
  EXPECT_EQ(static_cast<long long>(delivered), processed);
  ASSERT_FALSE(all.empty());
  for (const auto& d : all) {
    SCOPED_TRACE(d->header.stamp.toNSec());
    EXPECT_NEAR(d->f, f_expected, 1e-4 * f_expected) << "f from the rectified calibration";
    EXPECT_NEAR(d->T, rig.baseline_m, 1e-4 * rig.baseline_m) << "T = the calibration's baseline";
    const auto depth_msg = of(depths, d->header.stamp), var_msg = of(depth_vars, d->header.stamp);
    const auto alea_msg = of(aleatoric, d->header.stamp), epi_msg = of(epistemic, d->header.stamp);
    ASSERT_TRUE(depth_msg && var_msg && alea_msg && epi_msg) << "an output of the frame is missing";
    const auto& depth = *depth_msg;
    EXPECT_EQ(depth.encoding, "32FC1");
    ASSERT_EQ(depth.width, d->image.width);
    ASSERT_EQ(depth.height, d->image.height);
    const cv::Mat dm = view(d->image), z = view(depth), zv = view(*var_msg);
    const cv::Mat av = view(*alea_msg), ev = view(*epi_msg);
    const double ft = static_cast<double>(d->f) * d->T;
    long valid = 0, bad_product = 0, bad_variance = 0, bad_invalid = 0;
    for (int y = 0; y < dm.rows; ++y)
      for (int x = 0; x < dm.cols; ++x) {
        const float disp = dm.at<float>(y, x), zz = z.at<float>(y, x);
        if (!(std::isfinite(av.at<float>(y, x)) && av.at<float>(y, x) >= 0.0f &&
              std::isfinite(ev.at<float>(y, x)) && ev.at<float>(y, x) >= 0.0f))
          ++bad_variance;
        if (std::isfinite(zz)) {
          ++valid;
          if (std::abs(zz * disp - ft) > 1e-3 * ft) ++bad_product;
          if (!(std::isfinite(zv.at<float>(y, x)) && zv.at<float>(y, x) >= 0.0f)) ++bad_variance;
        } else if (disp >= d->min_disparity && disp > 0.0f &&
                   x >= static_cast<int>(d->valid_window.x_offset)) {
          ++bad_invalid;  // a usable disparity must have a depth
        }
      }
    EXPECT_GT(valid, dm.total() / 4) << "most of the valid window has a depth";
    EXPECT_EQ(bad_product, 0) << "Z d = f T to 1e-3 relative";
    EXPECT_EQ(bad_variance, 0) << "variances finite and >= 0";
    EXPECT_EQ(bad_invalid, 0);
  }
}

int main(int argc, char** argv) {
  testing::InitGoogleTest(&argc, argv);
  ros::init(argc, argv, "euroc_test");
  ros::NodeHandle n;
  nh = &n;
  ros::AsyncSpinner spinner(2);
  spinner.start();
  const int rc = RUN_ALL_TESTS();
  spinner.stop();
  return rc;
}
