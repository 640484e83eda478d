// Self-supervised adaptation: warping, photometric loss, EuRoC rectification, a run.
#include "bayes_stereo/lab/adaptation.hpp"

#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <opencv2/imgproc.hpp>
#include <set>
#include <sstream>
#include <string>
#include <vector>

#include "bayes_stereo/lab/synthetic_generator.hpp"
#include "bayes_stereo/lab/training_session.hpp"
#include "bayes_stereo/runtime/checkpoint.hpp"
#include "bayes_stereo/runtime/error.hpp"
#include "test_support.hpp"

namespace bayes_stereo::core {
namespace {

namespace fs = std::filesystem;

TEST(Adaptation, WarpWithTheTrueDisparityReconstructsTheLeftView) {
  // right(x) = left(x + 3): warping right by d = 3 gives left back where x - 3 is inside. The
  // image comes from a fixed seed, not from wherever the tests before left LibTorch's generator.
  torch::manual_seed(11);
  auto left = torch::rand({1, 3, 16, 32});
  auto right = torch::zeros_like(left);
  using torch::indexing::Slice;
  right.index_put_({Slice(), Slice(), Slice(), Slice(0, 29)},
                   left.index({Slice(), Slice(), Slice(), Slice(3, 32)}));
  auto [warped, mask] = warpRightToLeft(right, torch::full({1, 16, 32}, 3.0));
  EXPECT_EQ(mask.sum().item<double>(), 16.0 * 29);  // x = 0..2 look outside the right image
  EXPECT_TRUE(torch::allclose(warped.index({Slice(), Slice(), Slice(), Slice(3, 32)}),
                              left.index({Slice(), Slice(), Slice(), Slice(3, 32)}), 1e-5, 1e-5));
  // Only the SSIM windows that straddle the invalid columns x = 0..2 cost anything.
  const double at_true = photometricLoss(left, right, torch::full({1, 16, 32}, 3.0)).item<double>();
  EXPECT_LT(at_true, 0.01);
  RecordProperty("photometric_at_true_disparity", std::to_string(at_true));
  // A wrong disparity costs much more: the loss is minimal at the true one.
  for (double d : {2.0, 4.0, 5.0})
    EXPECT_GT(photometricLoss(left, right, torch::full({1, 16, 32}, d)).item<double>(),
              10 * at_true)
        << d;
  // Hand-computed SSIM of an image with itself is 1.
  EXPECT_NEAR(ssim3x3(left, left).mean().item<double>(), 1.0, 1e-5);
}

TEST(Adaptation, EurocRigRectifiesToTheCalibratedBaseline) {
  const auto mav0 = test::sharedData() + "/euroc_micro/mav0";
  ASSERT_TRUE(fs::exists(mav0)) << "EuRoC excerpt missing under " << mav0;
  const auto rig = eurocRectification(mav0);
  EXPECT_EQ(rig.size, cv::Size(752, 480));
  EXPECT_NEAR(rig.baseline_m, 0.110, 0.002);  // |t| of T_c1_c0 in the calibration
  EXPECT_GT(rig.focal_px, 300.0);
  EXPECT_LT(rig.focal_px, 500.0);
  const auto pairs = readEuroc(mav0, rig, 40);
  ASSERT_EQ(pairs.size(), 3u);  // frames 0, 40, 80 of 95
  EXPECT_EQ(pairs[0].left.type(), CV_8UC3);
  EXPECT_THROW(eurocRectification(test::sharedData() + "/nonexistent"), InputError);
}

TEST(Adaptation, AdaptsATinyModelAndRecordsTheData) {
  const auto root = fs::temp_directory_path() / ("bayes_adapt_" + std::to_string(getpid()));
  fs::create_directories(root);
  auto o = test::toyAdaptation(test::trainTinyCheckpoint((root / "base").string()),
                               (root / "adapted").string());
  o.train.learning_rate = 1e-4;
  o.steps = 3;
  o.synthetic_every = 3;
  EXPECT_EQ(runAdaptation(o), 4);
  const auto a = loadCheckpoint(o.out_dir + "/checkpoint.pt");
  EXPECT_NE(a.meta.training.find("adapted on (no ground truth): toy pair"), std::string::npos);
  // Resume to 5 adaptation steps continues from step 4.
  o.resume = true;
  o.steps = 5;
  EXPECT_EQ(runAdaptation(o), 6);
  // A cosine decay whose start counts from the adaptation's first step (init step 1), not
  // from step 0 of the checkpoint: each logged lr is the schedule's at the step before it.
  // Decay from 1 + 2 = 3 to 8: lr(6) = 1e-6 + 0.5 (1e-4 - 1e-6)(1 + cos(pi 3/5)) ~ 3.5e-5.
  o.steps = 7;
  o.train.lr_final = 1e-6;
  o.train.decay_start = 2;
  EXPECT_EQ(runAdaptation(o), 8);
  TrainOptions expect = o.train;
  expect.warmup_from = 1;
  expect.decay_start = 1 + 2;
  std::ifstream log(o.out_dir + "/adapt_log.csv");
  std::string line;
  int checked = 0;
  std::getline(log, line);  // header
  while (std::getline(log, line)) {
    std::vector<std::string> f;
    std::stringstream ss(line);
    for (std::string c; std::getline(ss, c, ',');) f.push_back(c);
    ASSERT_EQ(f.size(), 9u) << line;
    const long long step = std::stoll(f[0]);
    if (step < 7) continue;  // the earlier runs' lines, logged without the decay
    const double want = expect.learningRateAt(step - 1, 8);
    EXPECT_NEAR(std::stod(f[7]), want, 1e-5 * want) << line;          // the log keeps 6 digits
    EXPECT_LT(std::stod(f[7]), 0.5 * o.train.learning_rate) << line;  // well into the decay
    ++checked;
  }
  EXPECT_EQ(checked, 2);    // the resumed run's steps 7 and 8
  o.train.decay_start = 7;  // not before the run's end
  EXPECT_THROW(runAdaptation(o), ConfigError);
  o.train.decay_start = 2;
  // Bad options are refused before any work.
  o.pairs.clear();
  EXPECT_THROW(runAdaptation(o), ConfigError);
  fs::remove_all(root);
}

/// Column `column` of an adapt_log.csv (4 proxy, 5 kl), one value per logged step.
std::vector<double> loggedColumn(const std::string& dir, int column) {
  std::ifstream log(dir + "/adapt_log.csv");
  std::string line;
  std::vector<double> out;
  std::getline(log, line);  // header
  while (std::getline(log, line)) {
    std::vector<std::string> f;
    std::stringstream ss(line);
    for (std::string c; std::getline(ss, c, ',');) f.push_back(c);
    if (f.size() == 9u) out.push_back(std::stod(f[column]));
  }
  return out;
}

/// Every running statistic of a checkpoint's batch norms, flattened.
torch::Tensor runningStatistics(const std::string& path) {
  std::vector<torch::Tensor> out;
  for (const auto& b : loadCheckpoint(path).net->named_buffers())
    if (b.key().find("running_") != std::string::npos) out.push_back(b.value().flatten());
  return torch::cat(out);
}

/// A fresh folder with a tiny probabilistic checkpoint (`init_`) to adapt.
class TinyAdaptation : public test::TempDirTest {
 protected:
  TinyAdaptation() : TempDirTest("bayes_adapt") {}
  void SetUp() override {
    TempDirTest::SetUp();
    init_ = test::trainTinyCheckpoint(p("base"));
  }
  std::string init_;
};

TEST_F(TinyAdaptation, AnchorsToTheStartingPosteriorAndKeepsBatchNormStatistics) {
  double first_kl[2] = {0.0, 0.0};
  for (const bool anchored : {true, false}) {
    const std::string out = p(anchored ? "anchored" : "prior");
    auto o = test::toyAdaptation(init_, out);
    o.steps = 2;
    o.synthetic_every = 0;
    o.anchor_to_start = anchored;
    o.train.freeze_batch_norm = anchored;
    EXPECT_EQ(runAdaptation(o), 3);
    const auto kl = loggedColumn(out, 5);
    ASSERT_EQ(kl.size(), 2u);
    first_kl[anchored ? 0 : 1] = kl[0];
    const double moved = (runningStatistics(out + "/checkpoint.pt") - runningStatistics(init_))
                             .abs()
                             .max()
                             .item<double>();
    if (anchored) {
      EXPECT_EQ(moved, 0.0);  // the batch norms kept the starting statistics
      // A resume keeps the starting checkpoint as the anchor (not the resumed one, whose KL
      // would start again at 0): 2 steps and a resume to 3 log what 3 steps in one run log.
      o.resume = true;
      o.steps = 3;
      EXPECT_EQ(runAdaptation(o), 4);
      auto straight = test::toyAdaptation(init_, p("straight"));
      straight.steps = 3;
      straight.synthetic_every = 0;
      straight.anchor_to_start = true;
      straight.train.freeze_batch_norm = true;
      EXPECT_EQ(runAdaptation(straight), 4);
      const auto resumed = loggedColumn(out, 5), whole = loggedColumn(straight.out_dir, 5);
      ASSERT_EQ(resumed.size(), 3u);
      ASSERT_EQ(whole.size(), 3u);
      EXPECT_GT(resumed[2], 0.0);
      EXPECT_EQ(resumed[2], whole[2]);
    } else {
      EXPECT_GT(moved, 0.0);
    }
  }
  // The first step runs at the starting weights: KL(q || q_start) = 0 there, KL(q || N(0, s^2))
  // is not.
  EXPECT_EQ(first_kl[0], 0.0);
  EXPECT_GT(first_kl[1], 0.0);
  // A fresh refinement has no starting posterior: refused before any work.
  auto o = test::toyAdaptation(init_, p("refined"));
  o.anchor_to_start = true;
  o.refine_blocks = 1;
  EXPECT_THROW(runAdaptation(o), ConfigError);
}

TEST_F(TinyAdaptation, ProxyAgreementKeepsOnlyTheLabelsNearTheNetwork) {
  // The proxy term (L1 here) over the labels within PX of the network's disparity: with a PX no
  // label meets it is 0; with one every label meets it is the unmasked term, bit for bit.
  double proxy[3] = {0.0, 0.0, 0.0};
  const double agreement[3] = {0.0, 1e-6, 64.0};
  for (int i = 0; i < 3; ++i) {
    const std::string out = p("run" + std::to_string(i));
    auto o = test::toyAdaptation(init_, out);
    o.steps = 1;
    o.synthetic_every = 0;
    o.photometric_weight = 0.0;
    o.proxy_l1 = true;
    o.proxy_agreement = agreement[i];
    EXPECT_EQ(runAdaptation(o), 2);
    const auto logged = loggedColumn(out, 4);
    ASSERT_EQ(logged.size(), 1u);
    proxy[i] = logged[0];
  }
  EXPECT_GT(proxy[0], 0.1);  // the untrained tiny model is px away from the 4 px labels
  EXPECT_EQ(proxy[1], 0.0);
  EXPECT_EQ(proxy[2], proxy[0]);
  auto bad = test::toyAdaptation(init_, p("bad"));
  bad.proxy_agreement = -1.0;
  EXPECT_THROW(runAdaptation(bad), ConfigError);
}

TEST(ProxyL1, RealStepsLeaveTheAleatoricHeadAlone) {
  // Real steps only, proxy term only: with proxy_l1 no gradient reaches the log-variance output
  // channel of the (deterministic) head, so its weights stay exactly as loaded; with Kendall's
  // loss on the proxy they move.
  const auto root = fs::temp_directory_path() / ("bayes_proxyl1_" + std::to_string(getpid()));
  fs::create_directories(root);
  const std::string base = test::trainTinyCheckpoint((root / "base").string());
  auto headLogVar = [](const std::string& ckpt) {
    const auto loaded = loadCheckpoint(ckpt);
    for (const auto& p : loaded.net->named_parameters())
      if (p.key() == "head.weight") return p.value().narrow(1, 1, 1).clone();
    ADD_FAILURE() << "no head.weight in " << ckpt;
    return torch::Tensor();
  };
  const torch::Tensor before = headLogVar(base);
  ASSERT_TRUE(before.defined());
  std::vector<double> change;
  for (bool l1 : {true, false}) {
    auto o = test::toyAdaptation(base, (root / (l1 ? "l1" : "kendall")).string());
    o.train.learning_rate = 1e-3;
    o.steps = 3;
    o.synthetic_every = 0;
    o.photometric_weight = 0.0;
    o.proxy_l1 = l1;
    ASSERT_EQ(runAdaptation(o), 4);
    change.push_back(
        (headLogVar(o.out_dir + "/checkpoint.pt") - before).abs().max().item<double>());
    std::ifstream state(o.out_dir + "/state.json");
    const std::string js((std::istreambuf_iterator<char>(state)), std::istreambuf_iterator<char>());
    EXPECT_NE(js.find(std::string("\"proxy_l1\": ") + (l1 ? "true" : "false")), std::string::npos);
  }
  EXPECT_EQ(change[0], 0.0);   // proxy_l1
  EXPECT_GT(change[1], 1e-6);  // Kendall's loss on the proxy
  fs::remove_all(root);
}

TEST(TrainRecipe, LearningRateScheduleWarmsUpAndDecays) {
  TrainOptions t;
  t.learning_rate = 1e-3;
  t.lr_final = 1e-5;
  t.decay_start = 100;
  t.warmup_steps = 10;
  t.warmup_from = 50;
  EXPECT_DOUBLE_EQ(t.learningRateAt(0, 200), 1e-3);
  EXPECT_DOUBLE_EQ(t.learningRateAt(50, 200), 1e-4);  // 1/10 of the way through the warm-up
  EXPECT_DOUBLE_EQ(t.learningRateAt(59, 200), 1e-3);
  EXPECT_NEAR(t.learningRateAt(150, 200), 1e-5 + 0.5 * (1e-3 - 1e-5),
              1e-12);  // cosine midpoint
  EXPECT_NEAR(t.learningRateAt(200, 200), 1e-5, 1e-12);
  t.lr_final = 0;
  EXPECT_DOUBLE_EQ(t.learningRateAt(199, 200), 1e-3);  // constant
}

TEST(KlScale, PerImageDividesByExamplesOnly) {
  TrainOptions t;
  t.planned_examples = 20000;
  EXPECT_DOUBLE_EQ(t.klDenominator(), 20000.0 * 256 * 128);
  t.kl_scale = TrainOptions::KlScale::kImage;
  EXPECT_DOUBLE_EQ(t.klDenominator(), 20000.0);
  EXPECT_EQ(parseKlScale("image"), TrainOptions::KlScale::kImage);
  EXPECT_THROW(parseKlScale("batch"), ConfigError);
  t.eraser = 1.5;
  EXPECT_THROW(t.validate(), ConfigError);
}

TEST(TrainSceneMix, DefaultsAreTheGeneratorsAndBadValuesAreNamed) {
  const TrainOptions t;
  // The defaults train on the generator's own mix (the shipped models' scenes).
  EXPECT_EQ(static_cast<float>(t.textureless), SyntheticOptions{}.textureless_probability);
  EXPECT_EQ(static_cast<float>(t.camouflage), SyntheticOptions{}.camouflage_probability);
  EXPECT_EQ(t.camouflage, 0.0);
  TrainOptions mix;
  mix.textureless = 0.3;
  mix.camouflage = 0.2;
  mix.crop_width = 320;
  const SyntheticOptions so = trainingSceneOptions(mix, 192);  // what train and adapt render
  EXPECT_EQ(so.textureless_probability, 0.3f);
  EXPECT_EQ(so.camouflage_probability, 0.2f);
  EXPECT_EQ(so.width, 320);
  EXPECT_EQ(so.height, mix.crop_height);
  EXPECT_FLOAT_EQ(so.max_disparity, 0.95f * 192);
  for (const auto& [field, value] :
       {std::pair<const char*, double>{"textureless", 1.5}, {"camouflage", -0.25}}) {
    TrainOptions bad;
    (std::string(field) == "textureless" ? bad.textureless : bad.camouflage) = value;
    try {
      bad.validate();
      ADD_FAILURE() << "no ConfigError for " << field;
    } catch (const ConfigError& e) {
      EXPECT_NE(std::string(e.what()).find(std::string("TrainOptions.") + field), std::string::npos)
          << e.what();
    }
  }
}

TEST(HintCorruption, OneEllipseOfHintsMovesByOneOffsetAndTheRestStays) {
  // Hints of 40 px everywhere except a hint-less stripe: per seed, the moved hints form one
  // ellipse (a convex region per row), all by the same offset of 3-16 px, and nothing else
  // moves.
  cv::Mat base(128, 256, CV_32FC1, cv::Scalar(40.0f));
  base.colRange(100, 110).setTo(0.0f);
  int moved_seeds = 0, negative = 0, positive = 0;
  for (std::uint64_t seed = 1; seed <= 40; ++seed) {
    cv::Mat h = base.clone();
    corruptHints(h, 96.0f, seed);
    cv::Mat again = base.clone();
    corruptHints(again, 96.0f, seed);
    ASSERT_EQ(cv::countNonZero(h != again), 0) << "not a function of the seed";
    std::set<float> offsets;
    int changed = 0;
    for (int y = 0; y < h.rows; ++y) {
      int first = -1, last = -1;
      for (int x = 0; x < h.cols; ++x) {
        const float b = base.at<float>(y, x), v = h.at<float>(y, x);
        if (b == 0.0f) {
          EXPECT_EQ(v, 0.0f) << "a hint appeared at " << x << "," << y;
          continue;
        }
        if (v == b) continue;
        ++changed;
        offsets.insert(v - b);
        if (first < 0) first = x;
        last = x;
      }
      // Convex per row: every hinted pixel between the first and last moved one moved too.
      for (int x = std::max(first, 0); first >= 0 && x <= last; ++x) {
        if (base.at<float>(y, x) != 0.0f) {
          EXPECT_NE(h.at<float>(y, x), 40.0f) << x << "," << y;
        }
      }
    }
    ASSERT_LE(offsets.size(), 1u) << "seed " << seed << ": more than one offset";
    if (changed == 0) continue;
    ++moved_seeds;
    const float off = *offsets.begin();
    EXPECT_GE(std::abs(off), 3.0f);
    EXPECT_LE(std::abs(off), 16.0f);
    (off < 0 ? negative : positive) += 1;
    // At most the largest ellipse: pi (w/3) (h/3).
    EXPECT_LE(changed, 3.1416 * (256 / 3.0) * (128 / 3.0) + 256);
  }
  EXPECT_GE(moved_seeds, 38);  // the ellipse's centre is inside the image
  EXPECT_GT(negative, 5);
  EXPECT_GT(positive, 5);
}

TEST(HintCorruption, MovedHintsOutsideTheRangeAreDroppedAndBadInputIsNamed) {
  for (const float value : {1.0f, 94.0f}) {  // any offset of 3+ px leaves (0, 96) on one side
    int dropped = 0;
    for (std::uint64_t seed = 1; seed <= 40; ++seed) {
      cv::Mat h(64, 64, CV_32FC1, cv::Scalar(value));
      corruptHints(h, 96.0f, seed);
      double lo, hi;
      cv::minMaxLoc(h, &lo, &hi);
      EXPECT_GE(lo, 0.0);
      EXPECT_LT(hi, 96.0);
      dropped += cv::countNonZero(h == 0.0f) > 0;
    }
    EXPECT_GT(dropped, 5) << "hints of " << value << " px never dropped";
  }
  cv::Mat wrong(8, 8, CV_8UC1, cv::Scalar(3));
  EXPECT_THROW(corruptHints(wrong, 96.0f, 1), InputError);
  TrainOptions bad;
  bad.hint_corruption = 1.5;
  try {
    bad.validate();
    ADD_FAILURE() << "no ConfigError for hint_corruption 1.5";
  } catch (const ConfigError& e) {
    EXPECT_NE(std::string(e.what()).find("TrainOptions.hint_corruption"), std::string::npos);
  }
}

TEST(HintCorruption, TrainingBatchesKeepImagesAndGtAndMoveSomeHints) {
  // A hinted model's synthetic steps: with hint_corruption 1 every hinted step has wrong hints
  // in one region, while the images, the GT and the other steps' draws stay the same.
  ModelOptions m = ModelOptions::fromPreset("tiny", Variant::kProbabilistic);
  m.hints = true;
  TrainOptions plain, corrupt;
  plain.hint_dropout = corrupt.hint_dropout = 0.0;
  corrupt.hint_corruption = 1.0;
  const SyntheticGenerator gen(trainingSceneOptions(plain, m.max_disparity));
  int differing = 0;
  for (long long step = 0; step < 6; ++step) {
    const TrainingBatch a = syntheticTrainingBatch(gen, m, plain, step);
    const TrainingBatch b = syntheticTrainingBatch(gen, m, corrupt, step);
    EXPECT_TRUE(torch::equal(a.left, b.left));
    EXPECT_TRUE(torch::equal(a.right, b.right));
    EXPECT_TRUE(torch::equal(a.gt, b.gt));
    ASSERT_TRUE(a.hints.defined() && b.hints.defined());
    differing += !torch::equal(a.hints, b.hints);
    // Where both have a hint and they differ, the difference is one offset of 3-16 px.
    const auto both = (a.hints > 0) & (b.hints > 0) & (a.hints != b.hints);
    if (both.any().item<bool>()) {
      const auto diff = (b.hints - a.hints).masked_select(both);
      EXPECT_NEAR(diff.min().item<float>(), diff.max().item<float>(), 1e-4);
      EXPECT_GE(diff.abs().min().item<float>(), 3.0f - 1e-4);
      EXPECT_LE(diff.abs().max().item<float>(), 16.0f + 1e-4);
    }
  }
  EXPECT_GE(differing, 5);
}

}  // namespace
}  // namespace bayes_stereo::core
