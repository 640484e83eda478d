// Helpers of the data-parallel tests: ranks of a tool as child processes on 127.0.0.1.
#pragma once

#include <arpa/inet.h>
#include <fcntl.h>
#include <gtest/gtest.h>
#include <netinet/in.h>
#include <signal.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "bayes_stereo/runtime/checkpoint.hpp"

namespace bayes_stereo::core::test {

/// A TCP port on 127.0.0.1 that was free a moment ago.
inline int freePort() {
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

/// `a` plus the flags of rank `rank` of 2 on 127.0.0.1:`port`.
inline std::vector<std::string> rankArgs(std::vector<std::string> a, int rank, int port,
                                         double timeout_s) {
  for (const std::string& s :
       {std::string("--world-size"), std::string("2"), std::string("--rank"), std::to_string(rank),
        std::string("--master"), "127.0.0.1:" + std::to_string(port), std::string("--dist-timeout"),
        std::to_string(timeout_s)})
    a.push_back(s);
  return a;
}

/// Starts the built tool `tool` (BAYES_STEREO_TOOL_DIR/tool) with `args`, stdout and stderr
/// into `log`.
inline pid_t spawnTool(const std::string& tool, const std::vector<std::string>& args,
                       const std::filesystem::path& log) {
  std::vector<std::string> all{std::string(BAYES_STEREO_TOOL_DIR) + "/" + tool};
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
inline int waitExit(pid_t pid, double timeout_s, double* took = nullptr) {
  using Clock = std::chrono::steady_clock;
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

inline std::string readText(const std::filesystem::path& p) {
  std::ifstream in(p);
  std::stringstream s;
  s << in.rdbuf();
  return s.str();
}

/// Runs 2 ranks of `tool` (train or adapt) through scripts/train_distributed.sh; its exit status.
inline int launch2(const std::string& tool, const std::vector<std::string>& args,
                   const std::filesystem::path& log) {
  const std::string dir = BAYES_STEREO_TOOL_DIR;
  std::string cmd = "BAYES_STEREO_TRAIN=" + dir + "/train BAYES_STEREO_ADAPT=" + dir + "/adapt " +
                    BAYES_STEREO_SOURCE_DIR + "/scripts/train_distributed.sh --tool " + tool + " 2";
  for (const auto& a : args) cmd += " '" + a + "'";
  cmd += " >" + log.string() + " 2>&1";
  const int rc = std::system(cmd.c_str());
  return WIFEXITED(rc) ? WEXITSTATUS(rc) : -1;
}

/// max |a - b| over every parameter of two checkpoints.
inline double maxParameterDifference(const std::filesystem::path& a,
                                     const std::filesystem::path& b) {
  auto pa = loadCheckpoint(a.string()).net->named_parameters();
  auto pb = loadCheckpoint(b.string()).net->named_parameters();
  EXPECT_EQ(pa.size(), pb.size());
  double worst = 0.0;
  for (const auto& kv : pa)
    worst = std::max(worst, (kv.value() - pb[kv.key()]).abs().max().item<double>());
  return worst;
}

}  // namespace bayes_stereo::core::test
