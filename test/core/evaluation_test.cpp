// The evaluation pass (lab/evaluation) on hand-made maps and on tiny synthetic pairs in memory.
#include "bayes_stereo/lab/evaluation.hpp"

#include <gtest/gtest.h>

#include <filesystem>

#include "bayes_stereo/lab/synthetic_generator.hpp"
#include "bayes_stereo/runtime/error.hpp"
#include "test_support.hpp"

namespace bayes_stereo::core {
namespace {

namespace fs = std::filesystem;

// Synthetic test-split pairs of 80x48 px (disparity <= 12 px, plain textures), rendered in memory;
// GT everywhere, the non-occluded mask from the generator's occlusion map.
class MemoryDataset : public Dataset {
 public:
  explicit MemoryDataset(size_t n) {
    SyntheticOptions o;
    o.width = 80;
    o.height = 48;
    o.max_disparity = 12.0f;
    o.natural_textures = false;
    const SyntheticGenerator gen(o);
    for (size_t i = 0; i < n; ++i) {
      const StereoSample st = gen.generate(splitSeed(Split::kTest, i));
      DatasetSample s;
      s.name = "pair" + std::to_string(i);
      s.left = st.left, s.right = st.right, s.disparity = st.disparity;
      s.valid = cv::Mat(st.disparity.size(), CV_8UC1, cv::Scalar(255));
      s.nonoccluded = st.occlusion == 0;
      samples_.push_back(s);
    }
  }
  std::string kind() const override { return "synthetic"; }
  size_t size() const override { return samples_.size(); }
  DatasetSample load(size_t i) const override { return samples_.at(i); }
  std::string name(size_t i) const override { return samples_.at(i).name; }

