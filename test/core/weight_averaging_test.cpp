// Stochastic weight averaging of checkpoints: values, metadata and refusals.
#include "bayes_stereo/lab/weight_averaging.hpp"

#include <gtest/gtest.h>

#include <filesystem>

#include "bayes_stereo/runtime/error.hpp"

namespace bayes_stereo::core {
namespace {

namespace fs = std::filesystem;

class WeightAveraging : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() /
           ("bayes_swa_" + std::to_string(getpid()) + "_" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }

  /// A tiny probabilistic network with seed-dependent weights and BN statistics, saved.
  std::string save(int seed, long long steps, const ModelOptions& o) {
    torch::manual_seed(seed);
    GcNet net(o);
    net->train();
    SampleContext ctx;
    {
      torch::NoGradGuard ng;
      net->forward(torch::randn({1, 3, 32, 64}), torch::randn({1, 3, 32, 64}), ctx);
    }
    {
      // The posterior rho starts constant: make every parameter differ between the seeds.
      torch::NoGradGuard ng;
      for (auto& p : net->parameters()) p.add_(torch::randn_like(p) * 0.01);
    }
    net->eval();
    CheckpointMeta meta;
    meta.name = "s" + std::to_string(seed);
    meta.steps = steps;
    meta.training = "seed " + std::to_string(seed);
    meta.sigma_scale = 1.5;
    const std::string p = (dir_ / ("s" + std::to_string(seed) + ".pt")).string();
    saveCheckpoint(p, net, meta);
    return p;
  }
  fs::path dir_;
};

TEST_F(WeightAveraging, EveryFloatTensorIsTheMeanOfTheInputs) {
  const ModelOptions o = ModelOptions::tiny(Variant::kProbabilistic);
  const std::vector<std::string> paths = {save(1, 100, o), save(2, 300, o), save(3, 200, o)};
  LoadedNetwork avg = averageCheckpoints(paths);
  std::vector<LoadedNetwork> in;
  for (const auto& p : paths) in.push_back(loadCheckpoint(p));
  int checked = 0;
  auto compare = [&](const std::string& name, const torch::Tensor& got,
                     const std::vector<torch::Tensor>& parts) {
    if (!got.is_floating_point()) return;
    const torch::Tensor want = (parts[0].to(torch::kFloat64) + parts[1].to(torch::kFloat64) +
                                parts[2].to(torch::kFloat64)) /
                               3.0;
    EXPECT_TRUE(torch::allclose(got.to(torch::kFloat64), want, 1e-6, 1e-7)) << name;
    // The inputs differ, so the mean differs from each of them (the test can fail).
    if (parts[0].numel() > 4) {
      EXPECT_FALSE(torch::equal(got, parts[0])) << name;
    }
    ++checked;
  };
  for (const auto& p : avg.net->named_parameters(true)) {
    std::vector<torch::Tensor> parts;
    for (auto& n : in) parts.push_back(n.net->named_parameters(true)[p.key()]);
    compare(p.key(), p.value(), parts);
  }
  for (const auto& b : avg.net->named_buffers(true)) {
    std::vector<torch::Tensor> parts;
    for (auto& n : in) parts.push_back(n.net->named_buffers(true)[b.key()]);
    compare(b.key(), b.value(), parts);
  }
  EXPECT_GT(checked, 20);
  EXPECT_EQ(avg.meta.steps, 300);
  EXPECT_DOUBLE_EQ(avg.meta.sigma_scale, 1.0);
  EXPECT_NE(avg.meta.training.find("averaged (SWA) over 3 checkpoints"), std::string::npos);
  EXPECT_NE(avg.meta.training.find("s1.pt, s2.pt, s3.pt"), std::string::npos);
}

TEST_F(WeightAveraging, AveragingCopiesOfOneCheckpointGivesItBack) {
  const ModelOptions o = ModelOptions::tiny(Variant::kProbabilistic);
  const std::string p = save(4, 10, o);
  LoadedNetwork avg = averageCheckpoints({p, p});
  LoadedNetwork one = loadCheckpoint(p);
  for (const auto& t : avg.net->named_parameters(true))
    EXPECT_TRUE(torch::allclose(t.value(), one.net->named_parameters(true)[t.key()], 0, 1e-7))
        << t.key();
}

TEST_F(WeightAveraging, RefusesAnEmptyListAndMismatchedArchitectures) {
  EXPECT_THROW(averageCheckpoints({}), ConfigError);
  const std::string a = save(5, 1, ModelOptions::tiny(Variant::kProbabilistic));
  const std::string b = save(6, 1, ModelOptions::tiny(Variant::kGcNet));
  try {
    averageCheckpoints({a, b});
    FAIL() << "mismatched architectures were averaged";
  } catch (const ModelLoadError& e) {
    EXPECT_NE(std::string(e.what()).find("s6.pt"), std::string::npos) << e.what();
  }
  EXPECT_THROW(averageCheckpoints({a, (dir_ / "missing.pt").string()}), ModelLoadError);
}

}  // namespace
}  // namespace bayes_stereo::core
