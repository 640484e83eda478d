// Online self-supervised adaptation: the screen of unlearnable streams, the guard, publication,
// save/resume and reset, on the tiny preset (D = 16) and 128x64 toy frames.
#include "bayes_stereo/runtime/online_adapter.hpp"

#include <gtest/gtest.h>

#include <filesystem>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "bayes_stereo/runtime/error.hpp"
#include "test_support.hpp"

namespace bayes_stereo::core {
namespace {

namespace fs = std::filesystem;

OnlineAdaptationOptions toyOptions() {
  OnlineAdaptationOptions o;
  o.crop_width = 64;
  o.crop_height = 32;
  o.ring_frames = 4;
  o.guard_frames = 2;
  o.guard_every = 2;
  o.round_steps = 2;
  o.learning_rate = 1e-4;
  return o;
}

LoadedNetwork tinyNetwork() { return randomNetwork("random:probabilistic:tiny:1"); }

/// max |a - b| over two published states (same names, same order).
double maxDifference(const PublishedWeights& a, const PublishedWeights& b) {
  EXPECT_EQ(a.state.size(), b.state.size());
  double worst = 0.0;
  for (std::size_t i = 0; i < std::min(a.state.size(), b.state.size()); ++i) {
    EXPECT_EQ(a.state[i].first, b.state[i].first);
    worst = std::max(worst,
                     (a.state[i].second.to(torch::kDouble) - b.state[i].second.to(torch::kDouble))
                         .abs()
                         .max()
                         .item<double>());
  }
  return worst;
}

TEST(OnlineAdaptationOptions, RejectsValuesOutsideTheirRange) {
  OnlineAdaptationOptions o;
  EXPECT_NO_THROW(o.validate());
  o.guard_every = 1;  // every frame held back: nothing left to learn from
  EXPECT_THROW(o.validate(), ConfigError);
  o = OnlineAdaptationOptions();
  o.photometric_weight = 0.0;
  o.proxy_weight = 0.0;
  EXPECT_THROW(o.validate(), ConfigError);
  o = OnlineAdaptationOptions();
  o.learning_rate = std::nan("");
  EXPECT_THROW(o.validate(), ConfigError);
  // A crop that is not a multiple of the architecture's 16 px.
  o = toyOptions();
  o.crop_width = 40;
  EXPECT_THROW(OnlineAdapter(tinyNetwork(), o), ConfigError);
}

TEST(FrameScreen, AcceptsARectifiedPairAndRefusesTheUnlearnableStreams) {
  const auto o = toyOptions();
  const auto [l, r] = test::shiftedPair(1);
  const FrameScreen good = screenFrame(l, r, {}, {}, 16, o);
  EXPECT_EQ(good.verdict, FrameVerdict::kAccepted) << frameVerdictName(good.verdict);
  EXPECT_GT(good.hint_density, 0.3);
  EXPECT_LT(good.match_residual, 0.25);
  RecordProperty("match_residual_rectified", std::to_string(good.match_residual));
  EXPECT_LT(good.swapped_density, good.hint_density);
  // SGBM's checked pixels sit at the true disparity, 4 px.
  cv::Mat on = good.hints > 0.0f;
  EXPECT_NEAR(cv::mean(good.hints, on)[0], 4.0, 0.5);
  // Left and right swapped.
  const FrameScreen swapped = screenFrame(r, l, {}, {}, 16, o);
  EXPECT_EQ(swapped.verdict, FrameVerdict::kSwappedViews) << frameVerdictName(swapped.verdict);
  // One camera black.
  EXPECT_EQ(screenFrame(l, cv::Mat::zeros(l.size(), l.type()), {}, {}, 16, o).verdict,
            FrameVerdict::kFlatView);
  // The right view frozen at the previous frame's while the left moves on.
  const auto [l2, r2] = test::shiftedPair(2);
  EXPECT_EQ(screenFrame(l2, r, l, r, 16, o).verdict, FrameVerdict::kFrozenView);
  // A static scene (neither view changed) is not frozen.
  EXPECT_EQ(screenFrame(l, r, l, r, 16, o).verdict, FrameVerdict::kAccepted);
  // Two unrelated views.
  const FrameScreen unrelated = screenFrame(l, r2, {}, {}, 16, o);
  EXPECT_EQ(unrelated.verdict, FrameVerdict::kUnmatched)
      << unrelated.hint_density << " " << unrelated.swapped_density << " "
      << unrelated.match_residual;
  EXPECT_GT(unrelated.match_residual, 0.5);
  RecordProperty("match_residual_unrelated", std::to_string(unrelated.match_residual));
  EXPECT_THROW(screenFrame(l, r(cv::Rect(0, 0, 64, 64)), {}, {}, 16, o), InputError);
}

TEST(FrameScreen, RefusesTwoScenesOfOneRigAsAPair) {
  // Real views at the network's input size of the node's budget (scale 0.67): a scene's own
  // pair is accepted; another scene's left view with it's right view (a frozen right camera) is
  // not a pair.
  const std::string mb = test::sharedData() + "/middlebury_v2/";
  auto view = [&](const std::string& scene, const char* file) {
    cv::Mat m = cv::imread(mb + scene + "/" + file, cv::IMREAD_COLOR);
    EXPECT_FALSE(m.empty()) << scene << "/" << file;
    cv::resize(m, m, cv::Size(310, 248), 0, 0, cv::INTER_AREA);
    return m;
  };
  const auto o = OnlineAdaptationOptions();
  const cv::Mat art_right = view("Art", "view5.png");
  const FrameScreen own = screenFrame(view("Art", "view1.png"), art_right, {}, {}, 96, o);
  EXPECT_EQ(own.verdict, FrameVerdict::kAccepted) << frameVerdictName(own.verdict);
  for (const char* other : {"Books", "Dolls"}) {
    const FrameScreen f = screenFrame(view(other, "view1.png"), art_right, {}, {}, 96, o);
    RecordProperty(std::string("residual_") + other, std::to_string(f.match_residual));
    RecordProperty(std::string("density_") + other, std::to_string(f.hint_density));
    EXPECT_NE(f.verdict, FrameVerdict::kAccepted)
        << other << ": residual " << f.match_residual << ", density " << f.hint_density;
  }
  RecordProperty("residual_Art", std::to_string(own.match_residual));
  RecordProperty("density_Art", std::to_string(own.hint_density));
}

TEST(OnlineAdapter, RefusesASwappedViewStreamAndKeepsTheShippedWeights) {
  OnlineAdapter a(tinyNetwork(), toyOptions());
  const auto shipped = a.published();
  for (int i = 0; i < 12; ++i) {
    const auto [l, r] = test::shiftedPair(10 + i);
    a.offer(r, l);  // left and right swapped
    EXPECT_FALSE(a.work()) << "frame " << i << " was learnt from";
  }
  const auto st = a.stats();
  EXPECT_EQ(st.offered, 12);
  EXPECT_EQ(st.refused_swapped, 12);
  EXPECT_EQ(st.steps, 0);
  EXPECT_EQ(a.published()->version, 0);
  EXPECT_EQ(a.published().get(), shipped.get());
}

TEST(OnlineAdapter, RollsBackWhenTheCandidateDoesWorse) {
  // The steps learn from frames of disparity 12 px (the 1st, 3rd, ... accepted frame) while the
  // guard holds back frames of 4 px (the 2nd, 4th, ...): what the steps learn makes the held-back
  // frames worse, so every round rolls back and the shipped weights stay in use.
  auto o = toyOptions();
  o.learning_rate = 1e-3;
  OnlineAdapter a(tinyNetwork(), o);
  const auto shipped = a.published();
  for (int i = 0; i < 12; ++i) {
    const auto [l, r] = test::shiftedPair(20 + i, i % 2 == 0 ? 12 : 4);
    a.offer(l, r);
    a.work();
  }
  const auto st = a.stats();
  EXPECT_EQ(st.accepted, 12);
  ASSERT_GE(st.rounds, 3);
  EXPECT_EQ(st.rollbacks, st.rounds) << "guard: in use " << st.last_guard.in_use.sgbm_error
                                     << " px, candidate " << st.last_guard.candidate.sgbm_error;
  EXPECT_EQ(st.swaps, 0);
  EXPECT_TRUE(st.last_guard.candidate.sgbm_error > st.last_guard.in_use.sgbm_error ||
              st.last_guard.candidate.photometric > st.last_guard.in_use.photometric);
  EXPECT_EQ(a.published().get(), shipped.get());
}

TEST(OnlineAdapter, PublishesOnlyBetweenRoundsAndNeverChangesAPublishedState) {
  // A guard that lets every candidate through: every round publishes a new version, and a state
  // once published stays as it was while the adaptation goes on.
  auto o = toyOptions();
  o.guard_tolerance = 1e9;
  OnlineAdapter a(tinyNetwork(), o);
  std::vector<std::shared_ptr<const PublishedWeights>> seen{a.published()};
  std::vector<PublishedWeights> copies;
  auto deepCopy = [](const PublishedWeights& w) {
    PublishedWeights c{w.version, {}};
    for (const auto& [n, t] : w.state) c.state.emplace_back(n, t.clone());
    return c;
  };
  copies.push_back(deepCopy(*seen.back()));
  for (int i = 0; i < 8; ++i) {
    const auto [l, r] = test::shiftedPair(30 + i);
    a.offer(l, r);
    a.work();
    const long long steps = a.stats().steps;
    // A new version appears exactly when a round of round_steps steps ended.
    if (a.published() != seen.back()) {
      EXPECT_EQ(steps % o.round_steps, 0) << "published after step " << steps;
      seen.push_back(a.published());
      copies.push_back(deepCopy(*seen.back()));
    }
  }
  ASSERT_GE(seen.size(), 3u);
  EXPECT_EQ(a.stats().swaps, static_cast<long long>(seen.size()) - 1);
  for (std::size_t i = 0; i < seen.size(); ++i) {
    EXPECT_EQ(seen[i]->version, static_cast<long long>(i));
    EXPECT_EQ(maxDifference(*seen[i], copies[i]), 0.0) << "version " << i << " changed";
    if (i > 0) {
      EXPECT_GT(maxDifference(*seen[i], *seen[i - 1]), 0.0) << "version " << i;
    }
  }
}

/// The published state's entries whose name contains `part`, flattened into one tensor.
torch::Tensor entries(const PublishedWeights& w, const std::string& part) {
  std::vector<torch::Tensor> out;
  for (const auto& [n, t] : w.state)
    if (n.find(part) != std::string::npos) out.push_back(t.flatten().to(torch::kDouble));
  return out.empty() ? torch::zeros({0}, torch::kDouble) : torch::cat(out);
}

TEST(OnlineAdapter, FrozenBatchNormKeepsTheShippedRunningStatistics) {
  // With freeze_batch_norm the steps learn every weight (BN's scale and shift too) but leave the
  // running statistics as shipped; without it one rig's crops move them.
  for (const bool freeze : {true, false}) {
    auto o = toyOptions();
    o.guard_tolerance = 1e9;  // every round publishes
    o.freeze_batch_norm = freeze;
    OnlineAdapter a(tinyNetwork(), o);
    const auto shipped = a.published();
    for (int i = 0; i < 8; ++i) {
      const auto [l, r] = test::shiftedPair(90 + i);
      a.offer(l, r);
      a.work();
    }
    ASSERT_GE(a.published()->version, 1) << "freeze " << freeze;
    const auto& now = *a.published();
    const double moved_stats =
        (entries(now, "running_") - entries(*shipped, "running_")).abs().max().item<double>();
    const double moved_weights =
        (entries(now, "weight") - entries(*shipped, "weight")).abs().max().item<double>();
    ASSERT_GT(entries(now, "running_").numel(), 0) << "the tiny model has batch norms";
    EXPECT_GT(moved_weights, 0.0) << "freeze " << freeze;
    if (freeze) {
      EXPECT_EQ(moved_stats, 0.0);
    } else {
      EXPECT_GT(moved_stats, 1e-4);
    }
  }
}

TEST(OnlineAdapter, AnchorsTheKlToTheShippedPosterior) {
  // The first step runs at the shipped weights, where KL(q || q_shipped) = 0: its loss is the
  // prior-KL run's less exactly KL(q || prior) / kl_denominator, the same crop and noise.
  const LoadedNetwork net = tinyNetwork();
  double loss[2] = {0.0, 0.0};
  for (const bool anchor : {true, false}) {
    auto o = toyOptions();
    o.anchor_to_shipped = anchor;
    OnlineAdapter a(net, o);
    for (int i = 0; a.stats().steps == 0 && i < 8; ++i) {
      const auto [l, r] = test::shiftedPair(120 + i);
      a.offer(l, r);
      a.work();
    }
    ASSERT_EQ(a.stats().steps, 1) << "anchor " << anchor;
    loss[anchor ? 0 : 1] = a.stats().last_loss;
  }
  const double prior_kl = net.net->kl().item<double>() / toyOptions().kl_denominator;
  ASSERT_GT(prior_kl, 1e-5);
  EXPECT_NEAR(loss[1] - loss[0], prior_kl, 1e-3 * prior_kl + 1e-6);
}

TEST(OnlineAdapter, LearnsThePredictedScaleFromTheProxy) {
  // The proxy term is the Laplace NLL of SGBM's checked disparities under the predicted scale
  // (as adapt's): on a clean 4 px stream the guard's NLL of the held-back frames falls round
  // after round, and the guard reports it for both weights.
  auto o = toyOptions();
  o.guard_tolerance = 1e9;  // every round publishes: the NLL is followed, not gated
  o.photometric_weight = 0.0;
  o.learning_rate = 1e-3;
  OnlineAdapter a(tinyNetwork(), o);
  double first = 0.0;
  for (int i = 0; i < 24; ++i) {
    const auto [l, r] = test::shiftedPair(60 + i);
    a.offer(l, r);
    a.work();
    if (first == 0.0 && a.stats().rounds == 1) first = a.stats().last_guard.in_use.sgbm_nll;
  }
  const auto st = a.stats();
  ASSERT_GE(st.rounds, 4);
  ASSERT_NE(first, 0.0) << "no NLL: the tiny probabilistic model has an aleatoric head";
  RecordProperty("nll_shipped", std::to_string(first));
  RecordProperty("nll_adapted", std::to_string(st.last_guard.candidate.sgbm_nll));
  EXPECT_LT(st.last_guard.candidate.sgbm_nll, first - 0.1)
      << "NLL of the shipped weights " << first << ", after " << st.steps << " steps "
      << st.last_guard.candidate.sgbm_nll;
}

class OnlineAdapterFiles : public test::TempDirTest {
 protected:
  OnlineAdapterFiles() : TempDirTest("bayes_online") {}
};

TEST_F(OnlineAdapterFiles, SaveAndResumeRoundTripBitForBitAndResetRestoresTheShippedWeights) {
  auto o = toyOptions();
  o.guard_tolerance = 1e9;  // every round publishes
  OnlineAdapter a(tinyNetwork(), o);
  const PublishedWeights shipped = *a.published();
  for (int i = 0; i < 6; ++i) {
    const auto [l, r] = test::shiftedPair(40 + i);
    a.offer(l, r);
    a.work();
  }
  ASSERT_GE(a.stats().swaps, 1);
  const auto adapted = a.published();
  ASSERT_GT(maxDifference(*adapted, shipped), 0.0);
  a.save(p("adapted.pt"));
  EXPECT_FALSE(fs::exists(p("adapted.pt.tmp")));
  const auto meta = loadCheckpoint(p("adapted.pt")).meta;
  EXPECT_NE(meta.training.find("adapted online (no ground truth) from"), std::string::npos)
      << meta.training;
  EXPECT_GT(meta.steps, 0);

  OnlineAdapter b(tinyNetwork(), o);
  b.resume(p("adapted.pt"));
  EXPECT_EQ(maxDifference(*b.published(), *adapted), 0.0);
  EXPECT_EQ(b.published()->version, 1);
  // A checkpoint of another architecture is refused and changes nothing.
  LoadedNetwork other = randomNetwork("random:gcnet:tiny:1");
  saveCheckpoint(p("other.pt"), other.net, other.meta);
  EXPECT_THROW(b.resume(p("other.pt")), ModelLoadError);
  EXPECT_EQ(maxDifference(*b.published(), *adapted), 0.0);

  a.reset();
  EXPECT_EQ(maxDifference(*a.published(), shipped), 0.0);
  EXPECT_GT(a.published()->version, adapted->version);
  EXPECT_EQ(a.stats().resets, 1);
}

TEST(OnlineAdapter, RefusesAFrameOfTwoSizes) {
  OnlineAdapter a(tinyNetwork(), toyOptions());
  const auto [l, r] = test::shiftedPair(1);
  EXPECT_THROW(a.offer(l, r(cv::Rect(0, 0, 64, 64)).clone()), InputError);
  EXPECT_THROW(a.offer(cv::Mat(), cv::Mat()), InputError);
  EXPECT_EQ(a.stats().offered, 0);
}

}  // namespace
}  // namespace bayes_stereo::core
