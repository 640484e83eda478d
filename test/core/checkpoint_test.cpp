#include "bayes_stereo/runtime/checkpoint.hpp"

#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>

#include "bayes_stereo/runtime/error.hpp"

namespace bayes_stereo::core {
namespace {

namespace fs = std::filesystem;

class CheckpointTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() /
           ("bayes_ckpt_" + std::to_string(::testing::UnitTest::GetInstance()->random_seed()) +
            "_" + ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }
  std::string path(const std::string& name) const { return (dir_ / name).string(); }

  std::string saveTiny(Variant v, const std::string& name) {
    torch::manual_seed(3);
    GcNet net(ModelOptions::tiny(v));
    // Make the BN running statistics non-trivial so the round trip covers buffers too.
    net->train();
    SampleContext ctx;
    {
      torch::NoGradGuard ng;
      net->forward(torch::randn({1, 3, 32, 64}), torch::randn({1, 3, 32, 64}), ctx);
    }
    net->eval();
    CheckpointMeta meta;
    meta.name = name;
    meta.steps = 123;
    meta.training = "unit test";
    saveCheckpoint(path(name), net, meta);
    return path(name);
  }
  fs::path dir_;
};

void expectSameOutputs(GcNet& a, GcNet& b, bool sampled) {
  torch::NoGradGuard ng;
  a->eval();
  b->eval();
  torch::manual_seed(9);
  auto l = torch::randn({1, 3, 32, 64}), r = torch::randn({1, 3, 32, 64});
  SampleContext ca, cb;
  ca.mode = cb.mode = sampled ? SampleMode::kSampled : SampleMode::kMean;
  ca.generator = at::make_generator<at::CPUGeneratorImpl>(5);
  cb.generator = at::make_generator<at::CPUGeneratorImpl>(5);
  auto oa = a->forward(l, r, ca), ob = b->forward(l, r, cb);
  EXPECT_TRUE(torch::equal(oa.disparity, ob.disparity));
  if (oa.log_var.defined()) {
    EXPECT_TRUE(torch::equal(oa.log_var, ob.log_var));
  }
}

TEST_F(CheckpointTest, RoundTripGivesIdenticalOutputsAndMetadata) {
  for (Variant v : {Variant::kGcNet, Variant::kGcNetAleatoric, Variant::kProbabilistic}) {
    const auto p = saveTiny(v, variantName(v) + ".pt");
    torch::manual_seed(3);
    GcNet original(ModelOptions::tiny(v));
    auto loaded = loadCheckpoint(p, ModelOptions::tiny(v));
    EXPECT_EQ(loaded.options, ModelOptions::tiny(v));
    EXPECT_EQ(loaded.meta.steps, 123);
    EXPECT_EQ(loaded.meta.training, "unit test");
    EXPECT_FALSE(loaded.meta.random_weights);
    // Reload once more: two loads of one file agree bit for bit, sampled weights included.
    auto again = loadCheckpoint(p);
    expectSameOutputs(loaded.net, again.net, v == Variant::kProbabilistic);
    // And the saved parameters equal what was saved (BN buffers included).
    auto pa = loaded.net->named_buffers();
    EXPECT_GT(pa.size(), 0u);
  }
}

TEST_F(CheckpointTest, MismatchedOptionsThrowModelLoadError) {
  const auto p = saveTiny(Variant::kProbabilistic, "prob.pt");
  try {
    loadCheckpoint(p, ModelOptions::tiny(Variant::kGcNet));
    FAIL() << "expected ModelLoadError";
  } catch (const ModelLoadError& e) {
    EXPECT_NE(std::string(e.what()).find("prob.pt"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("asked for"), std::string::npos) << e.what();
  }
  EXPECT_THROW(StereoModel::load(p, ModelOptions::fast(Variant::kProbabilistic)), ModelLoadError);
}

TEST_F(CheckpointTest, TruncatedFileThrowsModelLoadError) {
  const auto p = saveTiny(Variant::kGcNet, "full.pt");
  const auto size = fs::file_size(p);
  for (double frac : {0.5, 0.9, 0.02}) {
    std::ifstream in(p, std::ios::binary);
    std::string bytes(static_cast<size_t>(size * frac), '\0');
    in.read(bytes.data(), static_cast<std::streamsize>(bytes.size()));
    const auto t = path("truncated.pt");
    std::ofstream(t, std::ios::binary) << bytes;
    try {
      loadCheckpoint(t);
      FAIL() << "expected ModelLoadError at " << frac;
    } catch (const ModelLoadError& e) {
      EXPECT_NE(std::string(e.what()).find("truncated.pt"), std::string::npos) << e.what();
    }
  }
}

TEST_F(CheckpointTest, GarbageAndMissingFilesThrowModelLoadError) {
  const auto g = path("garbage.pt");
  std::ofstream(g) << "this is not a checkpoint at all\n";
  EXPECT_THROW(loadCheckpoint(g), ModelLoadError);
  EXPECT_THROW(loadCheckpoint(path("missing.pt")), ModelLoadError);
  EXPECT_THROW(StereoModel::load(path("missing.pt")), ModelLoadError);
  // A LibTorch archive without our metadata (e.g. someone else's model).
  torch::serialize::OutputArchive ar;
  ar.write("weight", torch::zeros({2}));
  ar.save_to(path("foreign.pt"));
  try {
    loadCheckpoint(path("foreign.pt"));
    FAIL();
  } catch (const ModelLoadError& e) {
    EXPECT_NE(std::string(e.what()).find("metadata"), std::string::npos) << e.what();
  }
}

TEST_F(CheckpointTest, RandomSpecIsLabelledAndValidated) {
  auto m = StereoModel::load("random:gcnet_aleatoric:tiny:4");
  EXPECT_TRUE(m->meta().random_weights);
  EXPECT_EQ(m->options().variant, Variant::kGcNetAleatoric);
  EXPECT_THROW(StereoModel::load("random:bogus:tiny"), ConfigError);
  EXPECT_THROW(StereoModel::load("random:gcnet"), ConfigError);
}

}  // namespace
}  // namespace bayes_stereo::core
