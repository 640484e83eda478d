#include "bayes_stereo/lab/training_session.hpp"

#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>

#include "bayes_stereo/runtime/checkpoint.hpp"
#include "bayes_stereo/runtime/error.hpp"
#include "bayes_stereo/runtime/estimator.hpp"
#include "bayes_stereo/runtime/image_tensor.hpp"

namespace bayes_stereo::core {
namespace {

namespace fs = std::filesystem;

TrainRunOptions tinyRun(const fs::path& dir, long long steps, bool resume) {
  TrainRunOptions o;
  o.model = ModelOptions::tiny(Variant::kProbabilistic);
  o.train.crop_width = 64;
  o.train.crop_height = 32;
  o.train.planned_examples = 100;
  o.train.seed = 3;
  o.out_dir = dir.string();
  o.steps = steps;
  o.resume = resume;
  o.val_every = 2;
  o.val_count = 1;
  o.log_every = 1;
  o.progress_bar = false;
  o.command = "unit test";
  return o;
}

class TrainingSession : public ::testing::Test {
 protected:
  void SetUp() override {
    root_ = fs::temp_directory_path() / ("bayes_train_" + std::to_string(getpid()));
    fs::create_directories(root_);
  }
  void TearDown() override { fs::remove_all(root_); }
  fs::path root_;
};

TEST_F(TrainingSession, ResumeContinuesBitForBit) {
  // 4 steps straight vs 2 steps, stop, resume to 4: same weights, buffers and log.
  ASSERT_EQ(runTraining(tinyRun(root_ / "a", 4, false)), 4);
  ASSERT_EQ(runTraining(tinyRun(root_ / "b", 2, false)), 2);
  ASSERT_EQ(runTraining(tinyRun(root_ / "b", 4, true)), 4);
  auto a = loadCheckpoint((root_ / "a" / "checkpoint.pt").string());
  auto b = loadCheckpoint((root_ / "b" / "checkpoint.pt").string());
  EXPECT_EQ(a.meta.steps, 4);
  EXPECT_EQ(b.meta.steps, 4);
  auto pa = a.net->named_parameters(), pb = b.net->named_parameters();
  ASSERT_EQ(pa.size(), pb.size());
  for (const auto& kv : pa) EXPECT_TRUE(torch::equal(kv.value(), pb[kv.key()])) << kv.key();
  auto ba = a.net->named_buffers(), bb = b.net->named_buffers();
  for (const auto& kv : ba) EXPECT_TRUE(torch::equal(kv.value(), bb[kv.key()])) << kv.key();
  // The training changed the weights at all (a resumed run that did nothing would also "match").
  torch::manual_seed(3);
  GcNet fresh(ModelOptions::tiny(Variant::kProbabilistic));
  auto pf = fresh->named_parameters();
  EXPECT_FALSE(torch::equal(pa["features.out.weight_mu"], pf["features.out.weight_mu"]));
  // Loss columns of the two CSV logs agree row for row (timing columns differ).
  auto rows = [](const fs::path& p) {  // step,loss,data_loss,kl,epe of every row
    std::ifstream in(p);
    std::vector<std::string> r;
    std::string line;
    while (std::getline(in, line)) {
      size_t cut = 0;
      for (int field = 0; field < 5 && cut != std::string::npos; ++field)
        cut = line.find(',', cut + (field > 0));
      r.push_back(line.substr(0, cut));
    }
    return r;
  };
  EXPECT_EQ(rows(root_ / "a" / "train_log.csv"), rows(root_ / "b" / "train_log.csv"));
  EXPECT_EQ(rows(root_ / "a" / "train_log.csv").size(), 5u);  // header + 4 steps
}

TEST_F(TrainingSession, RejectsCropsTheArchitectureCannotTake) {
  auto o = tinyRun(root_ / "c", 1, false);
  o.train.crop_width = 70;
  EXPECT_THROW(runTraining(o), ConfigError);
}

TEST(Trainer, LossesMatchHandValues) {
  // d = {1, 3}, gt = {2, 2}: L1 = 1. Kendall with s = {0, ln 2}:
  // 0.5*1*1 + 0 = 0.5 and 0.5*0.5*1 + 0.5*ln2 = 0.25 + 0.34657 -> mean 0.548287.
  auto d = torch::tensor({1.0f, 3.0f}).view({1, 1, 2});
  auto gt = torch::tensor({2.0f, 2.0f}).view({1, 1, 2});
  auto m = torch::ones_like(gt);
  EXPECT_NEAR(maskedL1(d, gt, m).item<double>(), 1.0, 1e-6);
  auto s = torch::tensor({0.0f, std::log(2.0f)}).view({1, 1, 2});
  EXPECT_NEAR(kendallLoss(d, s, gt, m).item<double>(), 0.548287, 1e-5);
  // The mask removes pixels from the mean.
  auto m1 = torch::tensor({1.0f, 0.0f}).view({1, 1, 2});
  EXPECT_NEAR(kendallLoss(d, s, gt, m1).item<double>(), 0.5, 1e-6);
}

TEST(Trainer, ABatchOfOneKeyedByTheStepIsAStep) {
  // stepBatch() with one example keyed by steps() draws the same noise and loss as step().
  const auto model = ModelOptions::tiny(Variant::kProbabilistic);
  TrainOptions to;
  to.crop_width = 64;
  to.crop_height = 32;
  to.planned_examples = 10;
  const SyntheticGenerator gen(trainingSceneOptions(to, model.max_disparity));
  torch::manual_seed(1);
  Trainer a(GcNet(model), to);
  torch::manual_seed(1);
  Trainer b(GcNet(model), to);
  for (long long k = 0; k < 2; ++k) {
    const TrainingBatch x = syntheticTrainingBatch(gen, model, to, k);
    const auto sa = a.step(x.left, x.right, x.gt, x.mask, x.hints);
    const auto sb = b.stepBatch({x}, {k});
    EXPECT_EQ(sa.loss, sb.loss);
    EXPECT_EQ(sa.kl, sb.kl);
  }
  auto pa = a.net()->named_parameters(), pb = b.net()->named_parameters();
  for (const auto& kv : pa) EXPECT_TRUE(torch::equal(kv.value(), pb[kv.key()])) << kv.key();
}

TEST(Trainer, TheGradientHookSeesTheBatchMeansBeforeTheUpdate) {
  // Two examples: the hook gets the mean of their losses, and zeroing the gradients there
  // leaves the weights as they were (the update comes after the hook).
  const auto model = ModelOptions::tiny(Variant::kGcNet);
  TrainOptions to;
  to.crop_width = 64;
  to.crop_height = 32;
  const SyntheticGenerator gen(trainingSceneOptions(to, model.max_disparity));
  torch::manual_seed(2);
  Trainer t(GcNet(model), to);
  const auto before = t.net()->parameters()[0].detach().clone();
  TrainStepStats seen;
  t.setGradientHook([&](TrainStepStats& st) {
    seen = st;
    for (auto& p : t.trainableParameters()) p.mutable_grad().zero_();
  });
  const TrainingBatch x0 = syntheticTrainingBatch(gen, model, to, 0);
  const TrainingBatch x1 = syntheticTrainingBatch(gen, model, to, 1);
  const auto st = t.stepBatch({x0, x1}, {0, 1});
  EXPECT_GT(seen.loss, 0.0);
  EXPECT_EQ(seen.loss, st.loss);
  // The same forwards by hand (train mode: batch statistics; unchanged weights): 1e-5 relative.
  torch::NoGradGuard ng;
  auto l1 = [&](const TrainingBatch& x) {
    SampleContext ctx;
    return maskedL1(t.net()->forward(x.left, x.right, ctx).disparity, x.gt, x.mask).item<double>();
  };
  t.net()->train();
  const double a = l1(x0), b = l1(x1);
  EXPECT_GT(std::abs(a - b), 1e-3);  // two different examples
  EXPECT_NEAR(seen.loss, 0.5 * (a + b), 1e-5 * seen.loss);
  EXPECT_TRUE(torch::equal(before, t.net()->parameters()[0]));
}

TEST(Trainer, LearnsAFixedPair) {
  // A deterministic tiny GC-Net fitted to one pair for 30 steps lowers its error.
  torch::manual_seed(0);
  TrainOptions to;
  to.crop_width = 64;
  to.crop_height = 32;
  Trainer t(GcNet(ModelOptions::tiny(Variant::kGcNet)), to);
  cv::Mat big(32, 72, CV_8UC3);
  cv::RNG rng(2);
  rng.fill(big, cv::RNG::UNIFORM, 0, 255);
  auto l = imageToTensor(big(cv::Rect(5, 0, 64, 32)), 16);
  auto r = imageToTensor(big(cv::Rect(0, 0, 64, 32)), 16);
  auto gt = torch::full({1, 32, 64}, 5.0f);
  auto mask = torch::ones_like(gt);
  const double first = t.step(l, r, gt, mask).epe;
  double last = first;
  for (int i = 0; i < 30; ++i) last = t.step(l, r, gt, mask).epe;
  EXPECT_LT(last, 0.7 * first) << "first " << first << " last " << last;
  EXPECT_EQ(t.steps(), 31);
}

}  // namespace
}  // namespace bayes_stereo::core
