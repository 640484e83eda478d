// rostest of the node with online_adaptation on (test/ros/online_adaptation.test): frames are
// published as without it, the diagnostics report the adaptation, ~save_adapted_model writes a
// checkpoint of the weights in use (atomically, metadata naming its parent) and
// ~reset_adaptation goes back to the shipped weights.
#include <gtest/gtest.h>
#include <std_srvs/Trigger.h>
#include <stereo_msgs/DisparityImage.h>

#include <filesystem>

#include "bayes_stereo/runtime/checkpoint.hpp"
#include "test_helpers.hpp"

using namespace bayes_stereo::test;

namespace {

constexpr double kTimeout = 60.0;  // s: the CI machine is shared
constexpr const char* kNode = "stereo/bayes_stereo: disparity";
constexpr const char* kSaved = "/tmp/bayes_stereo_online_adaptation_test.pt";
ros::NodeHandle* nh = nullptr;

bool call(const std::string& service, std_srvs::Trigger& t) {
  if (!ros::service::waitForService(service, ros::Duration(kTimeout))) return false;
  return ros::service::call(service, t);
}

}  // namespace

TEST(OnlineAdaptation, PublishesReportsSavesAndResets) {
  FakeCamera camera(*nh, "/stereo", 10.0, /*colour=*/true);
  Collector<diagnostic_msgs::DiagnosticArray> diags(*nh, "/diagnostics", 200);
  Collector<stereo_msgs::DisparityImage> disparities(*nh, "/stereo/disparity", 50);
  ASSERT_TRUE(disparities.waitFor([](const auto&) { return true; }, kTimeout))
      << "no disparity with online adaptation on";
  // The frames reach the adapter: it screens them (accepted or refused, each counted).
  auto diag = diags.waitFor(
      [](const auto& a) {
        const std::string offered = diagValue(a, kNode, "adaptation frames offered");
        return !offered.empty() && offered != "0";
      },
      kTimeout);
  ASSERT_TRUE(diag) << "no adaptation diagnostics of " << kNode;
  EXPECT_EQ(diagValue(*diag, kNode, "param online_adaptation"), "True");
  EXPECT_EQ(diagValue(*diag, kNode, "param adaptation_period"), "1");
  EXPECT_EQ(diagValue(*diag, kNode, "adaptation errors"), "0");
  EXPECT_FALSE(diagValue(*diag, kNode, "adaptation CPU share").empty());

  std_srvs::Trigger save;
  ASSERT_TRUE(call("/stereo/bayes_stereo/save_adapted_model", save));
  EXPECT_TRUE(save.response.success) << save.response.message;
  ASSERT_TRUE(std::filesystem::exists(kSaved)) << save.response.message;
  EXPECT_FALSE(std::filesystem::exists(std::string(kSaved) + ".tmp"));
  const auto saved = bayes_stereo::core::loadCheckpoint(kSaved);
  EXPECT_NE(saved.meta.training.find("adapted online (no ground truth) from"), std::string::npos)
      << saved.meta.training;
  EXPECT_EQ(saved.options.preset, "tiny");

  std_srvs::Trigger reset;
  ASSERT_TRUE(call("/stereo/bayes_stereo/reset_adaptation", reset));
  EXPECT_TRUE(reset.response.success) << reset.response.message;
  EXPECT_TRUE(diags.waitFor(
      [](const auto& a) { return diagValue(a, kNode, "adaptation resets") == "1"; }, kTimeout))
      << "the reset is not in the diagnostics";
  // Frames still come after the reset.
  const ros::Time after = ros::Time::now();
  EXPECT_TRUE(disparities.waitFor([&](const auto& d) { return d.header.stamp > after; }, kTimeout));
  std::filesystem::remove(kSaved);
}

int main(int argc, char** argv) {
  testing::InitGoogleTest(&argc, argv);
  ros::init(argc, argv, "online_adaptation_test");
  ros::NodeHandle n;
  nh = &n;
  ros::AsyncSpinner spinner(4);
  spinner.start();
  const int rc = RUN_ALL_TESTS();
  spinner.stop();
  return rc;
}
