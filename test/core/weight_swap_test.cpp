// Online weight swaps: StereoModel::replaceWeights() between frames, and the adaptation lane
// that paces the adapter by the processed frames.
#include <gtest/gtest.h>

#include <chrono>
#include <opencv2/imgproc.hpp>
#include <thread>

#include "bayes_stereo/runtime/adaptation_lane.hpp"
#include "bayes_stereo/runtime/checkpoint.hpp"
#include "bayes_stereo/runtime/error.hpp"
#include "bayes_stereo/runtime/estimator.hpp"
#include "bayes_stereo/runtime/online_adapter.hpp"
#include "bayes_stereo/runtime/stereo_model.hpp"
#include "test_support.hpp"

namespace bayes_stereo::core {
namespace {

using State = std::vector<std::pair<std::string, torch::Tensor>>;

State stateOf(const LoadedNetwork& n) {
  State s;
  for (const auto& kv : n.net->named_parameters()) s.emplace_back(kv.key(), kv.value().clone());
  for (const auto& kv : n.net->named_buffers()) s.emplace_back(kv.key(), kv.value().clone());
  return s;
}

double maxAbs(const cv::Mat& a, const cv::Mat& b) { return cv::norm(a, b, cv::NORM_INF); }

TEST(WeightSwap, AFrameAfterASwapIsTheNewWeightsOnlyNeverAMix) {
  // T = 4 MC samples with the weight cache on: the frame before the swap caches the draws of
  // the old weights. A frame after the swap that replayed any of them would be a mix of two
  // networks; it must equal, to the bit, a fresh model of the new weights.
  SamplerOptions so;
  so.num_samples = 4;
  so.num_workers = 2;
  const auto [l, r] = test::shiftedPair(1);
  auto swapped = StereoModel::load("random:probabilistic:tiny:1");
  StereoEstimator est(swapped, so);
  const cv::Mat before = est.estimate(l, r).disparity.clone();
  swapped->replaceWeights(stateOf(loadNetwork("random:probabilistic:tiny:2")));
  const StereoEstimate after = est.estimate(l, r);
  StereoEstimator fresh(StereoModel::load("random:probabilistic:tiny:2"), so);
  const StereoEstimate want = fresh.estimate(l, r);
  EXPECT_GT(maxAbs(before, want.disparity), 1e-3) << "the two networks agree: no test";
  EXPECT_EQ(maxAbs(after.disparity, want.disparity), 0.0);
  EXPECT_EQ(maxAbs(after.epistemic_variance, want.epistemic_variance), 0.0);
  EXPECT_EQ(maxAbs(after.aleatoric_variance, want.aleatoric_variance), 0.0);
  // Propagation builds its propagator from the weights: rebuilt after a swap too.
  est.setUncertaintyMode(UncertaintyMode::kPropagation);
  fresh.setUncertaintyMode(UncertaintyMode::kPropagation);
  EXPECT_EQ(maxAbs(est.estimate(l, r).epistemic_variance, fresh.estimate(l, r).epistemic_variance),
            0.0);
  swapped->replaceWeights(stateOf(loadNetwork("random:probabilistic:tiny:1")));
  EXPECT_GT(maxAbs(est.estimate(l, r).epistemic_variance, fresh.estimate(l, r).epistemic_variance),
            0.0);
}

TEST(WeightSwap, AStateThatDoesNotFitIsRefusedAndChangesNothing) {
  auto model = StereoModel::load("random:probabilistic:tiny:1");
  SamplerOptions so;
  so.num_samples = 2;
  so.num_workers = 1;
  StereoEstimator est(model, so);
  const auto [l, r] = test::shiftedPair(2);
  const cv::Mat before = est.estimate(l, r).disparity.clone();
  State bad = stateOf(loadNetwork("random:probabilistic:tiny:2"));
  bad.back().second = torch::zeros({3});  // one tensor of another shape, the rest would fit
  EXPECT_THROW(model->replaceWeights(bad), ModelLoadError);
  bad.pop_back();
  EXPECT_THROW(model->replaceWeights(bad), ModelLoadError);  // one tensor missing
  State renamed = stateOf(loadNetwork("random:probabilistic:tiny:2"));
  renamed.front().first = "no_such_tensor";
  EXPECT_THROW(model->replaceWeights(renamed), ModelLoadError);
  EXPECT_EQ(maxAbs(est.estimate(l, r).disparity, before), 0.0);
}

TEST(AdaptationLane, DoesOneUnitOfWorkPerPeriodOfProcessedFrames) {
  OnlineAdaptationOptions o;
  o.crop_width = 64;
  o.crop_height = 32;
  o.guard_every = 2;
  o.round_steps = 100;
  auto adapter = std::make_shared<OnlineAdapter>(loadNetwork("random:probabilistic:tiny:1"), o);
  {
    AdaptationLane lane(adapter, 3, 1);
    for (int i = 0; i < 9; ++i) {
      const auto [l, r] = test::shiftedPair(10 + i);
      adapter->offer(l, r);
      lane.frameProcessed();
    }
    const auto t0 = std::chrono::steady_clock::now();
    while (lane.unitsDone() < 3 && std::chrono::steady_clock::now() - t0 < std::chrono::seconds(60))
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
    EXPECT_EQ(lane.unitsDone(), 3);
    std::this_thread::sleep_for(std::chrono::milliseconds(200));
    EXPECT_EQ(lane.unitsDone(), 3) << "more units than 9 frames / period 3";
    EXPECT_EQ(lane.errors(), 0);
    EXPECT_GT(lane.busyShare(), 0.0);
    EXPECT_LE(lane.busyShare(), 1.0);
    EXPECT_THROW(lane.setPeriod(0), ConfigError);
  }  // the destructor stops and joins the thread
  EXPECT_EQ(adapter->stats().steps, 3);
  EXPECT_EQ(adapter->stats().offered, 9);
  EXPECT_THROW(AdaptationLane(adapter, 0, 1), ConfigError);
}

}  // namespace
}  // namespace bayes_stereo::core
