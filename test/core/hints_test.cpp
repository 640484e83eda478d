// Guided matching: SGBM hints, the hint volume and warm starts into a hinted network.
#include "bayes_stereo/runtime/hints.hpp"

#include <gtest/gtest.h>

#include <opencv2/imgproc.hpp>

#include "bayes_stereo/lab/synthetic_generator.hpp"
#include "bayes_stereo/lab/warm_start.hpp"
#include "bayes_stereo/runtime/checkpoint.hpp"
#include "bayes_stereo/runtime/error.hpp"
#include "bayes_stereo/runtime/gcnet.hpp"
#include "bayes_stereo/runtime/sgbm_fusion.hpp"
#include "bayes_stereo/runtime/stereo_model.hpp"
#include "test_support.hpp"

namespace bayes_stereo::core {
namespace {

// A blurred random texture `left` (rows x cols, seed) and its view shifted by `shift` px.
std::pair<cv::Mat, cv::Mat> shiftedTexture(int rows, int cols, int seed, double shift) {
  cv::Mat left(rows, cols, CV_8UC1), right;
  cv::RNG rng(seed);
  rng.fill(left, cv::RNG::UNIFORM, 0, 255);
  cv::GaussianBlur(left, left, cv::Size(3, 3), 0.8);
  const cv::Mat m = (cv::Mat_<double>(2, 3) << 1, 0, -shift, 0, 1, 0);
  cv::warpAffine(left, right, m, left.size(), cv::INTER_NEAREST, cv::BORDER_REPLICATE);
  return {left, right};
}

struct HintCount {
  int n = 0, wrong = 0;  // hints in the columns, and those more than 1 px from `want`
};
HintCount countHints(const cv::Mat& h, int x0, int x1, float want) {
  HintCount c;
  for (int y = 0; y < h.rows; ++y)
    for (int x = x0; x < x1; ++x) {
      const float d = h.at<float>(y, x);
      if (d <= 0) continue;
      ++c.n;
      c.wrong += std::abs(d - want) > 1.0f;
    }
  return c;
}

TEST(Hints, SgbmHintsAreSparseAndRightOnATexturedShift) {
  // A random texture shifted by 7 px: every hint SGBM keeps must be 7 px (+-1), and it keeps most.
  const auto [left, right] = shiftedTexture(96, 160, 5, 7);
  const cv::Mat h = computeSgbmHints(left, right, 32);
  ASSERT_EQ(h.type(), CV_32FC1);
  const HintCount all = countHints(h, 40, h.cols, 7.0f);
  EXPECT_GT(all.n, (h.cols - 40) * h.rows / 2);
  EXPECT_EQ(all.wrong, 0);
  // Inside the search range's width from the left edge (where OpenCV's SGBM alone gives nothing)
  // the columns whose match is in view (x >= 7) get hints too, and they are right.
  const HintCount band = countHints(h, 10, 32, 7.0f);
  EXPECT_GT(band.n, 22 * h.rows / 2);
  EXPECT_EQ(band.wrong, 0);
}

TEST(Hints, APairNarrowerThanTheSearchRangeGetsHintsAndATinyOneNone) {
  // The node's warm-up forward is 96x32 with D = 96 (SGBM on the unpadded pair asserted there).
  cv::Mat a(32, 96, CV_8UC3, cv::Scalar(10, 20, 30));
  const cv::Mat flat = computeSgbmHints(a, a, 96);
  ASSERT_EQ(flat.size(), a.size());
  EXPECT_EQ(cv::countNonZero(flat), 0);  // nothing to match on a flat image
  const auto [left, right] = shiftedTexture(32, 80, 9, 5);
  const cv::Mat h = computeSgbmHints(left, right, 96);  // narrower than the search range
  const HintCount c = countHints(h, 8, h.cols, 5.0f);
  EXPECT_GT(c.n, (h.cols - 8) * h.rows / 3);
  EXPECT_EQ(c.wrong, 0);
  cv::Mat tiny(4, 4, CV_8UC1, cv::Scalar(1));
  EXPECT_EQ(cv::countNonZero(computeSgbmHints(tiny, tiny, 16)), 0);
}

TEST(Hints, BadInputsAreRefused) {
  cv::Mat a(32, 32, CV_8UC1, cv::Scalar(1)), b(32, 48, CV_8UC1, cv::Scalar(1));
  EXPECT_THROW(computeSgbmHints(a, b, 32), InputError);
  EXPECT_THROW(computeSgbmHints(a, a, 4), ConfigError);
  EXPECT_THROW(computeSgbmHints(a, a, 100000), ConfigError);
  EXPECT_EQ(parseHintSource("sgbm"), HintSource::kSgbm);
  EXPECT_THROW(parseHintSource("lidar"), ConfigError);
}

TEST(Hints, HintVolumeIsAGaussianAroundTheBlockMean) {
  // 8x8 image, scale 4: block (0,0) all 8 px -> level 2; block (0,1) a quarter hinted -> invalid.
  auto h = torch::zeros({1, 1, 8, 8});
  h.index_put_({0, 0, torch::indexing::Slice(0, 4), torch::indexing::Slice(0, 4)}, 8.0);
  h.index_put_({0, 0, torch::indexing::Slice(0, 2), torch::indexing::Slice(4, 6)}, 8.0);
  const auto v = GcNetImpl::hintVolume(h, 4, 6);
  ASSERT_EQ(v.sizes(), (std::vector<int64_t>{1, 2, 6, 2, 2}));
  for (int d = 0; d < 6; ++d) {
    EXPECT_NEAR(v[0][0][d][0][0].item<double>(), std::exp(-0.5 * (d - 2) * (d - 2)), 1e-6) << d;
    EXPECT_EQ(v[0][1][d][0][0].item<double>(), 1.0);
    EXPECT_EQ(v[0][0][d][0][1].item<double>(), 0.0);  // 4 of 16 hinted: invalid
    EXPECT_EQ(v[0][1][d][0][1].item<double>(), 0.0);
    EXPECT_EQ(v[0][1][d][1][0].item<double>(), 0.0);  // no hint at all
  }
  // Disagreeing hints inside a block (2 px and 30 px) are not averaged into a fake surface.
  auto mixed = torch::full({1, 1, 4, 4}, 2.0);
  mixed.index_put_({0, 0, 0}, 30.0);
  EXPECT_EQ(GcNetImpl::hintVolume(mixed, 4, 8)[0][1].sum().item<double>(), 0.0);
}

TEST(Hints, WarmStartIntoAHintedNetworkKeepsItsOutputWithoutHints) {
  torch::manual_seed(1);
  auto base = ModelOptions::tiny(Variant::kProbabilistic);
  GcNet from(base);
  auto hinted = base;
  hinted.hints = true;
  GcNet to(hinted);
  EXPECT_GT(warmStart(to, from), 10);
  from->eval();
  to->eval();
  torch::NoGradGuard ng;
  auto l = torch::randn({1, 3, 32, 64}), r = torch::randn({1, 3, 32, 64});
  SampleContext c1, c2;
  const auto a = from->forward(l, r, c1);
  const auto b = to->forward(l, r, c2);
  // Without hints the features pass unchanged and the new channels' weights are zero.
  EXPECT_TRUE(torch::allclose(a.disparity, b.disparity, 1e-5, 1e-5));
  EXPECT_TRUE(torch::allclose(a.log_var, b.log_var, 1e-5, 1e-5));
  SampleContext c3;
  const auto h = to->forward(l, r, c3, torch::zeros({1, 1, 32, 64}));  // all invalid: same
  EXPECT_TRUE(torch::allclose(a.disparity, h.disparity, 1e-5, 1e-5));
  SampleContext c4;
  const auto g = to->forward(l, r, c4, torch::full({1, 1, 32, 64}, 5.0));  // modulated: differs
  EXPECT_FALSE(torch::allclose(a.disparity, g.disparity, 1e-3, 1e-3));
  // A different architecture is refused, naming the tensor.
  auto other = base;
  other.features = 8;
  GcNet wrong(other);
  EXPECT_THROW(warmStart(wrong, from), ModelLoadError);
}

class PreparedHints : public test::TempDirTest {
 protected:
  PreparedHints() : TempDirTest("bayes_stereo_prepared_hints") {}
};

TEST_F(PreparedHints, AGuidedModelHandsOutItsHintsSgbmForItsOwnRangeOnly) {
  // What the estimator's fusion takes at the input's size instead of its own SGBM: it must be
  // the fusion's checked SGBM of the same pair over the same range, bit for bit.
  test::saveTinyHintedCheckpoint(p("hinted.pt"), 3);
  const ModelOptions o = ModelOptions::tiny(Variant::kProbabilistic);
  auto model = StereoModel::load(p("hinted.pt"));
  const auto [left, right] = shiftedTexture(48, 96, 9, 5);
  model->prepare(left, right);
  const cv::Mat sgbm = model->preparedCheckedSgbm(o.max_disparity);
  const cv::Mat fusion = checkedSgbmDisparity(left, right, o.max_disparity);
  ASSERT_FALSE(sgbm.empty());
  EXPECT_GT(cv::countNonZero(sgbm > 0.0f), 48 * 96 / 4);
  EXPECT_TRUE(test::sameBytes(sgbm, fusion));
  EXPECT_TRUE(model->preparedCheckedSgbm(2 * o.max_disparity).empty());
  // Without SGBM hints the next prepare() computes none, and hands out none.
  model->setHintSource(HintSource::kNone);
  model->prepare(left, right);
  EXPECT_TRUE(model->preparedCheckedSgbm(o.max_disparity).empty());
  // An unguided model computes no hints.
  GcNet plain(o);
  CheckpointMeta meta;
  meta.name = "plain";
  saveCheckpoint(p("plain.pt"), plain, meta);
  auto unguided = StereoModel::load(p("plain.pt"));
  unguided->prepare(left, right);
  EXPECT_TRUE(unguided->preparedCheckedSgbm(o.max_disparity).empty());
}

TEST(Hints, OptionsRoundTripAndOldJsonMeansNoHints) {
  auto o = ModelOptions::fast(Variant::kProbabilistic);
  EXPECT_EQ(ModelOptions::fromJson(o.toJson()), o);
  EXPECT_EQ(o.toJson().find("hints"), std::string::npos);  // old readers keep reading it
  o.hints = true;
  EXPECT_TRUE(ModelOptions::fromJson(o.toJson()).hints);
  EXPECT_NE(ModelOptions::fromJson(o.toJson()), ModelOptions::fast(Variant::kProbabilistic));
}

}  // namespace
}  // namespace bayes_stereo::core
