// End to end: `calibrate` writes sigma_scale into a checkpoint copy; `evaluate` reports
// calibration (raw and calibrated) and the domain-shift table.
#include <gtest/gtest.h>

#include <algorithm>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>

#include "bayes_stereo/lab/dataset.hpp"
#include "bayes_stereo/lab/synthetic_generator.hpp"
#include "bayes_stereo/runtime/checkpoint.hpp"
#include "bayes_stereo/runtime/estimator.hpp"
#include "bayes_stereo/runtime/stereo_model.hpp"
#include "test_support.hpp"

namespace bayes_stereo::core {
namespace {

namespace fs = std::filesystem;

class CalibrateTool : public test::SyntheticSetTest {
 protected:
  CalibrateTool() : SyntheticSetTest("bayes_calibrate") {}
};

TEST_F(CalibrateTool, FitsStoresAndEvaluateReportsBeforeAfterAndShifts) {
  ASSERT_EQ(
      test::runTool("calibrate", "--model random:probabilistic:tiny --out " + p("cal.pt") +
                                     " --count 2 --samples 2 --width 64 --height 32 --workers 1"
                                     " --report " +
                                     p("cal.json")),
      0);
  std::ifstream rs(p("cal.json"));
  const auto rep = nlohmann::json::parse(rs);
  const double c = rep.at("sigma_scale").get<double>();
  EXPECT_GT(c, 0.0);
  EXPECT_NE(c, 1.0);  // an untrained network is far from calibrated
  const auto loaded = loadCheckpoint(p("cal.pt"));
  EXPECT_DOUBLE_EQ(loaded.meta.sigma_scale, c);
  EXPECT_NE(loaded.meta.training.find("sigma_scale"), std::string::npos);
  EXPECT_LE(rep.at("combined_after").at("mean_abs_coverage_error").get<double>(),
            rep.at("combined_before").at("mean_abs_coverage_error").get<double>());

  const std::string out = p("out");
  ASSERT_EQ(test::runTool("evaluate",
                          "--dataset synthetic --root " + p("set") + " --model " + p("cal.pt") +
                              " --samples 2 --workers 1 --panels 0 --shifts all --out " + out),
            0);
  std::ifstream js(out + "/summary.json");
  const auto j = nlohmann::json::parse(js);
  EXPECT_EQ(j.at("shifts").size(), 5u);  // noise, blur, invert, flip, grey
  const auto& m = j.at("models").at("cal");
  EXPECT_DOUBLE_EQ(m.at("sigma_scale").get<double>(), c);
  for (const char* s : {"combined", "aleatoric", "epistemic"}) {
    const auto& cal = m.at("calibration").at(s);
    EXPECT_GE(cal.at("coverage_1sigma").get<double>(), 0.0) << s;
    EXPECT_LE(cal.at("coverage_1sigma").get<double>(), cal.at("coverage_2sigma").get<double>());
    EXPECT_NEAR(cal.at("nominal_1sigma").get<double>(), 0.7569, 1e-4);
    EXPECT_TRUE(m.at("calibration_raw").contains(s));
  }
  // The raw sigma is the published one / c: with c > 1 it covers less, with c < 1 more.
  const double pub = m.at("calibration").at("combined").at("coverage_1sigma").get<double>();
  const double raw = m.at("calibration_raw").at("combined").at("coverage_1sigma").get<double>();
  if (c > 1.0)
    EXPECT_LE(raw, pub);
  else
    EXPECT_GE(raw, pub);
  for (const char* s : {"none", "noise", "blur", "invert", "flip"}) {
    const auto& sh = m.at("shifts").at(s);
    EXPECT_GT(sh.at("pixels").get<long long>(), 0) << s;
    EXPECT_GT(sh.at("mean_sigma_epistemic_px").get<double>(), 0.0) << s;
    EXPECT_GE(sh.at("bad3_percent").get<double>(), 0.0) << s;
  }
  EXPECT_TRUE(fs::is_regular_file(out + "/reliability_cal.png"));
  std::stringstream md;
  md << std::ifstream(out + "/table.md").rdbuf();
  EXPECT_NE(md.str().find("## Calibration"), std::string::npos);
  EXPECT_NE(md.str().find("## Domain shift"), std::string::npos);
  EXPECT_NE(md.str().find("| `cal` | combined | 1.000 |"), std::string::npos);  // raw row
  // table.csv: every row has the header's number of fields.
  std::ifstream csv(out + "/table.csv");
  std::string line;
  size_t fields = 0;
  while (std::getline(csv, line)) {
    const size_t f = std::count(line.begin(), line.end(), ',') + 1;
    if (fields == 0) fields = f;
    EXPECT_EQ(f, fields) << line;
  }
  EXPECT_EQ(fields, 33u);  // 33 since the grid columns
}

TEST_F(CalibrateTool, BadFlagsExitWithCode2) {
  EXPECT_EQ(test::runTool("calibrate", "--model random:probabilistic:tiny"), 2);  // no --out
  EXPECT_EQ(test::runTool("calibrate", "--model random:gcnet:tiny --out " + p("x.pt")), 2);
  EXPECT_EQ(test::runTool("calibrate", "--model random:probabilistic:tiny --out " + p("x.pt") +
                                           " --objective mode"),
            2);
  EXPECT_EQ(test::runTool("calibrate", "--model " + p("missing.pt") + " --out " + p("x.pt")), 2);
  EXPECT_EQ(
      test::runTool("calibrate", "--model random:probabilistic:tiny --count 0 --out " + p("x.pt")),
      2);
  EXPECT_FALSE(fs::exists(p("x.pt")));
  EXPECT_EQ(test::runTool("evaluate", "--dataset synthetic --root " + p("set") +
                                          " --model random:probabilistic:tiny --shifts fog --out " +
                                          p("o")),
            2);
  EXPECT_EQ(test::runTool("evaluate", "--dataset synthetic --root " + p("set") +
                                          " --model random:probabilistic:tiny --shifts blur "
                                          "--blur-sigma 0 --out " +
                                          p("o")),
            2);
}

// --target propagation stores the variance scale that makes the propagation's pooled epistemic
// variance MC's on the val pairs it was fitted on, and leaves sigma_scale alone.
TEST_F(CalibrateTool, PropagationTargetStoresTheScaleThatMatchesMcOnItsPairs) {
  ASSERT_EQ(test::runTool("calibrate", "--model random:probabilistic:tiny --out " + p("prop.pt") +
                                           " --target propagation --count 2 --samples 8"
                                           " --width 64 --height 32 --workers 1"),
            0);
  const auto loaded = loadCheckpoint(p("prop.pt"));
  const double k = loaded.meta.propagation_variance_scale;
  EXPECT_GT(k, 0.0);
  EXPECT_NE(k, kDefaultPropagationVarianceScale);  // fitted, not the default
  EXPECT_DOUBLE_EQ(loaded.meta.sigma_scale, 1.0);
  EXPECT_NE(loaded.meta.training.find("propagation_variance_scale"), std::string::npos);

  // The same val pairs (calibrate's options) through the stored checkpoint: MC T=8 with the
  // same seed, and the propagation with the stored scale, pool to the same variance.
  auto model = StereoModel::load(p("prop.pt"));
  SyntheticOptions syn;
  syn.width = 64;
  syn.height = 32;
  syn.max_disparity = static_cast<float>(model->options().max_disparity) * 0.95f;
  syn.photometric_augmentation = false;
  const SyntheticGenerator gen(syn);
  SamplerOptions so;
  so.num_samples = 8;
  so.num_workers = 1;
  SamplerOptions sp = so;
  sp.uncertainty_mode = UncertaintyMode::kPropagation;
  StereoEstimator mc(model, so), prop(model, sp);
  double sum_mc = 0.0, sum_prop = 0.0;
  for (int i = 0; i < 2; ++i) {
    const StereoSample s = gen.generate(splitSeed(Split::kVal, i));
    sum_mc += cv::sum(mc.estimate(s.left, s.right).epistemic_variance)[0];
    sum_prop += cv::sum(prop.estimate(s.left, s.right).epistemic_variance)[0];
  }
  ASSERT_GT(sum_mc, 0.0);
  EXPECT_NEAR(sum_prop / sum_mc, 1.0, 1e-4);

  EXPECT_NE(test::runTool("calibrate", "--model random:probabilistic:tiny --out " + p("x.pt") +
                                           " --target variance --count 1"),
            0);
  EXPECT_NE(test::runTool("calibrate",
                          "--model random:gcnet:tiny --out " + p("x.pt") + " --target propagation"),
            0);
}

}  // namespace
}  // namespace bayes_stereo::core
