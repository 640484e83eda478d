// Data-parallel training over c10d/Gloo: 2 ranks of the train tool on 127.0.0.1, each its own
// child process with one thread, on the tiny preset (64x32 crops).
#include <arpa/inet.h>
#include <fcntl.h>
#include <gtest/gtest.h>
#include <netinet/in.h>
#include <signal.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <thread>

#include "bayes_stereo/lab/distributed.hpp"
#include "bayes_stereo/runtime/checkpoint.hpp"
#include "bayes_stereo/runtime/error.hpp"

namespace bayes_stereo::core {
namespace {

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

const std::string kTrain = std::string(BAYES_STEREO_TOOL_DIR) + "/train";

/// A TCP port on 127.0.0.1 that was free a moment ago.
int freePort() {
  const int s = ::socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  a.sin_port = 0;
  ::bind(s, reinterpret_cast<sockaddr*>(&a), sizeof(a));
  socklen_t n = sizeof(a);
  ::getsockname(s, reinterpret_cast<sockaddr*>(&a), &n);
  ::close(s);
  return ntohs(a.sin_port);
}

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

std::vector<std::string> rankArgs(std::vector<std::string> a, int rank, int port,
                                  double timeout_s) {
  for (const std::string& s :
       {std::string("--world-size"), std::string("2"), std::string("--rank"), std::to_string(rank),
        std::string("--master"), "127.0.0.1:" + std::to_string(port), std::string("--dist-timeout"),
        std::to_string(timeout_s)})
    a.push_back(s);
  return a;
}

/// Starts the train tool with `args`, stdout and stderr into `log`.
pid_t spawnTrain(const std::vector<std::string>& args, const fs::path& log) {
  std::vector<std::string> all{kTrain};
  all.insert(all.end(), args.begin(), args.end());
  std::vector<char*> argv;
  for (auto& s : all) argv.push_back(s.data());
  argv.push_back(nullptr);
  const std::string log_s = log.string();
  const pid_t pid = ::fork();
  if (pid == 0) {  // only async-signal-safe calls until exec
    const int fd = ::open(log_s.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
    ::dup2(fd, 1);
    ::dup2(fd, 2);
    ::execv(argv[0], argv.data());
    ::_exit(127);
  }
  return pid;
}

/// Its exit status, -1 if a signal ended it, -2 if it ran past `timeout_s` (then killed);
/// `took` is the wait in s.
int waitExit(pid_t pid, double timeout_s, double* took = nullptr) {
  const auto t0 = Clock::now();
  int status = 0;
  while (::waitpid(pid, &status, WNOHANG) == 0) {
    if (std::chrono::duration<double>(Clock::now() - t0).count() > timeout_s) {
      ::kill(pid, SIGKILL);
      ::waitpid(pid, &status, 0);
      return -2;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  if (took) *took = std::chrono::duration<double>(Clock::now() - t0).count();
  return WIFEXITED(status) ? WEXITSTATUS(status) : -1;
}

std::string readText(const fs::path& p) {
  std::ifstream in(p);
  std::stringstream s;
  s << in.rdbuf();
  return s.str();
}

/// Runs both ranks through scripts/train_distributed.sh; its exit status.
int launch2(const std::vector<std::string>& args, const fs::path& log) {
  std::string cmd = "BAYES_STEREO_TRAIN=" + kTrain + " " + BAYES_STEREO_SOURCE_DIR +
                    "/scripts/train_distributed.sh 2";
  for (const auto& a : args) cmd += " '" + a + "'";
  cmd += " >" + log.string() + " 2>&1";
  const int rc = std::system(cmd.c_str());
  return WIFEXITED(rc) ? WEXITSTATUS(rc) : -1;
}

/// max |a - b| over every parameter of two checkpoints.
double maxParameterDifference(const fs::path& a, const fs::path& b) {
  auto pa = loadCheckpoint(a.string()).net->named_parameters();
  auto pb = loadCheckpoint(b.string()).net->named_parameters();
  EXPECT_EQ(pa.size(), pb.size());
  double worst = 0.0;
  for (const auto& kv : pa)
    worst = std::max(worst, (kv.value() - pb[kv.key()]).abs().max().item<double>());
  return worst;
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