 private:
  std::vector<DatasetSample> samples_;
};

EvaluationOptions tinyOptions(std::vector<std::string> specs) {
  EvaluationOptions o;
  o.kind = "synthetic";
  o.specs = std::move(specs);
  o.so.num_samples = 2;
  o.so.num_workers = 1;
  o.so.threads_per_worker = 1;
  o.so.input_scale = 1.0;
  o.steps = 10;
  return o;
}

// A 2x3 pair: GT 0 (none), 5, 20 / 3, 15, 8 px; (1, 2) has no GT, (1, 0) is occluded.
DatasetSample handMadePair(bool with_occlusion_mask) {
  DatasetSample s;
  s.disparity = (cv::Mat_<float>(2, 3) << 0, 5, 20, 3, 15, 8);
  s.valid = (cv::Mat_<std::uint8_t>(2, 3) << 255, 255, 255, 255, 255, 0);
  if (with_occlusion_mask)
    s.nonoccluded = (cv::Mat_<std::uint8_t>(2, 3) << 255, 255, 255, 0, 255, 0);
  return s;
}

TEST(EvaluationMask, KeepsGtPixelsNonOccludedAndInsideTheRange) {
  const cv::Mat m = evaluationMask(handMadePair(true), 16.0);
  const cv::Mat expected = (cv::Mat_<std::uint8_t>(2, 3) << 0, 255, 0, 0, 255, 0);
  EXPECT_EQ(cv::countNonZero(m != expected), 0) << m;
  // Without an occlusion mask the occluded pixel counts; a larger range keeps GT 20.
  const cv::Mat all = evaluationMask(handMadePair(false), 25.0);
  EXPECT_EQ(cv::countNonZero(all), 4);
}

TEST(EvaluationMask, CountedMaskCountsGtPixelsRangePixelsAndMaskedPairs) {
  PassTotals p;
  const cv::Mat a = countedMask(handMadePair(true), 16.0, p);
  EXPECT_EQ(cv::countNonZero(a != evaluationMask(handMadePair(true), 16.0)), 0);
  countedMask(handMadePair(false), 16.0, p);
  EXPECT_EQ(p.masked_pairs, 1);
  EXPECT_EQ(p.gt_pixels, 4 + 5);     // GT and not occluded: 4; GT: 5 (GT 0 counts as valid)
  EXPECT_EQ(p.range_pixels, 2 + 3);  // and in (0, 16) px
}

TEST(ModelLabel, RandomSpecsCheckpointStemsAndFolderNames) {
  EXPECT_EQ(modelLabel("random:probabilistic:tiny"), "random_probabilistic_tiny");
  EXPECT_EQ(modelLabel("/models/fast model.pt"), "fast_model");
  EXPECT_EQ(modelLabel("/runs/run7/checkpoint.pt"), "run7");
  EXPECT_EQ(fileSafe("a/b c.d-e_f"), "a_b_c.d-e_f");
  EXPECT_DOUBLE_EQ(defaultInputScale("middlebury2001"), 1.0);
  EXPECT_DOUBLE_EQ(defaultInputScale("kitti2015"), 0.5);
}

TEST(FidelityRow, PearsonOfHandComputedSums) {
  auto row = [](std::vector<std::pair<double, double>> xy) {
    FidelityRow f;
    for (const auto& [a, b] : xy)
      f.n += 1, f.sx += a, f.sy += b, f.sxx += a * a, f.syy += b * b, f.sxy += a * b;
    return f.pearson();
  };
  EXPECT_NEAR(row({{1, 2}, {2, 4}, {3, 6}}), 1.0, 1e-12);
  EXPECT_NEAR(row({{1, 3}, {2, 2}, {3, 1}}), -1.0, 1e-12);
  // x = 1, 2, 3, 4 against y = 1, 3, 2, 4: sum of co-deviations 4, of squares 5 each -> 0.8.
  EXPECT_NEAR(row({{1, 1}, {2, 3}, {3, 2}, {4, 4}}), 0.8, 1e-12);
  EXPECT_EQ(row({{1, 1}, {1, 2}}), 0.0);  // no variance in x
}

TEST(EvaluationOptions, ValidateNamesTheBadField) {
  EXPECT_NO_THROW(tinyOptions({"random:gcnet:tiny"}).validate());
  auto throws_naming = [](EvaluationOptions o, const std::string& field) {
    try {
      o.validate();
      ADD_FAILURE() << "no ConfigError for " << field;
    } catch (const ConfigError& e) {
      EXPECT_NE(std::string(e.what()).find(field), std::string::npos) << e.what();
    }
  };
  throws_naming(tinyOptions({}), "specs");
  EvaluationOptions o = tinyOptions({"random:gcnet:tiny"});
  o.steps = 0;
  throws_naming(o, "steps");
  o = tinyOptions({"random:gcnet:tiny"});
  o.conv_repeats = 1;
  throws_naming(o, "conv_repeats");
  o = tinyOptions({"random:gcnet:tiny"});
  o.fid_t = {16, 8};
  throws_naming(o, "fid_t");
  o = tinyOptions({"random:gcnet:tiny"});
  o.shifts = {DomainShift::kNone};
  throws_naming(o, "shifts");
}

TEST(LoadModels, UniqueLabelsRangeFidelityRowsAndSgbm) {
  EvaluationOptions o =
      tinyOptions({"random:probabilistic:tiny", "random:probabilistic:tiny", "random:gcnet:tiny"});
  o.fidelity = true;
  o.fid_t = {2, 3};
  o.shifts = {DomainShift::kGrey, DomainShift::kInvert};
  const std::vector<ModelRun> runs = loadModels(o);
  ASSERT_EQ(runs.size(), 3u);
  EXPECT_EQ(runs[0].label, "random_probabilistic_tiny");
  EXPECT_EQ(runs[1].label, "random_probabilistic_tiny_1");
  EXPECT_EQ(runs[2].label, "random_gcnet_tiny");
  ASSERT_EQ(runs[0].fidelity.size(), 3u);
  EXPECT_EQ(runs[0].fidelity[0].name, "propagation");
  EXPECT_EQ(runs[0].fidelity[2].name, "MC T=3");
  EXPECT_TRUE(runs[2].fidelity.empty());  // deterministic: no fidelity rows
  EXPECT_EQ(runs[2].shift_acc.size(), 2u);
  EXPECT_EQ(minRange(runs), 16);  // the tiny preset's range
  EXPECT_EQ(evaluationSgbm(16, 1.0).num_disparities, 16);
  EXPECT_EQ(evaluationSgbm(17, 0.5).num_disparities, 32);
  EXPECT_DOUBLE_EQ(evaluationSgbm(17, 0.5).scale, 0.5);
}

class EvaluationPass : public test::TempDirTest {
 protected:
  EvaluationPass() : TempDirTest("bayes_evaluation") {}
};

TEST_F(EvaluationPass, PoolsEveryPairOfTheLimitForSgbmAndEachModel) {
  const MemoryDataset data(3);
  EvaluationOptions o = tinyOptions({"random:probabilistic:tiny", "random:gcnet:tiny"});
  o.limit = 2;
  o.panels = 1;
  o.fidelity = true;
  o.fid_t = {2, 3};
  o.shifts = {DomainShift::kGrey};
  std::vector<ModelRun> runs = loadModels(o);
  const SgbmOptions sgbm = evaluationSgbm(minRange(runs), 1.0);
  const PassTotals p = evaluatePairs(data, o, 16.0, sgbm, runs, dir_);

  EXPECT_EQ(p.n, 2u);
  EXPECT_EQ(p.masked_pairs, 2);
  PassTotals expected;
  for (size_t i = 0; i < 2; ++i) countedMask(data.load(i), 16.0, expected);
  EXPECT_EQ(p.gt_pixels, expected.gt_pixels);
  EXPECT_EQ(p.range_pixels, expected.range_pixels);
  EXPECT_GT(p.range_pixels, 0);
  EXPECT_EQ(p.sgbm_dense.stats().pixels, p.range_pixels);
  EXPECT_DOUBLE_EQ(p.sgbm_dense.stats().density(), 1.0);
  EXPECT_LT(p.sgbm_valid.stats().density(), 1.0);  // no disparity in the leftmost columns
  EXPECT_GT(p.padded_valid.stats().density(), p.sgbm_valid.stats().density());
  EXPECT_EQ(p.sgbm_grid.count(), 2);
  for (const auto& r : runs) {
    EXPECT_EQ(r.pairs, 2) << r.label;
    EXPECT_EQ(r.acc.stats().pixels, p.range_pixels) << r.label;  // the network is dense
    EXPECT_EQ(r.grid_d.count(), 2) << r.label;
    EXPECT_DOUBLE_EQ(r.scale_sum, 2.0) << r.label;
    // The grey shift sees every pair (GT unchanged, so the same pixels).
    EXPECT_EQ(r.shift_acc[0].stats().pixels, p.range_pixels) << r.label;
  }
  EXPECT_EQ(runs[0].grid_e.count(), 2);
  EXPECT_EQ(runs[1].grid_e.count(), 0);  // deterministic: no epistemic map to measure
  EXPECT_EQ(runs[0].samples_run, 2);
  // The last fidelity row is the reference: its epistemic sigma correlates with itself.
  ASSERT_EQ(runs[0].fidelity.size(), 3u);
  EXPECT_NEAR(runs[0].fidelity.back().pearson(), 1.0, 1e-9);
  EXPECT_EQ(runs[0].fidelity[1].acc.stats().pixels, p.range_pixels);
  // --panels 1: one panel per model, of the first pair.
  ASSERT_EQ(p.panel_files.size(), 2u);
  EXPECT_EQ(p.panel_files[0], "panel_random_probabilistic_tiny_pair0.png");
  EXPECT_TRUE(fs::is_regular_file(dir_ / p.panel_files[1]));
  EXPECT_EQ(p.conv_sample.name, "pair0");
}

TEST_F(EvaluationPass, ModelErrorsAreThoseOfItsEstimatorOnTheMaskedPixels) {
  const MemoryDataset data(1);
  EvaluationOptions o = tinyOptions({"random:probabilistic:tiny"});
  o.panels = 0;
  std::vector<ModelRun> runs = loadModels(o);
  const PassTotals p = evaluatePairs(data, o, 16.0, evaluationSgbm(16, 1.0), runs, dir_);
  EXPECT_TRUE(p.panel_files.empty());

  // The same estimate made by hand (same model and options, hence the same seed), pooled likewise.
  const DatasetSample s = data.load(0);
  StereoEstimator est(runs[0].model, o.so);
  const StereoEstimate e = est.estimate(s.left, s.right);
  ErrorAccumulator acc;
  acc.add(e.disparity, s.disparity, evaluationMask(s, 16.0), cv::Mat(), e.aleatoric_variance,
          e.epistemic_variance);
  const ErrorStats want = acc.stats(), got = runs[0].acc.stats();
  EXPECT_EQ(got.pixels, want.pixels);
  EXPECT_DOUBLE_EQ(got.bad1, want.bad1);
  EXPECT_DOUBLE_EQ(got.bad3, want.bad3);
  EXPECT_DOUBLE_EQ(got.mae, want.mae);
  EXPECT_DOUBLE_EQ(got.mean_sigma_epistemic, want.mean_sigma_epistemic);
}

TEST_F(EvaluationPass, NoPixelInRangeIsAnInputErrorNamingTheRange) {
  EvaluationOptions o = tinyOptions({"random:gcnet:tiny"});
  o.root = "/data/x";
  PassTotals p;
  p.n = 2;
  p.gt_pixels = 10;
  test::expectInputError([&] { checkEvaluatedPixels(o, p, 4.0); }, "none finite and in (0, 4.0)");
  p.range_pixels = 1;
  EXPECT_NO_THROW(checkEvaluatedPixels(o, p, 4.0));
  p = PassTotals();  // no pair: nothing to complain about
  EXPECT_NO_THROW(checkEvaluatedPixels(o, p, 4.0));
}

TEST(Convergence, DeterministicModelsHaveNoCurveAndRepeatsOfThemDoNotVary) {
  const MemoryDataset data(1);
  EvaluationOptions o = tinyOptions({"random:probabilistic:tiny", "random:gcnet:tiny"});
  o.conv_t = {1, 2};
  o.conv_repeats = 2;
  const std::vector<ModelRun> runs = loadModels(o);
  PassTotals p;
  p.conv_sample = data.load(0);
  p.conv_mask = evaluationMask(p.conv_sample, 16.0);
  const std::vector<ConvergenceCurve> curves = evaluateConvergence(runs, o, p);
  ASSERT_EQ(curves.size(), 1u);
  EXPECT_EQ(curves[0].label, "random_probabilistic_tiny");
  ASSERT_EQ(curves[0].points.size(), 2u);
  EXPECT_EQ(curves[0].points[1].samples, 2);
  EXPECT_GT(curves[0].points[0].std_disparity_px, 0.0);  // different seeds, different draws
  const auto [sd, ss] = repeatStd(runs[1].model, o.so, 2, 2, p.conv_sample, p.conv_mask);
  EXPECT_DOUBLE_EQ(sd, 0.0);
  EXPECT_DOUBLE_EQ(ss, 0.0);
}

}  // namespace
}  // namespace bayes_stereo::core
