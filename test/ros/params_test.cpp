// Start-up failures (test/ros/params.test): bayes_stereo_node with an invalid parameter or a
// missing / corrupt model must print one clear fatal message and exit non-zero. Every field's
// validation is covered by unit_test.cpp; here a few cases go through the real node (each start
// loads LibTorch, ~2 s).
#include <gtest/gtest.h>
#include <ros/ros.h>
#include <sys/wait.h>

#include <array>
#include <cstdio>
#include <fstream>
#include <string>

namespace {

struct Result {
  int exit_code = -1;
  std::string output;
};

// Runs bayes_stereo_node with `args` (ROS remapping syntax) under this test's master.
Result runNode(const std::string& args) {
  static int n = 0;
  const std::string cmd = std::string(BAYES_STEREO_BIN_DIR) + "/bayes_stereo_node __name:=bad_" +
                          std::to_string(n++) + " " + args + " 2>&1";
  Result r;
  FILE* p = popen(cmd.c_str(), "r");
  if (!p) return r;
  std::array<char, 4096> buf;
  size_t got;
  while ((got = fread(buf.data(), 1, buf.size(), p)) > 0) r.output.append(buf.data(), got);
  const int status = pclose(p);
  r.exit_code = WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
  return r;
}

void expectFatal(const std::string& args, const std::string& message) {
  SCOPED_TRACE(args);
  const Result r = runNode(args);
  EXPECT_NE(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("cannot start"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find(message), std::string::npos) << "expected '" << message << "' in:\n"
                                                       << r.output;
}

const std::string kTiny = "_model:=random:probabilistic:tiny ";

}  // namespace

TEST(Params, InvalidValuesAreFatal) {
  expectFatal(kTiny + "_num_samples:=0", "~num_samples = 0: must be in [1, 1024]");
  expectFatal(kTiny + "_max_pending:=0", "~max_pending = 0");
  expectFatal(kTiny + "_viz_disparity_min:=10.0 _viz_disparity_max:=5.0", "~viz_disparity_max = 5");
}

TEST(Params, WrongTypesAreFatal) {
  expectFatal(kTiny + "_approximate_sync:=maybe",
              "approximate_sync has type string, expected bool");
}

TEST(Params, MissingModelIsFatal) {
  expectFatal("_model:=/nonexistent/bayes_stereo/model.pt", "does not exist");
}

TEST(Params, CorruptModelIsFatal) {
  const std::string path = "/tmp/bayes_stereo_params_test_corrupt.pt";
  std::ofstream(path) << "this is not a checkpoint";
  expectFatal("_model:=" + path, "not a readable");
  std::remove(path.c_str());
}

TEST(Params, BadModelSpecIsFatal) { expectFatal("_model:=random:nonsense:tiny", "nonsense"); }

int main(int argc, char** argv) {
  testing::InitGoogleTest(&argc, argv);
  ros::init(argc, argv, "params_test");  // the child nodes need this test's master to be up
  return RUN_ALL_TESTS();
}
