// Data-parallel training over c10d/Gloo: 2 ranks of the train tool on 127.0.0.1, each its own
// child process with one thread, on the tiny preset (64x32 crops).
#include <gtest/gtest.h>

#include <filesystem>
#include <string>
#include <vector>

#include "bayes_stereo/lab/distributed.hpp"
#include "bayes_stereo/runtime/checkpoint.hpp"
#include "bayes_stereo/runtime/error.hpp"
#include "rank_support.hpp"

namespace bayes_stereo::core {
namespace {

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

std::vector<std::string> tinyArgs(const fs::path& out, long long steps) {
  return {"--variant",    "probabilistic",
          "--preset",     "tiny",
          "--crop",       "64x32",
          "--out",        out.string(),
          "--steps",      std::to_string(steps),
          "--val-every",  "0",
          "--log-every",  "1",
          "--threads",    "1",
          "--seed",       "3",
          "--no-progress"};
}

using test::freePort;
using test::maxParameterDifference;
using test::rankArgs;
using test::readText;
using test::waitExit;

pid_t spawnTrain(const std::vector<std::string>& args, const fs::path& log) {
  return test::spawnTool("train", args, log);
}

int launch2(const std::vector<std::string>& args, const fs::path& log) {
  return test::launch2("train", args, log);
}

class DataParallelTraining : public ::testing::Test {
 protected:
  void SetUp() override {
    root_ = fs::temp_directory_path() / ("bayes_dist_" + std::to_string(getpid()));
    fs::create_directories(root_);
  }
  void TearDown() override { fs::remove_all(root_); }
  fs::path root_;
};

TEST_F(DataParallelTraining, TwoRanksOfBatchOneMatchOneRankOfBatchTwo) {
  // 3 steps: 2 ranks x batch 1 (examples 2s, 2s+1) against 1 rank x batch 2 (the same examples,
  // gradients accumulated in one process). Only the order of float32 sums differs.
  ASSERT_EQ(launch2(tinyArgs(root_ / "dp", 3), root_ / "dp.log"), 0) << readText(root_ / "dp.log");
  auto one = tinyArgs(root_ / "b2", 3);
  one.insert(one.end(), {"--batch", "2"});
  ASSERT_EQ(waitExit(spawnTrain(one, root_ / "b2.log"), 120), 0) << readText(root_ / "b2.log");
  ASSERT_EQ(waitExit(spawnTrain(tinyArgs(root_ / "b1", 3), root_ / "b1.log"), 120), 0);
  const double same =
      maxParameterDifference(root_ / "dp" / "checkpoint.pt", root_ / "b2" / "checkpoint.pt");
  const double other =
      maxParameterDifference(root_ / "dp" / "checkpoint.pt", root_ / "b1" / "checkpoint.pt");
  RecordProperty("max_difference_same_examples", std::to_string(same));
  RecordProperty("max_difference_batch_1", std::to_string(other));
  EXPECT_LT(same, 1e-4) << "2 ranks x batch 1 vs 1 rank x batch 2";
  // Batch 1 alone sees half the examples: its weights are far off (the comparison can fail).
  EXPECT_GT(other, 100 * std::max(same, 1e-6)) << "same " << same << " other " << other;
  EXPECT_NE(readText(root_ / "dp.log").find("bytes all-reduced per step"), std::string::npos);
  EXPECT_EQ(loadCheckpoint((root_ / "dp" / "checkpoint.pt").string()).meta.steps, 3);
}

TEST_F(DataParallelTraining, ResumeWithTheSameWorldSizeContinues) {
  // 4 steps straight vs 2 steps, stop, resume to 4, both over 2 ranks: the same weights. One KL
  // denominator for all (its default follows --steps).
  auto args = [&](const char* dir, long long steps) {
    auto a = tinyArgs(root_ / dir, steps);
    a.insert(a.end(), {"--planned-examples", "100"});
    return a;
  };
  ASSERT_EQ(launch2(args("a", 4), root_ / "a.log"), 0) << readText(root_ / "a.log");
  ASSERT_EQ(launch2(args("b", 2), root_ / "b.log"), 0) << readText(root_ / "b.log");
  auto resume = args("b", 4);
  resume.push_back("--resume");
  ASSERT_EQ(launch2(resume, root_ / "b2.log"), 0) << readText(root_ / "b2.log");
  EXPECT_EQ(loadCheckpoint((root_ / "b" / "checkpoint.pt").string()).meta.steps, 4);
  EXPECT_LE(maxParameterDifference(root_ / "a" / "checkpoint.pt", root_ / "b" / "checkpoint.pt"),
            1e-6);
}

TEST_F(DataParallelTraining, ARankThatDiesStopsTheOtherWithinTheTimeout) {
  const int port = freePort();
  const double timeout_s = 5.0;
  const pid_t r0 =
      spawnTrain(rankArgs(tinyArgs(root_ / "o", 100000), 0, port, timeout_s), root_ / "r0.log");
  const pid_t r1 =
      spawnTrain(rankArgs(tinyArgs(root_ / "o", 100000), 1, port, timeout_s), root_ / "r1.log");
  // Rank 0 prints a progress line per step; kill rank 1 once three steps are done.
  const auto t0 = Clock::now();
  while (readText(root_ / "r0.log").find("] 3/") == std::string::npos &&
         std::chrono::duration<double>(Clock::now() - t0).count() < 60)
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  ASSERT_NE(readText(root_ / "r0.log").find("] 3/"), std::string::npos)
      << readText(root_ / "r0.log");
  ::kill(r1, SIGKILL);
  waitExit(r1, 10);
  double took = -1;
  const int rc = waitExit(r0, timeout_s + 10, &took);
  EXPECT_NE(rc, 0);
  EXPECT_NE(rc, -2) << "rank 0 still ran " << timeout_s + 10 << " s after rank 1 died";
  EXPECT_LT(took, timeout_s + 10);
  const std::string log = readText(root_ / "r0.log");
  EXPECT_NE(log.find("failed: rank 1 stopped or cannot be reached"), std::string::npos) << log;
}

TEST_F(DataParallelTraining, ARankThatNeverJoinsIsNamedWithinTheTimeout) {
  const double timeout_s = 2.0;
  const pid_t r0 =
      spawnTrain(rankArgs(tinyArgs(root_ / "o", 10), 0, freePort(), timeout_s), root_ / "r0.log");
  double took = -1;
  EXPECT_EQ(waitExit(r0, timeout_s + 20, &took), 2);
  EXPECT_GE(took, timeout_s);
  EXPECT_LT(took, timeout_s + 20);
  const std::string log = readText(root_ / "r0.log");
  EXPECT_NE(log.find("rank(s) 1 never joined the rendezvous"), std::string::npos) << log;
}

TEST_F(DataParallelTraining, TheLauncherFailsWhenARankFails) {
  auto bad = tinyArgs(root_ / "x", 2);
  bad.insert(bad.end(), {"--crop", "70x32"});  // not a multiple of the architecture's 16
  EXPECT_NE(launch2(bad, root_ / "x.log"), 0);
  EXPECT_NE(readText(root_ / "x.log").find("exited with status"), std::string::npos);
}

TEST(DistributedOptions, RejectsARankOutsideTheWorld) {
  DistributedOptions d;
  d.world_size = 2;
  d.rank = 2;
  EXPECT_THROW(d.validate(), ConfigError);
  d.rank = 1;
  d.timeout_s = 0.0;
  EXPECT_THROW(d.validate(), ConfigError);
}

}  // namespace
}  // namespace bayes_stereo::core
