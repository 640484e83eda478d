// The residual refinement: dilated Bayesian convs, identity at the start, a warm start
// that adds it, training it alone, checkpoints and adaptation with it.
#include <gtest/gtest.h>
#include <unistd.h>

#include <filesystem>
#include <opencv2/imgproc.hpp>
#include <string>

#include "bayes_stereo/lab/adaptation.hpp"
#include "bayes_stereo/lab/trainer.hpp"
#include "bayes_stereo/lab/training_session.hpp"
#include "bayes_stereo/lab/warm_start.hpp"
#include "bayes_stereo/runtime/checkpoint.hpp"
#include "bayes_stereo/runtime/error.hpp"
#include "bayes_stereo/runtime/fast_ops.hpp"
#include "bayes_stereo/runtime/gcnet.hpp"
#include "test_support.hpp"

namespace bayes_stereo::core {
namespace {

namespace fs = std::filesystem;
namespace F = torch::nn::functional;

std::pair<torch::Tensor, torch::Tensor> pair32x64() {
  torch::manual_seed(11);
  const auto big = torch::randn({1, 3, 32, 72});
  using torch::indexing::Slice;
  return {big.index({Slice(), Slice(), Slice(), Slice(4, 68)}).contiguous(),
          big.index({Slice(), Slice(), Slice(), Slice(0, 64)}).contiguous()};
}

ModelOptions refinedTiny(int blocks) {
  auto o = ModelOptions::tiny(Variant::kProbabilistic);
  o.refine_blocks = blocks;
  return o;
}

TEST(Refinement, DilatedConvIsTorchsDilatedConvAndKeepsTheSize) {
  torch::manual_seed(3);
  const auto x = torch::randn({1, 2, 12, 17});
  for (int64_t dil : {1, 2, 4, 8}) {
    BayesConv c(2, 2, 3, 3, 1, false, 1e-3, dil);
    EXPECT_EQ(c->dilation(), dil);
    EXPECT_EQ(c->padding(), dil);
    SampleContext ctx;
    const auto y = c->forward(x, ctx);
    const auto want =
        F::conv2d(x, c->weightMean(), F::Conv2dFuncOptions().padding(dil).dilation(dil));
    EXPECT_EQ(y.sizes(), want.sizes());
    EXPECT_EQ(y.size(2), 12);
    EXPECT_TRUE(torch::allclose(y, want, 1e-5, 1e-5)) << "dilation " << dil;
  }
  EXPECT_EQ(RefinementImpl::dilationOf(0), 1);
  EXPECT_EQ(RefinementImpl::dilationOf(3), 8);
  EXPECT_EQ(RefinementImpl::dilationOf(4), 1);
}

TEST(Refinement, WarmStartAddsAnIdentityRefinementThatCanLearn) {
  torch::manual_seed(1);
  GcNet base(ModelOptions::tiny(Variant::kProbabilistic));
  GcNet refined(refinedTiny(2));
  // The base network's tensors are all copied; the refinement's are new.
  EXPECT_EQ(warmStart(refined, base),
            static_cast<int>(base->named_parameters().size() + base->named_buffers().size()));
  base->eval();
  refined->eval();
  const auto [l, r] = pair32x64();
  SampleContext ctx;
  torch::NoGradGuard ng;
  const auto a = base->forward(l, r, ctx), b = refined->forward(l, r, ctx);
  EXPECT_TRUE(torch::equal(a.disparity, b.disparity));
  EXPECT_TRUE(torch::equal(a.log_var, b.log_var));
  // Its Bayesian convs count in the KL and the weight total (first, 2 x 2 block convs, out: 6
  // layers).
  const int64_t f = refined->options().features;
  const int64_t extra = 5 * f * 9 + 4 * f * f * 9 + f * 9;
  EXPECT_EQ(refined->numBayesianWeights(), base->numBayesianWeights() + extra);
  EXPECT_GT((refined->kl() - base->kl()).item<double>(), 0.0);
  // A non-zero last layer changes the disparity; the log scale passes unchanged.
  for (auto& p : refined->named_parameters())
    if (p.key() == "refine.out.weight_mu") p.value().normal_(0.0, 0.1);
  const auto c = refined->forward(l, r, ctx);
  EXPECT_GT((c.disparity - a.disparity).abs().max().item<double>(), 1e-4);
  EXPECT_TRUE(torch::equal(c.log_var, a.log_var));
}

TEST(Refinement, OptionsRoundTripAndOlderJsonHasNone) {
  const auto o = refinedTiny(3);
  const auto back = ModelOptions::fromJson(o.toJson());
  EXPECT_EQ(back.refine_blocks, 3);
  EXPECT_EQ(back, o);
  EXPECT_NE(back, ModelOptions::tiny(Variant::kProbabilistic));
  const auto plain = ModelOptions::tiny(Variant::kProbabilistic).toJson();
  EXPECT_EQ(plain.find("refine"), std::string::npos);  // older readers keep reading it
  EXPECT_EQ(ModelOptions::fromJson(plain).refine_blocks, 0);
  auto bad = o;
  bad.refine_blocks = 9;
  try {
    bad.validate();
    FAIL() << "refine_blocks 9 accepted";
  } catch (const ConfigError& e) {
    EXPECT_NE(std::string(e.what()).find("refine_blocks"), std::string::npos) << e.what();
  }
}

TEST(Refinement, CheckpointRoundTripKeepsTheRefinedOutputs) {
  torch::manual_seed(2);
  GcNet net(refinedTiny(1));
  for (auto& p : net->named_parameters())
    if (p.key() == "refine.out.weight_mu") p.value().detach().normal_(0.0, 0.1);
  net->eval();
  const auto path =
      fs::temp_directory_path() / ("bayes_refine_" + std::to_string(getpid()) + ".pt");
  CheckpointMeta meta;
  meta.name = "refined";
  saveCheckpoint(path.string(), net, meta);
  auto loaded = loadCheckpoint(path.string());
  fs::remove(path);
  EXPECT_EQ(loaded.options.refine_blocks, 1);
  const auto [l, r] = pair32x64();
  SampleContext ctx;
  torch::NoGradGuard ng;
  loaded.net->eval();
  EXPECT_TRUE(
      torch::equal(net->forward(l, r, ctx).disparity, loaded.net->forward(l, r, ctx).disparity));
}

TEST(Refinement, RefineOnlyTrainsTheRefinementAndFreezesTheRest) {
  torch::manual_seed(5);
  GcNet net(refinedTiny(1));
  for (auto& p : net->named_parameters())
    if (p.key() == "refine.out.weight_mu") p.value().detach().normal_(0.0, 0.05);
  std::map<std::string, torch::Tensor> before;
  for (const auto& p : net->named_parameters()) before[p.key()] = p.value().detach().clone();
  for (const auto& b : net->named_buffers()) before[b.key()] = b.value().detach().clone();
  TrainOptions t;
  t.learning_rate = 1e-3;
  t.refine_only = true;
  Trainer trainer(net, t);
  const auto [l, r] = pair32x64();
  const auto gt = torch::full({1, 32, 64}, 4.0f), mask = torch::ones({1, 32, 64});
  trainer.step(l, r, gt, mask);
  trainer.step(l, r, gt, mask);
  int changed = 0, frozen = 0;
  for (const auto& p : net->named_parameters()) {
    const bool same = torch::equal(p.value(), before[p.key()]);
    if (p.key().rfind("refine.", 0) == 0) {
      changed += !same;
    } else {
      EXPECT_TRUE(same) << p.key() << " moved";
      EXPECT_FALSE(p.value().requires_grad()) << p.key();
      ++frozen;
    }
  }
  EXPECT_EQ(changed, 4 * 2);  // mu and rho of first, res0, res1 and out
  EXPECT_GT(frozen, 0);
  for (const auto& b : net->named_buffers())  // BatchNorm statistics stay as they were
    EXPECT_TRUE(torch::equal(b.value(), before[b.key()])) << b.key();
  // A network without a refinement has nothing to train.
  GcNet plain(ModelOptions::tiny(Variant::kProbabilistic));
  EXPECT_THROW(Trainer(plain, t), ConfigError);
}

TEST(Refinement, AdaptAddsATrainedRefinementAndResumes) {
  const auto root = fs::temp_directory_path() / ("bayes_refine_adapt_" + std::to_string(getpid()));
  fs::create_directories(root);
  const auto init = test::trainTinyCheckpoint((root / "base").string());
  const auto base = loadCheckpoint(init);
  auto o = test::toyAdaptation(init, (root / "refined").string());
  o.train.learning_rate = 1e-3;
  o.train.refine_only = true;
  o.refine_blocks = 2;
  o.steps = 3;
  o.synthetic_every = 2;
  EXPECT_EQ(runAdaptation(o), 4);
  const auto a = loadCheckpoint(o.out_dir + "/checkpoint.pt");
  EXPECT_EQ(a.options.refine_blocks, 2);
  EXPECT_NE(a.meta.training.find("refinement of 2 blocks added"), std::string::npos)
      << a.meta.training;
  const auto params = a.net->named_parameters();
  EXPECT_GT(params["refine.out.weight_mu"].abs().max().item<double>(), 0.0);  // it learnt
  // The base network is the init's, unchanged.
  const auto base_params = base.net->named_parameters();
  for (const auto& p : base_params)
    EXPECT_TRUE(torch::equal(p.value(), params[p.key()])) << p.key();
  // Resume continues the refined run (the option is not applied twice).
  o.resume = true;
  o.steps = 4;
  EXPECT_EQ(runAdaptation(o), 5);
  // A refined init with another block count is refused, naming both.
  o.resume = false;
  o.init = o.out_dir + "/checkpoint.pt";
  o.out_dir = (root / "again").string();
  o.refine_blocks = 3;
  try {
    runAdaptation(o);
    FAIL() << "a 2-block refinement was adapted as a 3-block one";
  } catch (const ConfigError& e) {
    EXPECT_NE(std::string(e.what()).find("2 blocks"), std::string::npos) << e.what();
  }
  fs::remove_all(root);
}

}  // namespace
}  // namespace bayes_stereo::core
