#include "bayes_stereo/runtime/moment_propagation.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <iostream>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <utility>
#include <vector>

#include "bayes_stereo/runtime/checkpoint.hpp"
#include "bayes_stereo/runtime/error.hpp"
#include "bayes_stereo/runtime/estimator.hpp"
#include "bayes_stereo/runtime/fast_ops.hpp"
#include "bayes_stereo/runtime/image_tensor.hpp"
#include "bayes_stereo/runtime/stereo_model.hpp"
#include "test_support.hpp"

namespace bayes_stereo::core {
namespace {

double pearson(const torch::Tensor& a, const torch::Tensor& b) {
  const auto x = a.flatten().to(torch::kDouble), y = b.flatten().to(torch::kDouble);
  const auto xc = x - x.mean(), yc = y - y.mean();
  return ((xc * yc).sum() / (xc.norm() * yc.norm())).item<double>();
}

// One Bayesian conv with a Gaussian input: the propagated moments are exact under independence,
// so a large Monte-Carlo estimate must agree within its own sampling error.
TEST(MomentPropagation, BayesianConvMatchesMonteCarlo) {
  torch::manual_seed(1);
  const auto m = torch::randn({1, 2, 5, 5});
  const auto v = torch::rand({1, 2, 5, 5}) * 0.5;
  const auto mu = torch::randn({3, 2, 3, 3}) * 0.5;
  const auto sigma = torch::rand({3, 2, 3, 3}) * 0.3 + 0.05;
  const auto p = propagateConv({m, v}, mu, sigma, 1, 1);
  const int t = 20000;
  // T inputs as one batch; the weights are drawn per sample with a grouped conv (T groups).
  const auto x = m + v.sqrt() * torch::randn({t, 2, 5, 5});
  const auto w = mu.unsqueeze(0) + sigma.unsqueeze(0) * torch::randn({t, 3, 2, 3, 3});
  const auto y =
      torch::nn::functional::conv2d(x.reshape({1, t * 2, 5, 5}), w.reshape({t * 3, 2, 3, 3}),
                                    torch::nn::functional::Conv2dFuncOptions().padding(1).groups(t))
          .reshape({t, 3, 5, 5});
  const auto mc_mean = y.mean(0, true), mc_var = y.var(0, false, true);
  // Standard errors: mean sqrt(var/T); variance ~ var sqrt((kurtosis - 1)/T), kurtosis of these
  // products below 9: 4.5 standard errors of each.
  const auto se_mean = (p.var / t).sqrt();
  EXPECT_LT(((mc_mean - p.mean).abs() / se_mean).max().item<double>(), 4.5);
  const double rel_var = ((mc_var - p.var).abs() / p.var).max().item<double>();
  EXPECT_LT(rel_var, 4.5 * std::sqrt(8.0 / t));  // 0.09
  // Without weight noise and input variance it is the plain conv.
  const auto q = propagateConv({m, {}}, mu, {}, 1, 1);
  EXPECT_TRUE(torch::allclose(q.mean, convNd(m, mu, 1, 1)));
  EXPECT_FALSE(q.var.defined());
}

TEST(MomentPropagation, ReluMomentsAreTheRectifiedGaussian) {
  // Hand values: N(0, 1) -> mean 1/sqrt(2 pi), variance 1/2 - 1/(2 pi).
  const auto r = propagateRelu({torch::zeros({1}), torch::ones({1})});
  EXPECT_NEAR(r.mean.item<double>(), 0.3989423, 1e-6);
  EXPECT_NEAR(r.var.item<double>(), 0.5 - 1.0 / (2.0 * M_PI), 1e-6);
  // N(1, 4): a = 0.5, E = 1 Phi(0.5) + 2 phi(0.5) = 0.6914625 + 0.7041307 = 1.3955932;
  // E[x+^2] = (1 + 4) Phi(0.5) + 1 * 2 phi(0.5) = 3.4573125 + 0.7041307 = 4.1614432.
  const auto s = propagateRelu({torch::ones({1}), torch::full({1}, 4.0)});
  EXPECT_NEAR(s.mean.item<double>(), 1.3955932, 1e-5);
  EXPECT_NEAR(s.var.item<double>(), 4.1614432 - 1.3955932 * 1.3955932, 1e-5);
  // Far from zero: the identity (a = +50) and zero (a = -50) without cancellation.
  const auto big =
      propagateRelu({torch::full({2}, 50.0) * torch::tensor({1.0f, -1.0f}), torch::ones({2})});
  EXPECT_NEAR(big.mean[0].item<double>(), 50.0, 1e-4);
  EXPECT_NEAR(big.var[0].item<double>(), 1.0, 1e-4);
  EXPECT_NEAR(big.mean[1].item<double>(), 0.0, 1e-6);
  EXPECT_NEAR(big.var[1].item<double>(), 0.0, 1e-6);
  // Against samples over a range of (m, v).
  torch::manual_seed(2);
  const auto m = torch::linspace(-3, 3, 13), v = torch::linspace(0.1, 3, 13);
  const auto p = propagateRelu({m, v});
  const auto x = torch::relu(m + v.sqrt() * torch::randn({200000, 13}));
  EXPECT_TRUE(torch::allclose(x.mean(0), p.mean, 0.0, 0.02));
  EXPECT_TRUE(torch::allclose(x.var(0, true, false), p.var, 0.0, 0.03));
  // Zero variance: plain ReLU.
  EXPECT_TRUE(torch::equal(propagateRelu({m, {}}).mean, torch::relu(m)));
}

TEST(MomentPropagation, LinearisedReluIsTheChannelShareOfTheVariance) {
  // Hand values: 2 channels at 3 positions; shift +1 / -1; v = -1 is clamped to 0.
  // Shifted means: [0.5, -2, 3] and [-0.5, 1, 0] -> positive shares 1/2, 1/2, 1/2.
  Moments h{torch::tensor({-0.5f, -3.0f, 2.0f, 0.5f, 2.0f, 1.0f}).view({1, 2, 3}),
            torch::tensor({4.0f, -1.0f, 2.0f}).view({1, 1, 3})};
  const auto r = linearisedRelu(h, torch::tensor({1.0f, -1.0f}));
  EXPECT_TRUE(torch::equal(r.mean.flatten(), torch::tensor({0.5f, 0.0f, 3.0f, 0.0f, 1.0f, 0.0f})));
  EXPECT_TRUE(torch::equal(r.var.flatten(), torch::tensor({2.0f, 0.0f, 1.0f})));
  // The fused loop against the tensor ops it replaces: 2D and 3D activations, odd sizes (the
  // loop's chunk edges), with and without a shift, a NaN kept by the ReLU, and a non-contiguous
  // mean (the fallback).
  torch::manual_seed(3);
  for (const auto& shape : std::vector<std::vector<int64_t>>{{2, 5, 37, 29}, {1, 8, 7, 13, 31}}) {
    for (bool with_shift : {true, false}) {
      const auto m = torch::randn(shape);
      m.view(-1)[11] = std::nanf("");
      auto vs = shape;
      vs[1] = 1;
      const auto v = torch::randn(vs);
      const auto shift = with_shift ? torch::randn({shape[1]}) : torch::Tensor();
      std::vector<int64_t> view(shape.size(), 1);
      view[1] = shape[1];
      const auto ms = with_shift ? m + shift.view(view) : m.clone();
      const auto want_var = v.clamp_min(0.0) * (ms > 0).to(torch::kFloat).mean(1, true);
      const auto want_mean = torch::relu(ms);
      const auto got = linearisedRelu({m.clone(), v.clone()}, shift);
      EXPECT_TRUE(torch::allclose(got.mean, want_mean, 0.0, 1e-6, /*equal_nan=*/true));
      EXPECT_TRUE(std::isnan(got.mean.view(-1)[11].item<float>()));
      EXPECT_TRUE(torch::allclose(got.var, want_var, 1e-6, 1e-7));
      // The same values, not contiguous.
      const auto strided = m.transpose(2, 3).contiguous().transpose(2, 3);
      ASSERT_FALSE(strided.is_contiguous());
      const auto slow = linearisedRelu({strided, v.clone()}, shift);
      EXPECT_TRUE(torch::allclose(slow.mean, want_mean, 0.0, 1e-6, true));
      EXPECT_TRUE(torch::allclose(slow.var, want_var, 1e-6, 1e-7));
    }
  }
  EXPECT_THROW(linearisedRelu(h, torch::ones({3})), c10::Error);
}

TEST(MomentPropagation, SoftArgminDeltaMethodMatchesSmallPerturbations) {
  torch::manual_seed(3);
  const auto c = torch::randn({1, 6, 2, 3});
  const auto v = torch::rand({1, 6, 2, 3}) * 1e-4;
  const auto p = propagateSoftArgmin({c, v});
  EXPECT_TRUE(torch::allclose(p.mean, softArgmin(c), 1e-5, 1e-6));
  const auto x = c + v.sqrt() * torch::randn({40000, 6, 2, 3});
  const auto d = softArgmin(x);
  EXPECT_TRUE(torch::allclose(d.var(0, false, true), p.var, 0.05, 1e-9));
}

TEST(MomentPropagation, SoftArgminCorrelatedDeltaMethodMatchesCorrelatedPerturbations) {
  // Small cost perturbations correlated along the levels, Corr(j, k) = exp(-(j - k)^2 / (2 l^2))
  // (l = 1.5 over 6 levels: no truncation): the soft-argmin's variance over 40,000 draws is the
  // correlated delta method's, and not the independent one's.
  torch::manual_seed(6);
  const int64_t n = 6;
  const double l = 1.5;
  const auto c = torch::randn({1, n, 2, 3});
  const auto v = torch::rand({1, n, 2, 3}) * 1e-4 + 1e-5;
  auto r = torch::empty({n, n}, torch::kDouble);
  for (int64_t j = 0; j < n; ++j)
    for (int64_t k = 0; k < n; ++k) r[j][k] = std::exp(-0.5 * (j - k) * (j - k) / (l * l));
  const auto chol = torch::linalg::cholesky(r + 1e-9 * torch::eye(n, torch::kDouble));
  const auto z = torch::matmul(torch::randn({40000, 2, 3, n}, torch::kDouble), chol.t());
  const auto x = c + v.sqrt() * z.permute({0, 3, 1, 2}).to(torch::kFloat);
  const auto mc = softArgmin(x).var(0, false, true);
  const auto p = propagateSoftArgmin({c, v}, l);
  EXPECT_TRUE(torch::allclose(p.mean, softArgmin(c), 1e-5, 1e-6));
  EXPECT_TRUE(torch::allclose(mc, p.var, 0.05, 1e-9)) << mc << p.var;
  const auto independent = propagateSoftArgmin({c, v});
  EXPECT_GT(((independent.var - mc).abs() / mc).max().item<double>(), 0.2);
}

// A tiny GC-Net with non-trivial BatchNorms.
// With `refine` blocks, the refinement's last layer gets non-zero means (fresh, it is zero).
GcNet tinyNet(double sigma, bool hints, int refine = 0) {
  torch::manual_seed(4);
  auto o = ModelOptions::tiny(Variant::kProbabilistic);
  o.hints = hints;
  o.refine_blocks = refine;
  GcNet net(o);
  torch::NoGradGuard ng;
  for (auto& p : net->named_parameters())
    if (p.key() == "refine.out.weight_mu") p.value().normal_(0.0, 0.3);
  for (auto& b : net->named_buffers()) {
    if (b.key().find("running_mean") != std::string::npos) b.value().normal_(0.0, 0.1);
    if (b.key().find("running_var") != std::string::npos) b.value().uniform_(0.5, 1.5);
  }
  for (auto& p : net->named_parameters()) {
    if (p.key().find("_bn.weight") != std::string::npos) p.value().uniform_(0.7, 1.3);
    if (p.key().find("_bn.bias") != std::string::npos) p.value().normal_(0.0, 0.1);
    if (p.key().find("weight_rho") != std::string::npos)
      p.value().fill_(std::log(std::expm1(sigma)));
  }
  net->eval();
  return net;
}

std::pair<torch::Tensor, torch::Tensor> tinyPair() {
  torch::manual_seed(5);
  const auto big = torch::randn({1, 3, 32, 72});
  using torch::indexing::Slice;
  return {big.index({Slice(), Slice(), Slice(), Slice(3, 67)}).contiguous(),
          big.index({Slice(), Slice(), Slice(), Slice(0, 64)}).contiguous()};
}

TEST(MomentPropagation, WithoutWeightNoiseTheMeanIsTheMeanPass) {
  // sigma -> 0: every variance vanishes and the propagated mean is the kMean forward (this pins
  // the topology and the BatchNorm folding).
  for (const auto& [hints, refine] : {std::pair{false, 0}, {true, 0}, {false, 2}, {true, 1}}) {
    auto net = tinyNet(1e-30, hints, refine);
    const auto [l, r] = tinyPair();
    c10::InferenceMode guard;
    SampleContext ctx;
    const auto hint = hints ? torch::full({1, 1, 32, 64}, 3.0f) : torch::Tensor();
    const auto ref = net->forward(l, r, ctx, hint);
    const auto p = MomentPropagator(net).forward(l, r, hint);
    EXPECT_TRUE(torch::allclose(p.mean, ref.disparity, 1e-4, 1e-4))
        << "hints " << hints << " refine " << refine;
    EXPECT_LT(p.var.abs().max().item<double>(), 1e-12);
  }
}

// Pearson of the propagated sigma with a 300-sample MC sigma of the tiny network (sigma 0.02),
// and the ratio of their mean variances.
std::pair<double, double> againstMonteCarlo(bool fast, int refine = 0) {
  auto net = tinyNet(0.02, false, refine);
  const auto [l, r] = tinyPair();
  c10::InferenceMode guard;
  const MomentPropagator prop(net);
  const auto p = fast ? prop.forwardFast(l, r, {}, nullptr) : prop.forward(l, r);
  SampleContext ctx;
  ctx.mode = SampleMode::kSampled;
  ctx.generator = at::make_generator<at::CPUGeneratorImpl>(7);
  std::vector<torch::Tensor> d;
  for (int i = 0; i < 300; ++i) d.push_back(net->forward(l, r, ctx).disparity);
  const auto mc_var = torch::stack(d).var(0, false);
  const double rho = pearson(p.var.sqrt(), mc_var.sqrt());
  const double ratio = (p.var.mean() / mc_var.mean()).item<double>();
  std::cout << (fast ? "fast" : "full") << " (refine " << refine << "): pearson(sigma) " << rho
            << ", mean variance ratio " << ratio << "\n";
  return {rho, ratio};
}

TEST(MomentPropagation, EpistemicVarianceCorrelatesWithMonteCarlo) {
  const auto [rho, ratio] = againstMonteCarlo(false);
  // Measured: Pearson 0.857, ratio 2.64. The absolute level is overestimated: the dropped
  // correlations (left and right features share the tower's weights) are positive and cancel in
  // the cost volume's left-right comparisons (docs/propagation.md).
  EXPECT_GT(rho, 0.8);
  EXPECT_GT(ratio, 1.0);
  EXPECT_LT(ratio, 4.0);
}

TEST(MomentPropagation, FastModeMeanIsTheMeanPassWithTheAleatoricHead) {
  // The channel-mean-field pass keeps the exact means at any sigma: its disparity and log scale
  // are the kMean forward's, and its variance vanishes with sigma.
  for (const auto& [hints, refine] : {std::pair{false, 0}, {true, 0}, {false, 2}, {true, 1}}) {
    auto net = tinyNet(0.02, hints, refine);
    const auto [l, r] = tinyPair();
    c10::InferenceMode guard;
    SampleContext ctx;
    const auto hint = hints ? torch::full({1, 1, 32, 64}, 3.0f) : torch::Tensor();
    const auto ref = net->forward(l, r, ctx, hint);
    torch::Tensor log_scale;
    const auto p = MomentPropagator(net).forwardFast(l, r, hint, &log_scale);
    const std::string what = "hints " + std::to_string(hints) + " refine " + std::to_string(refine);
    EXPECT_TRUE(torch::allclose(p.mean, ref.disparity, 1e-4, 1e-4)) << what;
    ASSERT_TRUE(log_scale.defined());
    EXPECT_TRUE(torch::allclose(log_scale, ref.log_var, 1e-4, 1e-4)) << what;
    EXPECT_GT(p.var.min().item<double>(), 0.0);
    const auto q = MomentPropagator(tinyNet(1e-30, hints, refine)).forwardFast(l, r, hint, nullptr);
    EXPECT_LT(q.var.abs().max().item<double>(), 1e-12) << what;
  }
}

TEST(MomentPropagation, FastModeEpistemicVarianceCorrelatesWithMonteCarlo) {
  const auto [rho, ratio] = againstMonteCarlo(true);
  // Measured: Pearson 0.796, ratio 2.77 (the full propagation: 0.857, 2.64).
  EXPECT_GT(rho, 0.7);
  EXPECT_GT(ratio, 1.0);
  EXPECT_LT(ratio, 4.0);
}

TEST(MomentPropagation, RefinedNetworkVarianceCorrelatesWithMonteCarlo) {
  // The refinement's dilated Bayesian convs and its residual sum, in both modes.
  const auto [rho, ratio] = againstMonteCarlo(false, 2);
  const auto [rho_fast, ratio_fast] = againstMonteCarlo(true, 2);
  EXPECT_GT(rho, 0.7);
  EXPECT_GT(rho_fast, 0.6);
  for (double q : {ratio, ratio_fast}) {
    EXPECT_GT(q, 0.5);
    EXPECT_LT(q, 5.0);
  }
}

TEST(MomentPropagation, EstimatorModeRunsOnePassWithBothVariances) {
  cv::Mat big(32, 72, CV_8UC3);
  cv::RNG rng(5);
  rng.fill(big, cv::RNG::UNIFORM, 0, 255);
  const cv::Mat l = big(cv::Rect(3, 0, 64, 32)).clone(), r = big(cv::Rect(0, 0, 64, 32)).clone();
  auto model = StereoModel::load("random:probabilistic:tiny:3:posterior_sigma_init=0.02");
  SamplerOptions so;
  so.uncertainty_mode = UncertaintyMode::kPropagation;
  StereoEstimator est(model, so);
  const auto e = est.estimate(l, r);
  EXPECT_EQ(e.samples, 1);
  double mn, mx;
  cv::minMaxLoc(e.epistemic_variance, &mn, &mx);
  EXPECT_GE(mn, 0.0);
  EXPECT_GT(mx, 0.0);
  cv::minMaxLoc(e.aleatoric_variance, &mn, &mx);
  EXPECT_GT(mn, 0.0);
  EXPECT_LT(cv::norm(e.variance - e.aleatoric_variance - e.epistemic_variance, cv::NORM_INF), 1e-6);
  // The disparity is the mean-weights pass: equal to a deterministic T=1 prediction of the mean.
  model->prepare(l, r);
  cv::Mat d, a, ep;
  model->propagate(d, a, ep);
  EXPECT_EQ(cv::norm(d - e.disparity, cv::NORM_INF), 0.0);
  EXPECT_EQ(cv::norm(a - e.aleatoric_variance, cv::NORM_INF), 0.0);
  EXPECT_EQ(parseUncertaintyMode("propagation"), UncertaintyMode::kPropagation);
  EXPECT_EQ(uncertaintyModeName(UncertaintyMode::kMonteCarlo), "mc");
  EXPECT_THROW(parseUncertaintyMode("sampling"), ConfigError);
}

TEST(MomentPropagation, LevelCorrelationAndVarianceScaleAreCheckpointMetadataThatReachThePass) {
  const auto dir = std::filesystem::temp_directory_path() / "bayes_stereo_level_correlation";
  std::filesystem::create_directories(dir);
  auto net = tinyNet(0.05, false);
  CheckpointMeta meta;
  meta.name = "lc";
  meta.propagation_level_correlation = 3.5;
  meta.propagation_variance_scale = 2.5;
  const std::string path = (dir / "lc.pt").string();
  saveCheckpoint(path, net, meta);
  EXPECT_DOUBLE_EQ(loadCheckpoint(path).meta.propagation_level_correlation, 3.5);
  EXPECT_DOUBLE_EQ(loadCheckpoint(path).meta.propagation_variance_scale, 2.5);
  // Older files (no key) get the default; values outside [0, 1000] are refused.
  const std::vector<std::pair<std::string, double>> bad{{"propagation_level_correlation", -1.0},
                                                        {"propagation_level_correlation", 1001.0},
                                                        {"propagation_variance_scale", 0.0},
                                                        {"propagation_variance_scale", -2.0},
                                                        {"propagation_variance_scale", 2e6}};
  const std::string old = (dir / "old.pt").string();
  test::saveCheckpointWithMeta(old, net, nlohmann::json::object());
  EXPECT_DOUBLE_EQ(loadCheckpoint(old).meta.propagation_level_correlation,
                   kDefaultPropagationLevelCorrelation);
  EXPECT_DOUBLE_EQ(loadCheckpoint(old).meta.propagation_variance_scale,
                   kDefaultPropagationVarianceScale);
  for (size_t i = 0; i < bad.size(); ++i) {
    const std::string p = (dir / ("bad" + std::to_string(i) + ".pt")).string();
    test::saveCheckpointWithMeta(p, net, {{bad[i].first, bad[i].second}});
    EXPECT_THROW(loadCheckpoint(p), ModelLoadError) << bad[i].first << " " << bad[i].second;
  }
  // StereoModel::propagate uses the stored values (the variance times the scale), and the setters
  // replace them.
  cv::Mat left(32, 64, CV_8UC3), right(32, 64, CV_8UC3);
  cv::randu(left, 0, 255);
  cv::randu(right, 0, 255);
  auto model = StereoModel::load(path);
  model->prepare(left, right);
  const int64_t m = model->options().sizeMultiple();
  const auto lt = imageToTensor(left, m), rt = imageToTensor(right, m);
  auto epistemicAt = [&](double level_correlation) {
    c10::InferenceMode guard;
    const auto t = MomentPropagator(net).forwardFast(lt, rt, {}, nullptr, level_correlation);
    return cv::Mat(32, 64, CV_32FC1, t.var.contiguous().data_ptr<float>()).clone();
  };
  cv::Mat d, a, e;
  model->propagate(d, a, e);
  const cv::Mat at35 = epistemicAt(3.5), at0 = epistemicAt(0.0);
  EXPECT_LT(cv::norm(e - 2.5 * at35, cv::NORM_INF), 1e-6 * cv::norm(at35, cv::NORM_INF));
  EXPECT_GT(cv::norm(at0 - at35, cv::NORM_INF), 0.01 * cv::norm(at35, cv::NORM_INF));
  model->setPropagationLevelCorrelation(0.0);
  model->setPropagationVarianceScale(1.0);
  model->propagate(d, a, e);
  EXPECT_LT(cv::norm(e - at0, cv::NORM_INF), 1e-6 * cv::norm(at0, cv::NORM_INF));
  EXPECT_THROW(model->setPropagationLevelCorrelation(-1.0), ConfigError);
  EXPECT_THROW(model->setPropagationLevelCorrelation(std::nan("")), ConfigError);
  EXPECT_THROW(model->setPropagationVarianceScale(0.0), ConfigError);
  EXPECT_THROW(model->setPropagationVarianceScale(std::nan("")), ConfigError);
  std::filesystem::remove_all(dir);
}

class NoPropagation : public SampleSource {
 public:
  void prepare(const cv::Mat&, const cv::Mat&) override {}
  void predict(const SampleDraw&, cv::Mat&, cv::Mat&) const override {}
  bool stochastic() const override { return true; }
};

TEST(MomentPropagation, SourcesWithoutItAreRejected) {
  SamplerOptions so;
  so.uncertainty_mode = UncertaintyMode::kPropagation;
  EXPECT_THROW(StereoEstimator(std::make_shared<NoPropagation>(), so), ConfigError);
  StereoEstimator est(std::make_shared<NoPropagation>(), SamplerOptions{});
  EXPECT_THROW(est.setUncertaintyMode(UncertaintyMode::kPropagation), ConfigError);
}

}  // namespace
}  // namespace bayes_stereo::core
