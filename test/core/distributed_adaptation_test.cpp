// Data-parallel self-supervised adaptation over c10d/Gloo: 2 ranks of the adapt tool on
// 127.0.0.1, each its own child process with one thread, adapting a tiny model on one toy pair.
#include <gtest/gtest.h>

#include <filesystem>
#include <opencv2/imgcodecs.hpp>
#include <string>
#include <vector>

#include "bayes_stereo/runtime/checkpoint.hpp"
#include "rank_support.hpp"
#include "test_support.hpp"

namespace bayes_stereo::core {
namespace {

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;
using test::launch2;
using test::maxParameterDifference;
using test::readText;
using test::waitExit;

class DataParallelAdaptation : public test::TempDirTest {
 protected:
  DataParallelAdaptation() : TempDirTest("bayes_dist_adapt") {}
  void SetUp() override {
    TempDirTest::SetUp();
    base_ = test::trainTinyCheckpoint(p("base"));
    // The toy pair (right = left shifted by 4 px) as the folders `--pairs L,R` reads.
    const auto toy = test::toyAdaptation(base_, p("unused"));
    fs::create_directories(dir_ / "L");
    fs::create_directories(dir_ / "R");
    cv::imwrite(p("L/a.png"), toy.pairs[0].left);
    cv::imwrite(p("R/a.png"), toy.pairs[0].right);
  }
  /// Adapt flags: `steps` steps, synthetic every 3rd (step 0), real pairs the others.
  std::vector<std::string> args(const std::string& out, long long steps) const {
    return {"--model",
            base_,
            "--out",
            p(out),
            "--pairs",
            p("L") + "," + p("R"),
            "--steps",
            std::to_string(steps),
            "--crop",
            "64x32",
            "--synthetic-every",
            "3",
            "--lr",
            "1e-3",
            "--warmup",
            "0",
            "--planned-examples",
            "100",
            "--log-every",
            "1",
            "--threads",
            "1",
            "--seed",
            "3",
            "--no-progress"};
  }
  std::string base_;
};

TEST_F(DataParallelAdaptation, TwoRanksOfBatchOneMatchOneRankOfBatchTwo) {
  // 3 steps (one synthetic, two on the real pair): 2 ranks x batch 1 against 1 rank x batch 2 on
  // the same examples (keys 2k, 2k+1). Only the order of float32 sums differs.
  ASSERT_EQ(launch2("adapt", args("dp", 3), p("dp.log")), 0) << readText(p("dp.log"));
  auto two = args("b2", 3);
  two.insert(two.end(), {"--batch", "2"});
  ASSERT_EQ(waitExit(test::spawnTool("adapt", two, p("b2.log")), 120), 0) << readText(p("b2.log"));
  ASSERT_EQ(waitExit(test::spawnTool("adapt", args("b1", 3), p("b1.log")), 120), 0)
      << readText(p("b1.log"));
  const double same = maxParameterDifference(p("dp/checkpoint.pt"), p("b2/checkpoint.pt"));
  const double other = maxParameterDifference(p("dp/checkpoint.pt"), p("b1/checkpoint.pt"));
  RecordProperty("max_difference_same_examples", std::to_string(same));
  RecordProperty("max_difference_batch_1", std::to_string(other));
  EXPECT_LT(same, 1e-4) << "2 ranks x batch 1 vs 1 rank x batch 2";
  // Batch 1 alone sees half the examples: its weights are far off (the comparison can fail).
  EXPECT_GT(other, 100 * std::max(same, 1e-6)) << "same " << same << " other " << other;
  const std::string log = readText(p("dp.log"));
  EXPECT_NE(log.find("bytes all-reduced per step"), std::string::npos) << log;
  // Rank 0 alone reports the run's end.
  const auto first = log.find("adapt: 4 steps, checkpoint in");
  EXPECT_NE(first, std::string::npos) << log;
  EXPECT_EQ(log.find("adapt: 4 steps, checkpoint in", first + 1), std::string::npos) << log;
  const auto meta = loadCheckpoint(p("dp/checkpoint.pt")).meta;
  EXPECT_EQ(meta.steps, 4);  // the base's step and 3 adaptation steps
  EXPECT_NE(readText(p("dp/state.json")).find("\"world_size\": 2"), std::string::npos);
}

TEST_F(DataParallelAdaptation, ResumeWithTheSameWorldSizeContinues) {
  // 4 steps straight vs 2 steps, then a resume to 4, both over 2 ranks: the same weights.
  ASSERT_EQ(launch2("adapt", args("a", 4), p("a.log")), 0) << readText(p("a.log"));
  ASSERT_EQ(launch2("adapt", args("b", 2), p("b.log")), 0) << readText(p("b.log"));
  auto resume = args("b", 4);
  resume.push_back("--resume");
  ASSERT_EQ(launch2("adapt", resume, p("b2.log")), 0) << readText(p("b2.log"));
  EXPECT_EQ(loadCheckpoint(p("b/checkpoint.pt")).meta.steps, 5);
  EXPECT_LE(maxParameterDifference(p("a/checkpoint.pt"), p("b/checkpoint.pt")), 1e-6);
}

TEST_F(DataParallelAdaptation, ARankThatDiesStopsTheOtherWithinTheTimeout) {
  const int port = test::freePort();
  const double timeout_s = 5.0;
  const pid_t r0 =
      test::spawnTool("adapt", test::rankArgs(args("o", 100000), 0, port, timeout_s), p("r0.log"));
  const pid_t r1 =
      test::spawnTool("adapt", test::rankArgs(args("o", 100000), 1, port, timeout_s), p("r1.log"));
  // Rank 0 prints a progress line per step; kill rank 1 once three steps are done.
  const auto t0 = Clock::now();
  while (readText(p("r0.log")).find("] 3/") == std::string::npos &&
         std::chrono::duration<double>(Clock::now() - t0).count() < 60)
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  ASSERT_NE(readText(p("r0.log")).find("] 3/"), std::string::npos) << readText(p("r0.log"));
  ::kill(r1, SIGKILL);
  waitExit(r1, 10);
  double took = -1;
  const int rc = waitExit(r0, timeout_s + 10, &took);
  EXPECT_NE(rc, 0);
  EXPECT_NE(rc, -2) << "rank 0 still ran " << timeout_s + 10 << " s after rank 1 died";
  const std::string log = readText(p("r0.log"));
  EXPECT_NE(log.find("failed: rank 1 stopped or cannot be reached"), std::string::npos) << log;
}

TEST(AdaptRunOptions, RejectsABatchOfZeroAndARankOutsideTheWorld) {
  auto o = test::toyAdaptation("in.pt", "out");
  o.batch = 0;
  EXPECT_THROW(o.validate(), ConfigError);
  o.batch = 1;
  o.distributed.world_size = 2;
  o.distributed.rank = 2;
  EXPECT_THROW(o.validate(), ConfigError);
  o.distributed.rank = 1;
  EXPECT_NO_THROW(o.validate());
}

}  // namespace
}  // namespace bayes_stereo::core
