// Helpers shared by the core tests.
#pragma once

#include <gtest/gtest.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <opencv2/imgproc.hpp>
#include <string>
#include <utility>

#include "bayes_stereo/lab/adaptation.hpp"
#include "bayes_stereo/lab/dataset.hpp"
#include "bayes_stereo/lab/synthetic_generator.hpp"
#include "bayes_stereo/lab/training_session.hpp"
#include "bayes_stereo/runtime/checkpoint.hpp"
#include "bayes_stereo/runtime/error.hpp"
#include "bayes_stereo/runtime/estimator.hpp"
#include "bayes_stereo/runtime/gcnet.hpp"

namespace bayes_stereo::core::test {

/// The shared data folder (../shared/data beside the checkout, BAYES_STEREO_DATA, or
/// /work/shared/data).
inline std::string sharedData() {
  namespace fs = std::filesystem;
  if (const char* e = std::getenv("BAYES_STEREO_DATA")) return e;
  const fs::path beside = fs::path(BAYES_STEREO_SOURCE_DIR) / ".." / "shared" / "data";
  if (fs::exists(beside)) return beside.string();
  return "/work/shared/data";
}

/// Writes a tiny probabilistic network with SGBM hint channels (torch seed `seed`) to `path`.
inline void saveTinyHintedCheckpoint(const std::string& path, std::uint64_t seed) {
  auto o = ModelOptions::tiny(Variant::kProbabilistic);
  o.hints = true;
  torch::manual_seed(seed);
  GcNet net(o);
  CheckpointMeta meta;
  meta.name = "hinted";
  saveCheckpoint(path, net, meta);
}

/// T = `samples` on one worker: a tiny network's estimator settings.
inline SamplerOptions tinyOptions(int samples) {
  SamplerOptions so;
  so.num_samples = samples;
  so.num_workers = 1;
  return so;
}

/// T = 2 on one worker with the SGBM fusion on: a tiny guided network's estimator settings.
inline SamplerOptions tinyFusedOptions() {
  SamplerOptions so = tinyOptions(2);
  so.sgbm_fusion.enabled = true;
  return so;
}

/// A random-texture colour pair of `size` whose right view is the left one (disparity 0).
inline std::pair<cv::Mat, cv::Mat> identicalRandomPair(cv::Size size) {
  cv::Mat left(size, CV_8UC3);
  cv::randu(left, 0, 255);
  return {left, left.clone()};
}

/// Writes `net` to `path` as a checkpoint whose metadata holds only the keys of the first format
/// (version 1, name "old", options) plus `extra`: a file written before later keys existed, or
/// one edited by hand.
inline void saveCheckpointWithMeta(const std::string& path, GcNet& net,
                                   const nlohmann::json& extra) {
  nlohmann::json j;
  j["format_version"] = 1;
  j["name"] = "old";
  j["random_weights"] = false;
  j["training"] = "";
  j["steps"] = 1;
  j["options"] = nlohmann::json::parse(net->options().toJson());
  j.update(extra);
  torch::serialize::OutputArchive ar;
  net->save(ar);
  ar.write("bayes_stereo_meta", c10::IValue(j.dump()));
  ar.save_to(path);
}

/// Expects `f` to throw InputError whose message contains `needle`.
template <typename F>
void expectInputError(F f, const std::string& needle) {
  try {
    f();
    ADD_FAILURE() << "no InputError (expected one naming '" << needle << "')";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find(needle), std::string::npos) << e.what();
  }
}

/// Runs the built tool `tool` (BAYES_STEREO_TOOL_DIR/tool) with `args`, output discarded; its
/// exit status, or -1 when it did not exit normally (killed by a signal).
inline int runTool(const std::string& tool, const std::string& args) {
  const std::string cmd =
      std::string(BAYES_STEREO_TOOL_DIR) + "/" + tool + " " + args + " >/dev/null 2>&1";
  const int rc = std::system(cmd.c_str());
  return WIFEXITED(rc) ? WEXITSTATUS(rc) : -1;
}

