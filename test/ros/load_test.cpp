// Load rostest (test/ros/load.test): 300 frames of a 64x32 bag played at 10x real time through
// bayes_stereo_node (tiny model, max_pending 1). The node survives, its queue and memory stay
// bounded, frames come out in order, and the counters add up exactly, frames lost before the
// node (planted header.seq gaps) included. load_lanes.test runs it again on a node with
// frames_in_flight 3 (private parameter ~ns names the node's namespace): frames estimated side by
// side must still be published in arrival order.
#include <bayes_stereo/DisparityUncertainty.h>
#include <gtest/gtest.h>

#include <chrono>
#include <cstdlib>
#include <filesystem>

#include "test_helpers.hpp"

using namespace bayes_stereo::test;

namespace {
std::string ns = "load";                                 // ~ns
std::string diag_node = "load/bayes_stereo: disparity";  // its diagnostics status name
constexpr int kFrames = 300;
constexpr double kBagRate = 30.0;    // Hz: the bag spans 10 s
constexpr double kTimeScale = 10.0;  // played in ~1 s
ros::NodeHandle* nh = nullptr;
}  // namespace

TEST(Load, ThreeHundredFramesAtTenTimesRealTime) {
  namespace fs = std::filesystem;
  const fs::path dir =
      fs::temp_directory_path() / ("bayes_stereo_load_" + std::to_string(getpid()));
  fs::create_directories(dir);
  const std::string bag_path = (dir / "load.bag").string();
  {
    const bayes_stereo::core::SyntheticSequence seq(64, 32, 5);
    bayes_stereo::StereoBagWriter bag(bag_path, "/" + ns, FakeCamera::kFrameId, kBagRate,
                                      ros::Time::now());
    std::vector<bayes_stereo::core::SyntheticFrame> frames;
    for (int i = 0; i < 8; ++i) frames.push_back(seq.frame(i));
    // Transport losses the node must still account for (header.seq gaps): every 50th frame is
    // missing altogether, and another one in 50 has no left image.
    using Omit = bayes_stereo::StereoBagWriter::Omit;
    for (int i = 0; i < kFrames; ++i)
      bag.write(frames[i % 8].left, frames[i % 8].right, seq.camera(),
                i % 50 == 25   ? Omit::kFrame
                : i % 50 == 40 ? Omit::kLeftImage
                               : Omit::kNothing);
  }

  Collector<diagnostic_msgs::DiagnosticArray> diags(*nh, "/diagnostics", 1000);
  Collector<bayes_stereo::DisparityUncertainty> outputs(*nh, ns + "/disparity_uncertainty", 1000);
  auto first = diags.waitFor(
      [](const auto& a) { return !diagValue(a, diag_node, "rss (MiB)").empty(); }, 30.0);
  ASSERT_TRUE(first) << "the node is not up";
  const double rss0 = std::stod(diagValue(*first, diag_node, "rss (MiB)"));

  // The real `rosbag play` (rosbag::Player in-process stops this node's subscriptions).
  // --wait-for-subscribers: the node subscribes lazily, once `outputs` is connected.
  const std::string cmd = "rosbag play -q --wait-for-subscribers -r " + std::to_string(kTimeScale) +
                          " " + bag_path + " __name:=" + ns + "_player >/dev/null 2>&1";
  const auto t0 = std::chrono::steady_clock::now();
  ASSERT_EQ(std::system(cmd.c_str()), 0) << cmd;
  const double play_s =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  // 10 s of bag in ~1 s; rosbag play also starts up (~1 s), sleeps 0.2 s after advertising and
  // waits for the subscribers.
  EXPECT_LT(play_s, 10.0 / kTimeScale + 4.0) << "the bag was not played at >= 10x real time";

  // Settled: nothing pending and the books balance exactly.
  diags.clear();
  auto settled = diags.waitFor(
      [](const auto& a) {
        return diagInt(a, diag_node, "pending") == 0 && diagInt(a, diag_node, "received") > 0;
      },
      60.0);
  if (!settled) {
    const auto all = diags.all();
    std::cout << "diagnostics received after the play: " << all.size() << "\n";
    if (!all.empty())
      for (const auto& s : all.back()->status)
        for (const auto& kv : s.values)
          std::cout << "  " << s.name << " " << kv.key << " = " << kv.value << "\n";
  }
  ASSERT_TRUE(settled) << "the node did not drain its queue (dead?)";
  const long long received = diagInt(*settled, diag_node, "received");
  const long long processed = diagInt(*settled, diag_node, "processed");
  const long long dropped = diagInt(*settled, diag_node, "dropped");
  const long long replaced = diagInt(*settled, diag_node, "dropped: replaced");
  RecordProperty("received", static_cast<int>(received));
  RecordProperty("processed", static_cast<int>(processed));
  RecordProperty("replaced", static_cast<int>(replaced));
  std::cout << "load: played " << kFrames << " frames in " << play_s << " s; received " << received
            << ", processed " << processed << ", dropped " << dropped << " (replaced " << replaced
            << ")\n";
  EXPECT_EQ(received, processed + dropped);
  EXPECT_EQ(dropped, replaced + diagInt(*settled, diag_node, "dropped: unsynchronised") +
                         diagInt(*settled, diag_node, "dropped: lost_upstream"))
      << "only the queue and lost messages may drop frames of a good bag";
  // Every frame of the bag is accounted for, the ones that never reached the node included; each
  // planted loss is counted once (the orphaned right halves are not counted again).
  EXPECT_EQ(received, kFrames);
  // A frame missing altogether is only seen as a seq gap (lost_upstream); a frame without its left
  // image is counted once, as lost_upstream when the gap is seen first or as unsynchronised when
  // the synchroniser gives up on its right half first (which comes first depends on the load).
  const long long lost = diagInt(*settled, diag_node, "dropped: lost_upstream");
  EXPECT_GE(lost, kFrames / 50);
  EXPECT_GE(lost + diagInt(*settled, diag_node, "dropped: unsynchronised"), 2 * kFrames / 50);
  EXPECT_GT(processed, 0);

  // Published in order, one output per processed frame. The node publishes a frame before it
  // counts it, but its diagnostics and its outputs are two connections: the last outputs can
  // still be on their way when the settled diagnostics arrive (seen: 258 of 259). The .test files
  // raise the outgoing queue (default 2), or roscpp may drop an output the node did publish when
  // this process falls behind (seen once under CPU load: 116 of 117).
  EXPECT_EQ(diagInt(*settled, diag_node, "param publish_queue_size"), 1000);
  const size_t delivered = outputs.waitForCount(static_cast<size_t>(processed), 5.0);
  const auto all = outputs.all();
  EXPECT_EQ(static_cast<long long>(delivered), processed);
  for (size_t i = 1; i < all.size(); ++i)
    EXPECT_LT(all[i - 1]->header.stamp, all[i]->header.stamp) << "out of order at " << i;

  // Bounded: the queue never held more than max_pending (+1 being processed), memory stayed flat.
  double rss_max = rss0;
  for (const auto& a : diags.all()) {
    EXPECT_LE(diagInt(*a, diag_node, "pending"), 2);
    const std::string v = diagValue(*a, diag_node, "rss (MiB)");
    if (!v.empty()) rss_max = std::max(rss_max, std::stod(v));
  }
  RecordProperty("rss_growth_mib", static_cast<int>(rss_max - rss0));
  EXPECT_LT(rss_max - rss0, 150.0) << "RSS grew from " << rss0 << " to " << rss_max << " MiB";
  fs::remove_all(dir);
}

int main(int argc, char** argv) {
  testing::InitGoogleTest(&argc, argv);
  ros::init(argc, argv, "load_test");
  ros::NodeHandle n;
  nh = &n;
  ros::param::get("~ns", ns);
  diag_node = ns + "/bayes_stereo: disparity";
  ros::AsyncSpinner spinner(2);
  spinner.start();
  const int rc = RUN_ALL_TESTS();
  spinner.stop();
  return rc;
}
