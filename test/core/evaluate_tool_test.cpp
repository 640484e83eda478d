// End to end: the `evaluate` CLI on a tiny synthetic set written to a temp dir.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <sstream>

#include "bayes_stereo/lab/dataset.hpp"
#include "bayes_stereo/lab/synthetic_generator.hpp"
#include "test_support.hpp"

namespace bayes_stereo::core {
namespace {

namespace fs = std::filesystem;

int runEvaluate(const std::string& args) { return test::runTool("evaluate", args); }

class EvaluateTool : public test::SyntheticSetTest {
 protected:
  EvaluateTool() : SyntheticSetTest("bayes_evaluate") {}
  std::string base() const {
    return "--dataset synthetic --root " + p("set") + " --model random:probabilistic:tiny";
  }
};

TEST_F(EvaluateTool, WritesTablesPlotsAndSaneValues) {
  const std::string out = p("out");
  ASSERT_EQ(runEvaluate(base() +
                        " --model random:gcnet:tiny --samples 3 --workers 1 --panels 1"
                        " --convergence --convergence-samples 1,2 --convergence-repeats 2"
                        " --out " +
                        out),
            0);
  for (const char* f :
       {"table.md", "table.csv", "summary.json", "hist_random_probabilistic_tiny.png",
        "sparsification_random_probabilistic_tiny.png", "hist_random_gcnet_tiny.png",
        "panel_random_probabilistic_tiny_000000.png", "convergence_random_probabilistic_tiny.png"})
    EXPECT_TRUE(fs::is_regular_file(out + "/" + f)) << f;
  EXPECT_FALSE(fs::exists(out + "/panel_random_probabilistic_tiny_000001.png"));  // --panels 1
  EXPECT_FALSE(fs::exists(out + "/convergence_random_gcnet_tiny.png"));           // deterministic
  const cv::Mat hist = cv::imread(out + "/hist_random_probabilistic_tiny.png");
  EXPECT_EQ(hist.size(), cv::Size(520, 440));

  std::ifstream js(out + "/summary.json");
  const auto j = nlohmann::json::parse(js);
  EXPECT_EQ(j.at("pairs").get<int>(), 2);
  EXPECT_DOUBLE_EQ(j.at("max_disparity_px").get<double>(), 16.0);  // tiny range / scale 1
  EXPECT_GT(j.at("evaluated_pixels").get<long long>(), 2 * 80 * 48 / 2);
  const auto& m = j.at("models").at("random_probabilistic_tiny");
  for (const char* k : {"bad1_percent", "bad3_percent", "bad5_percent"}) {
    EXPECT_GE(m.at(k).get<double>(), 0.0) << k;
    EXPECT_LE(m.at(k).get<double>(), 100.0) << k;
  }
  EXPECT_GE(m.at("bad1_percent").get<double>(), m.at("bad3_percent").get<double>());
  EXPECT_GE(m.at("bad3_percent").get<double>(), m.at("bad5_percent").get<double>());
  EXPECT_GE(m.at("rmse_px").get<double>(), m.at("mae_px").get<double>());
  EXPECT_DOUBLE_EQ(m.at("density").get<double>(), 1.0);
  EXPECT_GT(m.at("mean_sigma_epistemic_px").get<double>(), 0.0);  // T = 3, Bayesian
  EXPECT_GT(m.at("ms_per_pair").get<double>(), 0.0);
  const double opt = m.at("auc_optimum").get<double>(), rnd = m.at("auc_random").get<double>();
  EXPECT_LE(opt, rnd + 1e-12);
  EXPECT_GE(m.at("auc_combined").get<double>(), opt - 0.01);
  // What the same sigma would reach if the errors followed its Laplace. A ratio, so
  // near or above 1 (the expected rate is positive: this random model's sigmas are not 0).
  EXPECT_GT(m.at("bad3_expected_if_calibrated").get<double>(), 0.0);
  EXPECT_GT(m.at("ratio_combined_if_calibrated").get<double>(), 0.95);
  EXPECT_EQ(m.at("convergence").size(), 2u);
  const auto& g = j.at("models").at("random_gcnet_tiny");
  EXPECT_DOUBLE_EQ(g.at("mean_sigma_epistemic_px").get<double>(), 0.0);
  EXPECT_DOUBLE_EQ(g.at("mean_sigma_aleatoric_px").get<double>(), 0.0);  // gcnet: no variance
  const auto& sv = j.at("sgbm").at("valid_only");
  EXPECT_GT(sv.at("density").get<double>(), 0.0);
  EXPECT_LT(sv.at("density").get<double>(), 1.0);  // the left border has no full search range
  EXPECT_DOUBLE_EQ(j.at("sgbm").at("dense").at("density").get<double>(), 1.0);

  // The context rows of an SGBM left-padded like the hints: denser than OpenCV's own.
  const auto& pv = j.at("sgbm_padded").at("valid_only");
  EXPECT_GT(pv.at("density").get<double>(), sv.at("density").get<double>());
  EXPECT_DOUBLE_EQ(j.at("sgbm_padded").at("dense").at("density").get<double>(), 1.0);

  // table.csv: header, two model rows, SGBM dense and valid-only, the same left-padded.
  std::ifstream csv(out + "/table.csv");
  std::string line;
  std::vector<std::string> rows;
  while (std::getline(csv, line)) rows.push_back(line);
  ASSERT_EQ(rows.size(), 7u);
  EXPECT_EQ(rows[1].rfind("random_probabilistic_tiny,dense,", 0), 0u);
  EXPECT_EQ(rows[3].rfind("SGBM,dense_filled,", 0), 0u);
  EXPECT_EQ(rows[4].rfind("SGBM,valid_only,", 0), 0u);
  EXPECT_EQ(rows[5].rfind("SGBM_padded,dense_filled,", 0), 0u);
  EXPECT_EQ(rows[6].rfind("SGBM_padded,valid_only,", 0), 0u);
  std::stringstream md;
  md << std::ifstream(out + "/table.md").rdbuf();
  EXPECT_NE(md.str().find("| SGBM (valid only, density "), std::string::npos);
  EXPECT_NE(md.str().find("UNTRAINED"), std::string::npos);
  EXPECT_NE(md.str().find("is deterministic"), std::string::npos);
}

TEST_F(EvaluateTool, BadFlagsExitWithCode2) {
  const std::string out = " --out " + p("bad");
  EXPECT_EQ(runEvaluate(base() + out + " --bogus 1"), 2);
  EXPECT_EQ(
      runEvaluate("--dataset nope --root " + p("set") + " --model random:probabilistic:tiny" + out),
      2);
  EXPECT_EQ(runEvaluate(base() + out + " --samples 0"), 2);
  EXPECT_EQ(runEvaluate(base() + out + " --scale 1.5"), 2);
  EXPECT_EQ(runEvaluate(base() + out + " --max-disparity -3"), 2);
  EXPECT_EQ(runEvaluate("--dataset synthetic --root " + p("missing") +
                        " --model random:probabilistic:tiny" + out),
            2);
  EXPECT_EQ(runEvaluate("--dataset synthetic --root " + p("set") + out), 2);  // no --model
  EXPECT_EQ(runEvaluate(base() + " --model " + p("missing.pt") + out), 2);
  EXPECT_FALSE(fs::exists(p("bad") + "/table.md"));
}

}  // namespace
}  // namespace bayes_stereo::core