/// Trains a tiny probabilistic model for one step (64x32 crops) into `dir`; returns the path of
/// its checkpoint.pt.
inline std::string trainTinyCheckpoint(const std::string& dir) {
  TrainRunOptions t;
  t.model = ModelOptions::tiny(Variant::kProbabilistic);
  t.train.crop_width = 64;
  t.train.crop_height = 32;
  t.out_dir = dir;
  t.steps = 1;
  t.val_every = 0;
  t.progress_bar = false;
  EXPECT_EQ(runTraining(t), 1);
  return dir + "/checkpoint.pt";
}

/// Adaptation of `init` into `out` on one 96x48 random-texture pair whose right view is the left
/// shifted by 4 px ("toy/a", described as "toy pair"), 64x32 crops, no progress bar.
inline AdaptRunOptions toyAdaptation(const std::string& init, const std::string& out) {
  AdaptRunOptions o;
  o.init = init;
  o.out_dir = out;
  cv::Mat l(48, 96, CV_8UC3), r;
  cv::RNG rng(2);
  rng.fill(l, cv::RNG::UNIFORM, 0, 255);
  const cv::Mat shift = (cv::Mat_<double>(2, 3) << 1, 0, -4, 0, 1, 0);
  cv::warpAffine(l, r, shift, l.size());
  o.pairs.push_back({"toy/a", l, r});
  o.data_description = "toy pair";
  o.train.crop_width = 64;
  o.train.crop_height = 32;
  o.progress_bar = false;
  return o;
}

/// Whether two maps have one type, one size and the same bytes (a NaN equals itself).
inline bool sameBytes(const cv::Mat& a, const cv::Mat& b) {
  return a.type() == b.type() && a.size() == b.size() &&
         std::equal(a.datastart, a.dataend, b.datastart);
}

/// A 128x64 random-texture left view (smoothed a little, as a camera would) and its right view,
/// the left shifted by `shift` px: disparity `shift` everywhere.
inline std::pair<cv::Mat, cv::Mat> shiftedPair(int seed, int shift = 4) {
  cv::Mat l(64, 128, CV_8UC3), r;
  cv::RNG rng(seed);
  rng.fill(l, cv::RNG::UNIFORM, 0, 255);
  cv::GaussianBlur(l, l, cv::Size(3, 3), 0.7);
  const cv::Mat m = (cv::Mat_<double>(2, 3) << 1, 0, -shift, 0, 1, 0);
  cv::warpAffine(l, r, m, l.size(), cv::INTER_LINEAR, cv::BORDER_REFLECT);
  return {l, r};
}

/// A fresh folder per test (named after `prefix`, the test and the process), removed after it.
class TempDirTest : public ::testing::Test {
 protected:
  explicit TempDirTest(std::string prefix) : prefix_(std::move(prefix)) {}
  void SetUp() override {
    const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
    dir_ = std::filesystem::temp_directory_path() /
           (prefix_ + "_" + info->name() + "_" + std::to_string(getpid()));
    std::filesystem::remove_all(dir_);
    std::filesystem::create_directories(dir_);
  }
  void TearDown() override { std::filesystem::remove_all(dir_); }
  /// A path inside the folder.
  std::string p(const std::string& name) const { return (dir_ / name).string(); }
  std::filesystem::path dir_;

 private:
  std::string prefix_;
};

/// TempDirTest plus `set/`: two synthetic test-split pairs of 80x48 px (disparity <= 12 px, plain
/// textures) in the layout `evaluate --dataset synthetic` reads.
class SyntheticSetTest : public TempDirTest {
 protected:
  using TempDirTest::TempDirTest;
  void SetUp() override {
    TempDirTest::SetUp();
    std::filesystem::create_directories(dir_ / "set");
    SyntheticOptions o;
    o.width = 80;
    o.height = 48;
    o.max_disparity = 12.0f;
    o.natural_textures = false;
    const SyntheticGenerator gen(o);
    for (int i = 0; i < 2; ++i) {
      char name[16];
      std::snprintf(name, sizeof(name), "%06d", i);
      writeSyntheticSample((dir_ / "set" / name).string(),
                           gen.generate(splitSeed(Split::kTest, i)));
    }
  }
};

}  // namespace bayes_stereo::core::test
