// rostest of what a ROS user wires around the node (test/ros/ros_user.test): bayes_stereo.launch
// included under <group ns="robot1"> with its default camera namespace (stereo), a camera that
// publishes mono image_rect and colour image_rect_color, and depth_image_proc/point_cloud_xyz on
// the node's depth/image_rect + depth/camera_info.
#include <gtest/gtest.h>
#include <sensor_msgs/CameraInfo.h>
#include <sensor_msgs/PointCloud2.h>
#include <stereo_msgs/DisparityImage.h>

#include <cmath>
#include <cstring>

#include "test_helpers.hpp"

using namespace bayes_stereo::test;

namespace {

constexpr double kTimeout = 60.0;  // s: the CI machine is shared
constexpr int kW = 64, kH = 32;
constexpr const char* kNode = "robot1/stereo/bayes_stereo: disparity";
ros::NodeHandle* nh = nullptr;

float cloudZ(const sensor_msgs::PointCloud2& c, int x, int y) {
  int offset = -1;
  for (const auto& f : c.fields)
    if (f.name == "z") offset = static_cast<int>(f.offset);
  if (offset < 0) return NAN;
  float z;
  std::memcpy(&z, &c.data[static_cast<size_t>(y) * c.row_step + x * c.point_step + offset],
              sizeof(float));
  return z;
}

}  // namespace

TEST(RosUser, GroupNamespaceColourInputAndDepthCloud) {
  FakeCamera camera(*nh, "/robot1/stereo", 10.0, /*colour=*/true);
  Collector<diagnostic_msgs::DiagnosticArray> diags(*nh, "/diagnostics", 200);
  Collector<sensor_msgs::Image> depths(*nh, "/robot1/stereo/depth/image_rect", 50);
  Collector<sensor_msgs::CameraInfo> infos(*nh, "/robot1/stereo/depth/camera_info", 50);
  Collector<stereo_msgs::DisparityImage> disparities(*nh, "/robot1/stereo/disparity", 50);
  Collector<sensor_msgs::PointCloud2> clouds(*nh, "/robot1/stereo/depth/points", 50);

  // The include under <group ns="robot1"> lands in /robot1/stereo.
  auto d = disparities.waitFor([](const auto&) { return true; }, kTimeout);
  ASSERT_TRUE(d) << "no /robot1/stereo/disparity";
  EXPECT_EQ(d->image.width, static_cast<uint32_t>(kW));

  // image_topic auto: the colour images, not the mono ones beside them.
  auto diag = diags.waitFor(
      [](const auto& a) { return !diagValue(a, kNode, "left image topic").empty(); }, kTimeout);
  ASSERT_TRUE(diag) << "no diagnostics of " << kNode;
  EXPECT_EQ(diagValue(*diag, kNode, "left image topic"), "/robot1/stereo/left/image_rect_color");
  EXPECT_EQ(diagValue(*diag, kNode, "param image_topic"), "auto");

  // depth_image_proc turns depth/image_rect + depth/camera_info into a cloud, as for any depth
  // camera: same stamp, organised, its Z the depth image's.
  auto cloud = clouds.waitFor([](const auto&) { return true; }, kTimeout);
  ASSERT_TRUE(cloud) << "depth_image_proc/point_cloud_xyz made no cloud of depth/image_rect";
  EXPECT_EQ(cloud->width, static_cast<uint32_t>(kW));
  EXPECT_EQ(cloud->height, static_cast<uint32_t>(kH));
  EXPECT_EQ(cloud->header.frame_id, FakeCamera::kFrameId);
  const auto stamp = cloud->header.stamp;
  auto depth = depths.waitFor([&](const auto& m) { return m.header.stamp == stamp; }, kTimeout);
  auto info = infos.waitFor([&](const auto& m) { return m.header.stamp == stamp; }, kTimeout);
  ASSERT_TRUE(depth && info) << "the cloud's depth image or camera_info is missing";
  EXPECT_EQ(info->width, depth->width);
  EXPECT_EQ(info->height, depth->height);
  EXPECT_EQ(info->header.frame_id, depth->header.frame_id);
  EXPECT_DOUBLE_EQ(info->P[0], camera.camera().fx);
  ASSERT_EQ(depth->encoding, "32FC1");
  const cv::Mat z(kH, kW, CV_32FC1, const_cast<uint8_t*>(depth->data.data()), depth->step);
  int finite = 0;
  for (int y = 0; y < kH; ++y)
    for (int x = 0; x < kW; ++x) {
      const float zd = z.at<float>(y, x), zc = cloudZ(*cloud, x, y);
      if (std::isfinite(zd)) {
        ++finite;
        EXPECT_NEAR(zc, zd, 1e-5f * zd) << "at " << x << "," << y;
      } else {
        EXPECT_FALSE(std::isfinite(zc)) << "at " << x << "," << y;
      }
    }
  EXPECT_GT(finite, kW * kH / 4) << "most of the valid window has a depth";
}

int main(int argc, char** argv) {
  testing::InitGoogleTest(&argc, argv);
  ros::init(argc, argv, "ros_user_test");
  ros::NodeHandle n;
  nh = &n;
  ros::AsyncSpinner spinner(4);
  spinner.start();
  const int rc = RUN_ALL_TESTS();
  spinner.stop();
  return rc;
}
