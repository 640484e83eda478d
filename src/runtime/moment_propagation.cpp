#include "bayes_stereo/runtime/moment_propagation.hpp"

#include <algorithm>
#include <cmath>
#include <utility>

#include "bayes_stereo/runtime/fast_ops.hpp"
#include "bayes_stereo/runtime/stage_profile.hpp"
#include "bayes_stereo/runtime/volume_conv.hpp"

namespace bayes_stereo::core {

namespace F = torch::nn::functional;

namespace {
constexpr double kInvSqrt2 = 0.70710678118654752440;
constexpr double kInvSqrt2Pi = 0.39894228040143267794;

// Per-channel view for [C] -> [1,C,1,...] against an activation of `dims` spatial dims.
torch::Tensor channelView(const torch::Tensor& t, int64_t dims) {
  std::vector<int64_t> shape{1, t.size(0)};
  for (int64_t i = 0; i < dims; ++i) shape.push_back(1);
  return t.view(shape);
}

template <class M>
std::shared_ptr<M> child(const torch::nn::Module& net, const std::string& name) {
  for (const auto& item : net.named_modules("", false)) {
    if (item.key() == name) {
      auto m = std::dynamic_pointer_cast<M>(item.value());
      TORCH_CHECK(m, "MomentPropagator: module '", name, "' has an unexpected type");
      return m;
    }
  }
  TORCH_CHECK(false, "MomentPropagator: the network has no module '", name, "'");
  return nullptr;
}
}  // namespace

Moments propagateConv(const Moments& x, const torch::Tensor& mu, const torch::Tensor& sigma,
                      int64_t stride, int64_t padding, int64_t dilation) {
  Moments y;
  y.mean = convNd(x.mean, mu, stride, padding, dilation);
  const bool bayes = sigma.defined();
  if (!bayes && !x.var.defined()) return y;
  const auto mm = bayes ? mu * mu + sigma * sigma : mu * mu;
  if (x.var.defined()) y.var = convNd(x.var, mm, stride, padding, dilation);
  if (bayes) {
    auto t = convNd(x.mean * x.mean, sigma * sigma, stride, padding, dilation);
    y.var = y.var.defined() ? y.var + t : t;
  }
  return y;
}

Moments propagateRelu(const Moments& x) {
  if (!x.var.defined()) return {torch::relu(x.mean), {}};
  const auto v = x.var.clamp_min(0.0);
  const auto s = v.sqrt().clamp_min(1e-12);
  const auto a = x.mean / s;
  const auto pdf = torch::exp(-0.5 * a * a) * kInvSqrt2Pi;
  const auto cdf = 0.5 * torch::erfc(-a * kInvSqrt2);  // Phi(a)
  const auto q = 0.5 * torch::erfc(a * kInvSqrt2);     // 1 - Phi(a), without cancellation
  Moments y;
  y.mean = x.mean * cdf + s * pdf;
  // Var / v = a^2 Phi Q + Phi + a phi (Q - Phi) - phi^2 (= E[x+^2]/v - (E[x+]/s)^2 rearranged).
  const auto h = a * a * cdf * q + cdf + a * pdf * (q - cdf) - pdf * pdf;
  y.var = (v * h).clamp_min(0.0);
  return y;
}

Moments propagateSoftArgmin(const Moments& cost, double level_correlation, int64_t window) {
  // d = sum_k k p_k, dd/dc_j = -p_j (j - d): first-order (delta-method) variance, the levels'
  // perturbations correlated over level_correlation levels (0: independent; softArgminMoments).
  // Levels outside the window have p_k = 0: neither the mean nor the variance reads them.
  auto [mean, var] = windowedSoftArgminMoments(cost.mean, cost.var, window, level_correlation);
  Moments d{mean, var};
  if (!d.var.defined()) d.var = torch::zeros_like(d.mean);
  return d;
}

void MomentPropagator::foldWeights(Layer& l, const torch::Tensor& w, const torch::Tensor& sigma,
                                   int64_t out_dim,
                                   const std::shared_ptr<torch::nn::Module>& bn_module) {
  // Folds an eval-mode BatchNorm y = a x + b into the layer's weights (a per output channel).
  torch::Tensor a;
  if (bn_module) {
    torch::Tensor rm, rv, g, b;
    double eps = 1e-5;
    if (auto bn = std::dynamic_pointer_cast<torch::nn::BatchNorm2dImpl>(bn_module)) {
      rm = bn->running_mean, rv = bn->running_var, g = bn->weight, b = bn->bias;
      eps = bn->options.eps();
    } else if (auto bn3 = std::dynamic_pointer_cast<torch::nn::BatchNorm3dImpl>(bn_module)) {
      rm = bn3->running_mean, rv = bn3->running_var, g = bn3->weight, b = bn3->bias;
      eps = bn3->options.eps();
    } else {
      TORCH_CHECK(false, "MomentPropagator: expected a BatchNorm module");
    }
    a = g / (rv + eps).sqrt();
    l.shift = (b - rm * a).contiguous();
  }
  std::vector<int64_t> shape(w.dim(), 1);
  auto scale = [&](const torch::Tensor& t, bool squared) {
    if (!a.defined()) return t.contiguous();
    shape[out_dim] = a.size(0);
    const auto s = a.view(shape);
    return (squared ? t * s * s : t * s).contiguous();
  };
  l.w_mean = scale(w, false);
  l.w_mm = scale(sigma.defined() ? w * w + sigma * sigma : w * w, true);
  if (sigma.defined()) {
    l.w_ss = scale(sigma * sigma, true);
    l.w_cat = torch::cat({l.w_mm, l.w_ss}, 1).contiguous();
  }
}

MomentPropagator::Layer MomentPropagator::convLayer(const torch::nn::Module& root,
                                                    const std::string& name, const std::string& bn,
                                                    bool relu) {
  auto c = child<BayesConvImpl>(root, name);
  Layer l;
  l.stride = c->stride();
  l.padding = c->padding();
  l.dilation = c->dilation();
  l.relu = relu;
  const auto sigma = c->bayesian() ? c->sigma().detach() : torch::Tensor();
  foldWeights(l, c->weightMean().detach(), sigma, 0,
              bn.empty() ? nullptr : child<torch::nn::Module>(root, bn));
  // Channel mean field: mean over the output channels, the input variance shared by all inputs.
  const auto wv = l.w_mm.mean(0, true).sum(1, true);
  l.w_fast = (l.w_ss.defined() ? torch::cat({wv, l.w_ss.mean(0, true)}, 1) : wv).contiguous();
  return l;
}

MomentPropagator::Layer MomentPropagator::deconvLayer(const torch::nn::Module& root,
                                                      const std::string& name,
                                                      const std::string& bn, bool relu) {
  auto d = child<Deconv3dImpl>(root, name);
  Layer l;
  l.transposed = true;
  l.relu = relu;
  foldWeights(l, d->named_parameters(false)["weight"].detach(), {}, 1,
              bn.empty() ? nullptr : child<torch::nn::Module>(root, bn));
  l.w_fast = l.w_mm.mean(1, true).sum(0, true).contiguous();  // [1, 1, 3, 3, 3]
  return l;
}

MomentPropagator::MomentPropagator(const GcNet& net) : options_(net->options()) {
  torch::NoGradGuard no_grad;
  const torch::nn::Module& root = *net;
  for (int scale = 1, i = 0; scale < options_.cost_volume_scale; scale *= 2, ++i) {
    const std::string n = "features.down" + std::to_string(i);
    down_.push_back(convLayer(root, n, n + "_bn", true));
  }
  for (int i = 0; i < 2 * options_.residual_blocks; ++i) {
    const std::string n = "features.res" + std::to_string(i);
    res_.push_back(convLayer(root, n, n + "_bn", true));
  }
  out_ = convLayer(root, "features.out", "", false);
  const int L = options_.hourglass_levels;
  for (int l = 0; l <= L; ++l) {
    const std::string p = "volume" + std::to_string(l);
    if (l > 0) volume_.push_back(convLayer(root, p + "_down", p + "_down_bn", true));
    volume_.push_back(convLayer(root, p + "_a", p + "_a_bn", true));
    volume_.push_back(convLayer(root, p + "_b", p + "_b_bn", true));
  }
  for (int l = L - 1; l >= 0; --l) {
    const std::string p = "up" + std::to_string(l);
    up_.push_back(deconvLayer(root, p, p + "_bn", true));
  }
  head_ = deconvLayer(root, "head", "", false);
  TORCH_INTERNAL_ASSERT(!head_.shift.defined(), "the head's moments are formed without a shift");
  // The head's variance is needed for its cost channel (0) only, not averaged with the log scale.
  head_.w_fast = head_.w_mm.narrow(1, 0, 1).sum(0, true).contiguous();
  if (options_.refine_blocks > 0) {
    refine_.push_back(convLayer(root, "refine.first", "", true));
    for (int i = 0; i < 2 * options_.refine_blocks; ++i)
      refine_.push_back(convLayer(root, "refine.res" + std::to_string(i), "", true));
    // One output channel (the disparity residual): the channel mean field's variance weights
    // are exact for it, so it needs no special case like the head's.
    refine_.push_back(convLayer(root, "refine.out", "", false));
  }
}

Moments MomentPropagator::apply(const Layer& l, const Moments& x) const {
  Moments y;
  if (l.transposed) {
    // Deterministic weights: Var = convT(v, W^2).
    y.mean = convTranspose3dS2(x.mean, l.w_mean);
    if (x.var.defined()) y.var = convTranspose3dS2(x.var, l.w_mm);
  } else {
    y.mean = convNd(x.mean, l.w_mean, l.stride, l.padding, l.dilation);
    if (x.var.defined() && l.w_cat.defined()) {
      // conv(v, mu^2 + sigma^2) + conv(m^2, sigma^2) as one conv over [v, m^2].
      y.var =
          convNd(torch::cat({x.var, x.mean * x.mean}, 1), l.w_cat, l.stride, l.padding, l.dilation);
    } else if (x.var.defined()) {
      y.var = convNd(x.var, l.w_mm, l.stride, l.padding, l.dilation);
    } else if (l.w_ss.defined()) {
      y.var = convNd(x.mean * x.mean, l.w_ss, l.stride, l.padding, l.dilation);
    }
  }
  if (l.shift.defined()) y.mean.add_(channelView(l.shift, y.mean.dim() - 2));
  if (y.var.defined()) y.var.clamp_min_(0.0);
  return l.relu ? propagateRelu(y) : y;
}

Moments MomentPropagator::applyFast(const Layer& l, const Moments& x) const {
  Moments y;
  if (l.transposed) {
    y.mean = convTranspose3dS2(x.mean, l.w_mean);
    if (x.var.defined()) y.var = convTranspose3dS2(x.var, l.w_fast);
  } else {
    y.mean = convNd(x.mean, l.w_mean, l.stride, l.padding, l.dilation);
    if (l.w_ss.defined()) {
      // One single-output conv over [v, m^2]: the propagated and the injected variance.
      y.var = x.var.defined() ? convNd(torch::cat({x.var, x.mean * x.mean}, 1), l.w_fast, l.stride,
                                       l.padding, l.dilation)
                              : convNd(x.mean * x.mean, l.w_fast.narrow(1, 1, x.mean.size(1)),
                                       l.stride, l.padding, l.dilation);
    } else if (x.var.defined()) {
      y.var = convNd(x.var, l.w_fast, l.stride, l.padding, l.dilation);
    }
  }
  return finishFast(l, std::move(y));
}

Moments MomentPropagator::applyLayer(const Layer& l, const Moments& x, bool fast) const {
  return fast ? applyFast(l, x) : apply(l, x);
}

namespace {
// linearisedRelu's loop over positions [begin, end) of one batch element: m [C, P] (shifted and
// rectified in place), v [P] (clamped, times the share of channels with m + shift > 0).
__attribute__((target_clones("arch=x86-64-v3", "default"))) void linearisedReluRange(
    float* m, float* v, const float* shift, int64_t c, int64_t p, int64_t begin, int64_t end) {
  constexpr int64_t kChunk = 512;
  float count[kChunk];
  const float inv_c = 1.0f / static_cast<float>(c);
  for (int64_t i0 = begin; i0 < end; i0 += kChunk) {
    const int64_t n = std::min(kChunk, end - i0);
    std::fill(count, count + n, 0.0f);
    for (int64_t ci = 0; ci < c; ++ci) {
      float* __restrict row = m + ci * p + i0;
      const float s = shift ? shift[ci] : 0.0f;
      for (int64_t i = 0; i < n; ++i) {
        const float x = row[i] + s;
        count[i] += static_cast<float>(x > 0.0f);
        row[i] = std::max(x, 0.0f);  // as torch::relu, NaN stays NaN
      }
    }
    float* __restrict vr = v + i0;
    for (int64_t i = 0; i < n; ++i) vr[i] = std::max(vr[i], 0.0f) * (count[i] * inv_c);
  }
}
}  // namespace

Moments linearisedRelu(Moments y, const torch::Tensor& shift) {
  TORCH_CHECK(y.mean.defined() && y.mean.dim() >= 3, "linearisedRelu: mean must be [B,C,...]");
  const int64_t b = y.mean.size(0), c = y.mean.size(1);
  TORCH_CHECK(!shift.defined() || (shift.dim() == 1 && shift.size(0) == c),
              "linearisedRelu: shift must be [", c, "], got ", shift.sizes());
  const int64_t p = c > 0 ? y.mean.numel() / (b * c) : 0;
  const bool fused = y.var.defined() && y.mean.scalar_type() == torch::kFloat &&
                     y.var.scalar_type() == torch::kFloat && y.mean.is_contiguous() &&
                     y.var.is_contiguous() && y.var.numel() == b * p && y.var.size(0) == b &&
                     (!shift.defined() || shift.scalar_type() == torch::kFloat) && c > 0;
  if (!fused) {
    if (shift.defined()) y.mean.add_(channelView(shift, y.mean.dim() - 2));
    if (y.var.defined()) {
      y.var.clamp_min_(0.0);
      y.var = y.var * (y.mean > 0).to(y.var.scalar_type()).mean(1, true);
    }
    y.mean = torch::relu(y.mean);
    return y;
  }
  const auto sh = shift.defined() ? shift.contiguous() : torch::Tensor();
  float* m = y.mean.data_ptr<float>();
  float* v = y.var.data_ptr<float>();
  const float* s = sh.defined() ? sh.data_ptr<float>() : nullptr;
  for (int64_t bi = 0; bi < b; ++bi) {
    at::parallel_for(0, p, 4096, [&](int64_t begin, int64_t end) {
      linearisedReluRange(m + bi * c * p, v + bi * p, s, c, p, begin, end);
    });
  }
  return y;
}

Moments MomentPropagator::finishFast(const Layer& l, Moments y) const {
  // Linearised ReLU: Var relu(x) ~= 1[m > 0] v, averaged over the channels with v.
  if (l.relu) return linearisedRelu(std::move(y), l.shift);
  if (l.shift.defined()) y.mean.add_(channelView(l.shift, y.mean.dim() - 2));
  if (y.var.defined()) y.var.clamp_min_(0.0);
  return y;
}

namespace {
Moments add(const Moments& a, const Moments& b) {
  // Residual and skip sums: the two branches are treated as independent.
  Moments s{a.mean + b.mean, {}};
  if (a.var.defined() && b.var.defined())
    s.var = a.var + b.var;
  else if (a.var.defined())
    s.var = a.var;
  else if (b.var.defined())
    s.var = b.var;
  return s;
}
}  // namespace

Moments MomentPropagator::forward(const torch::Tensor& left, const torch::Tensor& right,
                                  const torch::Tensor& hints, double level_correlation,
                                  int64_t softargmin_window, bool head_resolution) const {
  return run(left, right, hints, false, nullptr, level_correlation, softargmin_window,
             head_resolution);
}

Moments MomentPropagator::forwardFast(const torch::Tensor& left, const torch::Tensor& right,
                                      const torch::Tensor& hints, torch::Tensor* log_scale,
                                      double level_correlation, int64_t softargmin_window,
                                      bool head_resolution) const {
  return run(left, right, hints, true, log_scale, level_correlation, softargmin_window,
             head_resolution);
}

Moments MomentPropagator::refine(const torch::Tensor& left, Moments d, const torch::Tensor& ls,
                                 bool fast) const {
  // As RefinementImpl::forward: the image is deterministic; the disparity input carries its
  // variance, the log scale its mean only (docs/propagation.md). The residual's variance is
  // added to the disparity's as for every residual sum (independent branches); the log scale
  // passes unchanged.
  const int64_t hsi = options_.headScale();
  const auto image = hsi > 1 ? F::avg_pool2d(left, F::AvgPool2dFuncOptions(hsi).stride(hsi)) : left;
  const double k = 1.0 / options_.max_disparity;
  std::vector<torch::Tensor> parts{image, (d.mean * k).unsqueeze(1)};
  if (ls.defined()) parts.push_back(ls.unsqueeze(1));
  Moments r{torch::cat(parts, 1), {}};
  const auto dv = (d.var * (k * k)).unsqueeze(1);
  if (fast) {
    r.var = dv / static_cast<double>(r.mean.size(1));  // the mean over the input channels
  } else {
    std::vector<torch::Tensor> vparts{torch::zeros_like(image), dv};
    if (ls.defined()) vparts.push_back(torch::zeros_like(dv));
    r.var = torch::cat(vparts, 1);
  }
  r = applyLayer(refine_.front(), r, fast);
  for (size_t i = 1; i + 2 < refine_.size(); i += 2) {
    auto y = applyLayer(refine_[i], r, fast);
    y = applyLayer(refine_[i + 1], y, fast);
    r = add(r, y);
  }
  const auto res = applyLayer(refine_.back(), r, fast);
  d.mean = d.mean + res.mean.select(1, 0);
  if (res.var.defined()) d.var = d.var + res.var.select(1, 0);
  return d;
}

namespace {
// The 3D network's input moments (the tower's output x: both views as one batch).
struct VolumeMoments {
  Moments vol;  // the volume's moments; vol.mean undefined when split
  // Split only: the volume's feature channels as 2D features and modulation (f and g, f^2 and
  // g^2, g as costVolumeModulation() for costVolumeConv3d), and the hint channels and their
  // squares (undefined = all zero).
  torch::Tensor fl, fr, fl_sq, fr_sq, g, g_sq, hint_ch, hint_sq;
};

VolumeMoments volumeMoments(const Moments& x, const torch::Tensor& hints, const ModelOptions& o,
                            int64_t levels, bool fast, bool split) {
  const auto b = x.mean.size(0) / 2;
  VolumeMoments r;
  Moments& vol = r.vol;
  vol.var = GcNetImpl::costVolume(x.var.narrow(0, 0, b), x.var.narrow(0, b, b), levels);
  // Fast: the channel-mean variance of the volume's 2F feature channels (half left, half right).
  if (fast) vol.var = vol.var.mean(1, true);
  torch::Tensor hv, g;
  const auto shape = std::vector<int64_t>{b, 2, levels, x.mean.size(2), x.mean.size(3)};
  if (o.hints) {
    // As GcNet::forward: Poggi et al.'s modulation g = 1 - v + k G(d) is a deterministic factor
    // (mean * g, variance * g^2); the hint channels are deterministic inputs (zero variance).
    if (hints.defined()) {
      hv = GcNetImpl::hintVolume(hints, o.cost_volume_scale, levels);
      g = GcNetImpl::hintModulation(hv);
      vol.var = vol.var * (g * g);
    } else {
      hv = torch::zeros(shape, x.mean.options());
    }
  }
  const auto fl = x.mean.narrow(0, 0, b), fr = x.mean.narrow(0, b, b);
  if (split) {
    // One pass, no gradient: the two convs that read the volume take its 2F feature channels
    // (times g) and their squares (times g^2) as costVolumeConv3d of the 2D features, as
    // GcNet's inference forward does (the volume is never built), and the hint channels apart.
    r.fl = fl.contiguous();
    r.fr = fr.contiguous();
    r.fl_sq = r.fl * r.fl;
    r.fr_sq = r.fr * r.fr;
    const auto h = fl.size(2), w = fl.size(3);
    r.g = costVolumeModulation(g, b, levels, h, w);
    r.g_sq = costVolumeModulation(g.defined() ? g * g : torch::Tensor(), b, levels, h, w);
    if (hints.defined() && o.hints) {
      r.hint_ch = hv;
      r.hint_sq = hv * hv;
    }
  } else {
    // The means (volume * g, hint channels) as one volume, in one pass as GcNet's inference
    // (the propagator's weights are detached: nothing here needs a gradient).
    vol.mean = GcNetImpl::modulatedCostVolume(fl, fr, levels, g, hv);
  }
  if (o.hints) {
    if (fast) {
      const double f = static_cast<double>(2 * o.features);
      vol.var = vol.var * (f / (f + 2.0));  // two more channels, of zero variance
    } else {
      vol.var = torch::cat({vol.var, torch::zeros(shape, vol.var.options())}, 1);
    }
  }
  return r;
}
}  // namespace

Moments MomentPropagator::tower(const torch::Tensor& left, const torch::Tensor& right,
                                bool fast) const {
  // Both views as one batch (the same weights; see docs/propagation.md on the correlation this
  // ignores).
  Moments x{torch::cat({left, right}, 0), {}};
  for (const auto& l : down_) x = applyLayer(l, x, fast);
  for (size_t i = 0; i + 1 < res_.size(); i += 2) {
    auto y = applyLayer(res_[i], x, fast);
    y = applyLayer(res_[i + 1], y, fast);
    x = add(x, y);
  }
  x = applyLayer(out_, x, fast);
  if (!x.var.defined()) x.var = torch::zeros_like(fast ? x.mean.narrow(1, 0, 1) : x.mean);
  return x;
}

std::vector<Moments> MomentPropagator::volumeEncoder(const Moments& x, const torch::Tensor& hints,
                                                     int64_t levels, bool fast) const {
  // Concatenation cost volume: the variances are concatenated like the means.
  const int L = options_.hourglass_levels;
  const int first_down = L > 0 ? 2 : -1;  // volume_: level 0 a, b; level 1 down, a, b; ...
  const bool split = fast && volume_.front().w_ss.defined() &&
                     (first_down < 0 || volume_[first_down].w_ss.defined());
  const auto in = volumeMoments(x, hints, options_, levels, fast, split);
  const Moments& vol = in.vol;
  const auto &hint_ch = in.hint_ch, &hint_sq = in.hint_sq;
  auto volumeLayer = [&](const Layer& l) {
    const auto c = 2 * in.fl.size(1);
    TORCH_CHECK(l.padding == 1 && l.dilation == 1,
                "MomentPropagator: the volume's convs must be "
                "3x3x3 with padding 1");
    Moments y;
    y.mean = costVolumeConv3d(in.fl, in.fr, levels, in.g, l.w_mean.narrow(1, 0, c), l.stride);
    y.var =
        costVolumeConv3d(in.fl_sq, in.fr_sq, levels, in.g_sq, l.w_fast.narrow(1, 1, c), l.stride);
    // The channel-mean variance v (w_fast's channel 0) and the hint channels' m^2.
    torch::Tensor small = vol.var, w_small = l.w_fast.narrow(1, 0, 1);
    if (hint_ch.defined()) {
      const auto k = hint_ch.size(1);
      y.mean.add_(convNd(hint_ch, l.w_mean.narrow(1, c, k), l.stride, l.padding, l.dilation));
      small = torch::cat({small, hint_sq}, 1);
      w_small = torch::cat({w_small, l.w_fast.narrow(1, 1 + c, k)}, 1);
    }
    y.var.add_(convNd(small, w_small, l.stride, l.padding, l.dilation));
    return finishFast(l, std::move(y));
  };
  std::vector<Moments> skip(L + 1);
  size_t ci = 0;
  Moments z = vol;
  for (int l = 0; l <= L; ++l) {
    if (l > 0)
      z = l == 1 && split ? volumeLayer(volume_[ci++])
                          : applyLayer(volume_[ci++], l == 1 ? vol : z, fast);
    auto y = l == 0 && split ? volumeLayer(volume_[ci++])
                             : applyLayer(volume_[ci++], l == 0 ? vol : z, fast);
    y = applyLayer(volume_[ci++], y, fast);
    skip[l] = y;
  }
  return skip;  // the volume's tensors (in) are not needed any more
}

Moments MomentPropagator::volumeDecoder(std::vector<Moments> skip, bool fast) const {
  const int L = options_.hourglass_levels;
  Moments z = skip[L];
  for (int i = 0; i < L; ++i) {
    z = add(applyLayer(up_[i], z, fast), skip[L - 1 - i]);
    skip[L - 1 - i] = Moments();
  }
  return z;
}

Moments MomentPropagator::headCost(const Moments& z, bool fast) const {
  // The head (no shift, no ReLU): its cost channel (0) with its variance. Of the log-scale channel
  // only the mean over disparity is read, formed without the volume.
  Moments cost;
  cost.mean = convTranspose3dS2(z.mean, head_.w_mean.narrow(1, 0, 1)).select(1, 0);
  if (z.var.defined()) {
    // The fast mode's single variance channel takes the head's cost-channel weights summed over
    // the input channels (w_fast).
    const auto& w = fast ? head_.w_fast : head_.w_mm.narrow(1, 0, 1);
    cost.var = convTranspose3dS2(z.var, w).clamp_min_(0.0).select(1, 0);
  }
  return cost;
}

Moments MomentPropagator::run(const torch::Tensor& left, const torch::Tensor& right,
                              const torch::Tensor& hints, bool fast, torch::Tensor* log_scale,
                              double level_correlation, int64_t softargmin_window,
                              bool head_resolution) const {
  TORCH_CHECK(left.dim() == 4 && left.sizes() == right.sizes() && left.size(1) == 3,
              "MomentPropagator: left/right must be [B,3,H,W] of one shape, got ", left.sizes(),
              " and ", right.sizes());
  const int64_t m = options_.sizeMultiple();
  TORCH_CHECK(left.size(2) % m == 0 && left.size(3) % m == 0,
              "MomentPropagator: H and W must be multiples of ", m);
  const int64_t levels = options_.max_disparity / options_.cost_volume_scale;

  const Moments x = [&] {
    StageTimer t("propagation.tower");
    return tower(left, right, fast);
  }();
  auto e = [&] {
    StageTimer t("propagation.3d_encoder");
    return volumeEncoder(x, hints, levels, fast);
  }();
  const Moments z = [&] {
    StageTimer t("propagation.3d_decoder");
    return volumeDecoder(std::move(e), fast);
  }();
  const Moments cost = [&] {
    StageTimer t("propagation.head_cost");
    return headCost(z, fast);
  }();
  auto d = [&] {
    StageTimer t("propagation.softargmin");
    return propagateSoftArgmin(cost, level_correlation, softargmin_window);
  }();
  const double hs = options_.headScale();
  torch::Tensor ls;
  if ((log_scale || !refine_.empty()) && options_.hasAleatoric()) {
    StageTimer t("propagation.head_log_scale");
    ls = convTranspose3dS2DepthMean(z.mean, head_.w_mean.narrow(1, 1, 1)).select(1, 0);
  }
  d.mean = d.mean * hs;
  d.var = d.var * (hs * hs);
  if (!refine_.empty()) {
    StageTimer t("propagation.refine");
    d = refine(left, d, ls, fast);
  }
  if (hs > 1 && !head_resolution) {
    auto up = [&](const torch::Tensor& t) {
      return upsampleBilinear(t, left.size(2), left.size(3));
    };
    d.mean = up(d.mean);
    d.var = up(d.var).clamp_min(0.0);
    if (ls.defined()) ls = up(ls);
  }
  if (log_scale) *log_scale = ls;
  return d;
}

}  // namespace bayes_stereo::core
