// End to end: the `infer` CLI on a generated pair (random texture shifted by a known disparity).
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>

#include "bayes_stereo/lab/pfm_io.hpp"
#include "test_support.hpp"

namespace bayes_stereo::core {
namespace {

namespace fs = std::filesystem;

int runInfer(const std::string& args) { return test::runTool("infer", args); }

class InferTool : public test::TempDirTest {
 protected:
  InferTool() : TempDirTest("bayes_infer") {}
  void SetUp() override {
    TempDirTest::SetUp();
    // 70x40 texture; left = columns 6.., right = columns 0..: x_right = x_left - 6.
    cv::Mat big(40, 76, CV_8UC3);
    cv::RNG rng(1);
    rng.fill(big, cv::RNG::UNIFORM, 0, 255);
    cv::imwrite((dir_ / "left.png").string(), big(cv::Rect(6, 0, 70, 40)));
    cv::imwrite((dir_ / "right.png").string(), big(cv::Rect(0, 0, 70, 40)));
    cv::imwrite((dir_ / "small.png").string(), big(cv::Rect(0, 0, 50, 40)));
  }
};

TEST_F(InferTool, WritesEveryOutputWithRightSizeAndValidValues) {
  const std::string out = p("out");
  ASSERT_EQ(runInfer("--left " + p("left.png") + " --right " + p("right.png") +
                     " --model random:probabilistic:tiny --samples 4 --workers 2 --out " + out),
            0);
  for (const char* name : {"disparity", "aleatoric_variance", "epistemic_variance", "variance"}) {
    const cv::Mat m = readPfm(out + "/" + name + ".pfm");
    ASSERT_EQ(m.size(), cv::Size(70, 40)) << name;
    ASSERT_EQ(m.type(), CV_32FC1);
    EXPECT_TRUE(cv::checkRange(m)) << name << " has non-finite values";
    if (std::string(name) != "disparity") {
      double mn, mx;
      cv::minMaxLoc(m, &mn, &mx);
      EXPECT_GE(mn, 0.0) << name;
    }
  }
  // Sum of the parts, and epistemic > 0 for the probabilistic network with T = 4.
  const cv::Mat a = readPfm(out + "/aleatoric_variance.pfm"),
                e = readPfm(out + "/epistemic_variance.pfm"), v = readPfm(out + "/variance.pfm");
  EXPECT_LT(cv::norm(a + e - v, cv::NORM_INF), 1e-4);
  EXPECT_GT(cv::countNonZero(e), 0);
  for (const char* name : {"disparity.png", "aleatoric_std.png", "epistemic_std.png"}) {
    const cv::Mat img = cv::imread(out + "/" + name);
    ASSERT_FALSE(img.empty()) << name;
    EXPECT_EQ(img.rows, 40) << name;
    EXPECT_GT(img.cols, 70) << name << " should carry a colour bar";
  }
  std::ifstream js(out + "/summary.json");
  const auto j = nlohmann::json::parse(js);
  EXPECT_EQ(j.at("samples_run").get<int>(), 4);
  EXPECT_EQ(j.at("workers").get<int>(), 2);
  EXPECT_TRUE(j.at("random_weights").get<bool>());
  EXPECT_EQ(j.at("variant").get<std::string>(), "probabilistic");
  EXPECT_EQ(j.at("width").get<int>(), 70);
  EXPECT_GT(j.at("total_ms").get<double>(), 0.0);
  EXPECT_GT(j.at("mean_sigma_epistemic_px").get<double>(), 0.0);
}

TEST_F(InferTool, BadInputsExitWithCode2) {
  const std::string m = " --model random:gcnet:tiny --out " + p("bad");
  EXPECT_EQ(runInfer("--left " + p("nope.png") + " --right " + p("right.png") + m), 2);
  EXPECT_EQ(runInfer("--left " + p("left.png") + " --right " + p("small.png") + m), 2);
  EXPECT_EQ(runInfer("--left " + p("left.png") + " --right " + p("right.png") + m + " --samples 0"),
            2);
  std::ofstream(p("junk.png")) << "not a png";
  EXPECT_EQ(runInfer("--left " + p("junk.png") + " --right " + p("right.png") + m), 2);
  std::ofstream(p("junk.pt")) << "not a model";
  EXPECT_EQ(runInfer("--left " + p("left.png") + " --right " + p("right.png") + " --model " +
                     p("junk.pt") + " --out " + p("bad")),
            2);
  EXPECT_FALSE(fs::exists(p("bad") + "/disparity.pfm"));
}

}  // namespace
}  // namespace bayes_stereo::core
