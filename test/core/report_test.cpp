// The report of an evaluation (lab/report, lab/report_rows) from hand-made statistics.
#include "bayes_stereo/lab/report.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <nlohmann/json.hpp>
#include <sstream>

#include "bayes_stereo/lab/report_rows.hpp"
#include "test_support.hpp"

namespace bayes_stereo::core {
namespace {

namespace fs = std::filesystem;

size_t fieldCount(const std::string& line) {
  return static_cast<size_t>(std::count(line.begin(), line.end(), ',')) + 1;
}

std::vector<std::string> lines(const std::string& text) {
  std::vector<std::string> out;
  std::stringstream ss(text);
  std::string l;
  while (std::getline(ss, l)) out.push_back(l);
  return out;
}

ErrorStats knownStats() {
  ErrorStats s;
  s.pixels = 8;
  s.mask_pixels = 10;
  s.bad1 = 50.0;
  s.bad3 = 25.0;
  s.bad5 = 12.5;
  s.mae = 1.234;
  s.rmse = 2.5;
  s.mean_sigma_aleatoric = 0.5;
  s.mean_sigma_epistemic = 0.25;
  return s;
}

TEST(ReportRows, FixedTextRoundsToTheDigits) {
  EXPECT_EQ(fixedText(3.14159), "3.14");
  EXPECT_EQ(fixedText(2.6, 0), "3");
  EXPECT_EQ(fixedText(0.12345, 4), "0.1235");
}

TEST(ReportRows, MarkdownRowOfKnownStats) {
  EXPECT_EQ(mdRow("m", knownStats(), 123.4, true),
            "| m | 50.00 | 25.00 | 12.50 | 1.23 | 2.50 | 0.50 | 0.25 | 80.0 | 123 |\n");
  EXPECT_EQ(mdRow("SGBM", knownStats(), 7.6, false),
            "| SGBM | 50.00 | 25.00 | 12.50 | 1.23 | 2.50 | - | - | 80.0 | 8 |\n");
}

TEST(ReportRows, CsvRowHasAFieldPerHeaderColumn) {
  const std::string header = kCsvHeader;
  ASSERT_EQ(header.back(), '\n');
  EXPECT_EQ(fieldCount(header), 33u);
  EXPECT_EQ(fieldCount(kNoUncertaintyCsv), 19u);
  const std::string row = csvRow("SGBM", "valid_only", knownStats(), 5, kNoUncertaintyCsv, ",,");
  EXPECT_EQ(fieldCount(row), fieldCount(header));
  EXPECT_EQ(row.rfind("SGBM,valid_only,50,25,12.5,1.234,2.5,0.5,0.25,0.8,5,", 0), 0u) << row;
}

TEST(ReportRows, CalibrationRowOfKnownStats) {
  CalibrationStats c;
  c.coverage1 = 0.75;
  c.coverage2 = 0.9;
  c.nll = 1.23456;
  c.mean_abs_coverage_error = 0.031;
  EXPECT_EQ(calibrationRow("`m`", "combined", 1.5, c),
            "| `m` | combined | 1.500 | 75.0 | 90.0 | 1.235 | 3.1 |\n");
}

TEST(ReportRows, MaskTextNamesWhichPairsHadAnOcclusionMask) {
  EXPECT_EQ(maskText(2, 2), "non-occluded GT pixels (every pair has an occlusion mask)");
  EXPECT_EQ(maskText(0, 2), "all GT pixels (the set has no occlusion mask)");
  EXPECT_EQ(maskText(1, 3),
            "non-occluded GT pixels for the 1 of 3 pairs with an occlusion mask, all GT pixels "
            "elsewhere");
}

TEST(ReportRows, GridCellsAndJsonOfTheMeanRatios) {
  GridAccumulator g;
  EXPECT_EQ(gridText(g), "-");
  EXPECT_EQ(gridCsv(g), "");
  EXPECT_TRUE(gridJson(g).is_null());
  g.add({1.0, 2.0, 3.0, 1.0, 1.0, 1.0});
  g.add({1.0, 2.0, 1.0, 1.0, 1.0, 1.0});
  EXPECT_EQ(gridText(g), "2.00");  // means x2 1, x4 2, x8 2, y 1: the worst is 2
  EXPECT_EQ(gridCsv(g), std::to_string(2.0));
  const auto j = gridJson(g);
  EXPECT_DOUBLE_EQ(j.at("x2").get<double>(), 1.0);
  EXPECT_DOUBLE_EQ(j.at("x8").get<double>(), 2.0);
  EXPECT_DOUBLE_EQ(j.at("worst").get<double>(), 2.0);
  EXPECT_EQ(j.at("maps").get<int>(), 2);
}

TEST(ReportRows, StatsJsonNamesEveryFieldWithItsUnit) {
  const auto j = statsJson(knownStats(), 12.0);
  for (const char* k :
       {"pixels", "density", "bad1_percent", "bad3_percent", "bad5_percent", "mae_px", "rmse_px",
        "mean_sigma_aleatoric_px", "mean_sigma_epistemic_px", "ms_per_pair"})
    EXPECT_TRUE(j.contains(k)) << k;
  EXPECT_EQ(j.size(), 10u);
  EXPECT_DOUBLE_EQ(j.at("density").get<double>(), 0.8);
  EXPECT_DOUBLE_EQ(j.at("ms_per_pair").get<double>(), 12.0);
}

// One tiny model whose errors are set by hand: |d - gt| = 0, 0.5, 2, 4, 6, 0, 0, 1.5 px on a
// 2x4 map, aleatoric variance 1 px^2, epistemic 0.25 px^2; SGBM exact on half the pixels.
class ReportOfKnownStats : public test::TempDirTest {
 protected:
  ReportOfKnownStats() : TempDirTest("bayes_report") {}
  void SetUp() override {
    TempDirTest::SetUp();
    o_.kind = "synthetic";
    o_.root = "/data/set";
    o_.out_dir = dir_.string();
    o_.specs = {"random:probabilistic:tiny"};
    o_.so.num_samples = 2;
    o_.so.input_scale = 1.0;
    o_.steps = 4;
    r_.max_disparity = 16.0;
    r_.sgbm = evaluationSgbm(16, 1.0);
    r_.runs = loadModels(o_);
    const cv::Mat gt(2, 4, CV_32FC1, cv::Scalar(5.0f));
    const cv::Mat d = gt + (cv::Mat_<float>(2, 4) << 0, 0.5, 2, 4, 6, 0, 0, 1.5);
    const cv::Mat mask(2, 4, CV_8UC1, cv::Scalar(255));
    ModelRun& m = r_.runs[0];
    m.acc.add(d, gt, mask, cv::Mat(), cv::Mat(2, 4, CV_32FC1, cv::Scalar(1.0f)),
              cv::Mat(2, 4, CV_32FC1, cv::Scalar(0.25f)));
    m.ms_sum = 100.0;
    m.pairs = 2;
    m.scale_sum = 2.0;
    m.samples_run = 2;
    PassTotals& p = r_.totals;
    p.n = 2;
    p.gt_pixels = 8;
    p.range_pixels = 8;
    p.masked_pairs = 0;
    p.sgbm_ms = 10.0;
    const cv::Mat valid = (cv::Mat_<std::uint8_t>(2, 4) << 0, 0, 255, 255, 0, 0, 255, 255);
    p.sgbm_dense.add(gt, gt, mask);
    p.sgbm_valid.add(gt, gt, mask, valid);
    p.padded_dense.add(gt, gt, mask);
    p.padded_valid.add(gt, gt, mask);
  }
  EvaluationOptions o_;
  EvaluationResults r_;
};

TEST_F(ReportOfKnownStats, TableOneRowsHoldTheHandComputedErrors) {
  const EvaluationReport rep = makeReport(o_, r_, dir_);
  // >1 px: 2, 4, 6, 1.5 -> 50%; >3 px: 4, 6 -> 25%; >5 px: 6 -> 12.5%; MAE 14 / 8 = 1.75;
  // RMSE sqrt(58.5 / 8) = 2.70; sigmas 1 and 0.5 px; ms 100 / 2 pairs.
  EXPECT_NE(rep.table_md.find("| `random_probabilistic_tiny` | 50.00 | 25.00 | 12.50 | 1.75 | "
                              "2.70 | 1.00 | 0.50 | 100.0 | 50 |\n"),
            std::string::npos)
      << rep.table_md;
  EXPECT_NE(rep.table_md.find("| SGBM (dense, invalid filled from the left) | 0.00 | 0.00 | 0.00 "
                              "| 0.00 | 0.00 | - | - | 100.0 | 5 |\n"),
            std::string::npos);
  EXPECT_NE(rep.table_md.find("| SGBM (valid only, density 50.0%) |"), std::string::npos);
  EXPECT_NE(rep.table_md.find("# evaluate: synthetic (2 pairs)"), std::string::npos);
  EXPECT_NE(rep.table_md.find("8 of 8 GT pixels (100.0%) are in range"), std::string::npos);
  EXPECT_EQ(rep.table_md.find("## Fidelity"), std::string::npos);     // not asked for
  EXPECT_EQ(rep.table_md.find("## Convergence"), std::string::npos);  // not asked for
  EXPECT_EQ(rep.table_md.find("## Domain shift"), std::string::npos);
}

TEST_F(ReportOfKnownStats, CsvHasTheModelAndFourSgbmRowsOfEqualWidth) {
  const EvaluationReport rep = makeReport(o_, r_, dir_);
  const auto rows = lines(rep.table_csv);
  ASSERT_EQ(rows.size(), 6u);
  EXPECT_EQ(rows[0] + "\n", std::string(kCsvHeader));
  for (const auto& row : rows) EXPECT_EQ(fieldCount(row), 33u) << row;
  EXPECT_EQ(rows[1].rfind("random_probabilistic_tiny,dense,50,25,12.5,1.75,", 0), 0u) << rows[1];
  EXPECT_EQ(rows[3].rfind("SGBM,valid_only,0,0,0,0,0,0,0,0.5,5,", 0), 0u) << rows[3];
  EXPECT_EQ(rows[5].rfind("SGBM_padded,valid_only,", 0), 0u);
}

TEST_F(ReportOfKnownStats, SummaryJsonKeysAndValues) {
  const EvaluationReport rep = makeReport(o_, r_, dir_);
  ASSERT_EQ(rep.summary_json.back(), '\n');
  const auto j = nlohmann::json::parse(rep.summary_json);
  for (const char* k : {"dataset",
                        "root",
                        "pairs",
                        "scale",
                        "max_input_pixels",
                        "upsampling",
                        "sgbm_scale",
                        "max_disparity_px",
                        "samples",
                        "uncertainty_mode",
                        "bf16_3d",
                        "seed",
                        "sampling",
                        "mask",
                        "predictive_distribution",
                        "shifts",
                        "shift_options",
                        "gt_pixels",
                        "evaluated_pixels",
                        "sgbm",
                        "sgbm_padded",
                        "models"})
    EXPECT_TRUE(j.contains(k)) << k;
  EXPECT_EQ(j.at("pairs").get<int>(), 2);
  EXPECT_DOUBLE_EQ(j.at("max_disparity_px").get<double>(), 16.0);
  EXPECT_EQ(j.at("mask").get<std::string>(), maskText(0, 2));
  EXPECT_EQ(j.at("sgbm").at("num_disparities").get<int>(), 16);
  EXPECT_DOUBLE_EQ(j.at("sgbm").at("valid_only").at("density").get<double>(), 0.5);
  const auto& m = j.at("models").at("random_probabilistic_tiny");
  EXPECT_DOUBLE_EQ(m.at("bad3_percent").get<double>(), 25.0);
  EXPECT_DOUBLE_EQ(m.at("mae_px").get<double>(), 1.75);
  EXPECT_DOUBLE_EQ(m.at("ms_per_pair").get<double>(), 50.0);
  EXPECT_DOUBLE_EQ(m.at("auc_random").get<double>(), 0.25);  // the >3 px rate as a fraction
  EXPECT_DOUBLE_EQ(m.at("auc_optimum").get<double>(), optimalBadAuc(0.25));
  EXPECT_DOUBLE_EQ(m.at("mean_network_scale").get<double>(), 1.0);
  EXPECT_EQ(m.at("spec").get<std::string>(), "random:probabilistic:tiny");
  EXPECT_TRUE(m.at("random_weights").get<bool>());
  EXPECT_EQ(m.at("plots").size(), 3u);
  for (const auto& f : m.at("plots"))
    EXPECT_TRUE(fs::is_regular_file(dir_ / f.get<std::string>())) << f;
  EXPECT_TRUE(m.at("grid").at("disparity").is_null());  // nothing measured
}

TEST_F(ReportOfKnownStats, ShiftAndConvergenceSectionsFromTheirResults) {
  o_.shifts = {DomainShift::kInvert};
  r_.runs[0].shift_acc.resize(1);
  const cv::Mat gt(2, 4, CV_32FC1, cv::Scalar(5.0f)), mask(2, 4, CV_8UC1, cv::Scalar(255));
  r_.runs[0].shift_acc[0].add(gt + 4.0f, gt, mask, cv::Mat(),
                              cv::Mat(2, 4, CV_32FC1, cv::Scalar(4.0f)),
                              cv::Mat(2, 4, CV_32FC1, cv::Scalar(1.0f)));
  o_.convergence = true;
  o_.conv_repeats = 2;
  r_.totals.conv_sample.name = "pair0";
  r_.convergence = {{"random_probabilistic_tiny", {{1, 0.5, 0.25}, {2, 0.125, 0.0625}}}};
  const EvaluationReport rep = makeReport(o_, r_, dir_);
  // Epistemic sigma 1 px against 0.5 clean (x 2), aleatoric 2 against 1 (x 2), all > 3 px.
  EXPECT_NE(rep.table_md.find("| `random_probabilistic_tiny` | invert | 1.0000 | 2.00 | 2.000 | "
                              "2.00 | 100.00 | 4.00 | 8 |\n"),
            std::string::npos)
      << rep.table_md;
  EXPECT_NE(rep.table_md.find("| `random_probabilistic_tiny` | 2 | 0.1250 | 0.0625 |\n"),
            std::string::npos);
  EXPECT_TRUE(fs::is_regular_file(dir_ / "convergence_random_probabilistic_tiny.png"));
  const auto j = nlohmann::json::parse(rep.summary_json);
  const auto& m = j.at("models").at("random_probabilistic_tiny");
  EXPECT_DOUBLE_EQ(m.at("shifts").at("invert").at("epistemic_ratio_to_clean").get<double>(), 2.0);
  EXPECT_EQ(m.at("convergence").size(), 2u);
}

TEST_F(ReportOfKnownStats, WriteReportWritesTheThreeTextsAsTheyAre) {
  const EvaluationReport rep = makeReport(o_, r_, dir_);
  writeReport(rep, dir_);
  auto read = [&](const char* name) {
    std::ifstream f(dir_ / name);
    return std::string(std::istreambuf_iterator<char>(f), {});
  };
  EXPECT_EQ(read("table.md"), rep.table_md);
  EXPECT_EQ(read("table.csv"), rep.table_csv);
  EXPECT_EQ(read("summary.json"), rep.summary_json);
  EXPECT_EQ(summaryLine(o_, r_),
            "evaluate: synthetic, 2 pairs, SGBM dense >3 px 0.00%, valid-only 0.00% at 50.0% "
            "density; random_probabilistic_tiny >3 px 25.00% -> " +
                dir_.string());
}

}  // namespace
}  // namespace bayes_stereo::core
