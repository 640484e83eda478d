// The refactor into runtime and lab libraries must not have changed behaviour: `infer` with a
// fixed seed gives bitwise-identical outputs before and after. The fixture holds a 64-bit FNV-1a
// hash of every output map's floats, recorded before the refactor, and the CPU signature it was
// recorded on (oneDNN's kernels differ between instruction sets, so bits are only comparable on
// the same CPU). On another CPU the test checks the same maps' means against the fixture within
// 1e-3 px instead. A failure prints this run's values: after an intended change of behaviour
// they replace the fixture, with the reason in the commit.
#include <gtest/gtest.h>
#include <sys/wait.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <sstream>

#include "bayes_stereo/lab/pfm_io.hpp"

namespace bayes_stereo::core {
namespace {

namespace fs = std::filesystem;

const char* kFixture = BAYES_STEREO_SOURCE_DIR "/test/fixtures/infer_checksum.json";
// A guided probabilistic model the project keeps unchanged (the default may be retrained).
const char* kModel = BAYES_STEREO_SOURCE_DIR "/models/fast_probabilistic_guided_pixelkl.pt";

std::uint64_t fnv1a(const cv::Mat& m) {
  std::uint64_t h = 1469598103934665603ull;
  for (int r = 0; r < m.rows; ++r) {
    const auto* p = m.ptr<unsigned char>(r);
    for (size_t i = 0; i < m.cols * m.elemSize(); ++i) h = (h ^ p[i]) * 1099511628211ull;
  }
  return h;
}

std::string hex(std::uint64_t v) {
  std::ostringstream s;
  s << std::hex << v;
  return s.str();
}

// The CPU's model name and feature flags, hashed: equal signatures run the same oneDNN kernels.
std::string cpuSignature() {
  std::ifstream in("/proc/cpuinfo");
  std::string line, model, flags;
  while (std::getline(in, line)) {
    if (model.empty() && line.rfind("model name", 0) == 0) model = line;
    if (flags.empty() && line.rfind("flags", 0) == 0) flags = line;
  }
  cv::Mat bytes(1, static_cast<int>(flags.size()), CV_8UC1, flags.data());
  return model.substr(model.find(':') + 1) + " / flags " + hex(fnv1a(bytes));
}

TEST(InferChecksum, InferIsBitwiseIdenticalToTheRecordedRun) {
  const fs::path dir =
      fs::temp_directory_path() / ("bayes_infer_checksum_" + std::to_string(getpid()));
  fs::create_directories(dir);
  cv::Mat big(96, 168, CV_8UC3);
  cv::RNG rng(13);
  rng.fill(big, cv::RNG::UNIFORM, 0, 255);
  cv::imwrite((dir / "left.png").string(), big(cv::Rect(8, 0, 160, 96)));
  cv::imwrite((dir / "right.png").string(), big(cv::Rect(0, 0, 160, 96)));

  nlohmann::json now;
  now["cpu"] = cpuSignature();
  for (const std::string mode : {"mc", "propagation"}) {
    const fs::path out = dir / mode;
    // One worker, one thread: the samples run in a fixed order on one core.
    const std::string cmd = std::string("OPENBLAS_NUM_THREADS=1 ") + BAYES_STEREO_TOOL_DIR +
                            "/infer --left " + (dir / "left.png").string() + " --right " +
                            (dir / "right.png").string() + " --model " + kModel +
                            " --samples 4 --seed 7 --workers 1 --threads-per-worker 1 "
                            "--uncertainty-mode " +
                            mode + " --out " + out.string() + " >/dev/null 2>&1";
    const int rc = std::system(cmd.c_str());
    ASSERT_TRUE(WIFEXITED(rc) && WEXITSTATUS(rc) == 0) << cmd;
    for (const std::string map : {"disparity", "aleatoric_variance", "epistemic_variance"}) {
      const cv::Mat m = readPfm((out / (map + ".pfm")).string());
      now["hash"][mode + "/" + map] = hex(fnv1a(m));
      now["mean"][mode + "/" + map] = cv::mean(m)[0];
    }
  }
  fs::remove_all(dir);

  std::ifstream in(kFixture);
  ASSERT_TRUE(in.good()) << "missing fixture " << kFixture;
  const auto want = nlohmann::json::parse(in);
  SCOPED_TRACE("this run, in the fixture's format: " + now.dump(2));
  ASSERT_EQ(want.at("mean").size(), 6u);
  for (const auto& [key, value] : want.at("mean").items()) {
    EXPECT_NEAR(now["mean"][key].get<double>(), value.get<double>(), 1e-3) << key;
  }
  if (want.at("cpu") == now["cpu"]) {
    for (const auto& [key, value] : want.at("hash").items()) {
      EXPECT_EQ(now["hash"][key], value) << key << " differs bitwise from the recorded run";
    }
  } else {
    std::cout << "[ INFO ] recorded on '" << want.at("cpu").get<std::string>() << "', this is '"
              << now["cpu"].get<std::string>() << "': means compared, bits not\n";
  }
}

}  // namespace
}  // namespace bayes_stereo::core
