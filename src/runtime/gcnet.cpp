#include "bayes_stereo/runtime/gcnet.hpp"

#include <cmath>

#include "bayes_stereo/runtime/conv_dispatch.hpp"
#include "bayes_stereo/runtime/fast_ops.hpp"
#include "bayes_stereo/runtime/stage_profile.hpp"
#include "bayes_stereo/runtime/volume_conv.hpp"
#include "fused_layers.hpp"

namespace bayes_stereo::core {

namespace F = torch::nn::functional;

namespace {
constexpr double kHintGain = 10.0;  // k of Poggi et al. (CVPR 2019)
}  // namespace

FeatureTowerImpl::FeatureTowerImpl(const ModelOptions& o) {
  const bool bayes = o.isBayesian();
  const double s0 = o.posterior_sigma_init;
  // GC-Net's 5x5 stride-2 conv; a second stride-2 conv when the volume is at 1/4.
  int64_t in = 3;
  for (int scale = 1, i = 0; scale < o.cost_volume_scale; scale *= 2, ++i) {
    const int64_t k = i == 0 ? 5 : 3;
    down_.push_back(
        register_module("down" + std::to_string(i), BayesConv(2, in, o.features, k, 2, bayes, s0)));
    down_bn_.push_back(
        register_module("down" + std::to_string(i) + "_bn", torch::nn::BatchNorm2d(o.features)));
    in = o.features;
  }
  for (int i = 0; i < 2 * o.residual_blocks; ++i) {
    res_.push_back(register_module("res" + std::to_string(i),
                                   BayesConv(2, o.features, o.features, 3, 1, bayes, s0)));
    res_bn_.push_back(
        register_module("res" + std::to_string(i) + "_bn", torch::nn::BatchNorm2d(o.features)));
  }
  out_ = register_module("out", BayesConv(2, o.features, o.features, 3, 1, bayes, s0));
}

torch::Tensor FeatureTowerImpl::forward(const torch::Tensor& image, SampleContext& ctx) {
  auto x = image;
  for (size_t i = 0; i < down_.size(); ++i) x = convBnRelu(down_[i], down_bn_[i], x, ctx);
  for (size_t i = 0; i + 1 < res_.size(); i += 2) {
    auto y = convBnRelu(res_[i], res_bn_[i], x, ctx);
    y = convBnRelu(res_[i + 1], res_bn_[i + 1], y, ctx);
    x = addSkip(y, x);
  }
  return out_(x, ctx);  // no BN/ReLU on the last layer (GC-Net layer 18)
}

RefinementImpl::RefinementImpl(const ModelOptions& o)
    : aleatoric_(o.hasAleatoric()), disparity_scale_(1.0 / o.max_disparity) {
  const bool bayes = o.isBayesian();
  const double s0 = o.posterior_sigma_init;
  first_ = register_module("first", BayesConv(2, inputChannels(), o.features, 3, 1, bayes, s0));
  for (int i = 0; i < 2 * o.refine_blocks; ++i)
    res_.push_back(
        register_module("res" + std::to_string(i),
                        BayesConv(2, o.features, o.features, 3, 1, bayes, s0, dilationOf(i / 2))));
  out_ = register_module("out", BayesConv(2, o.features, 1, 3, 1, bayes, s0));
  out_->zeroMean();
}

GcNetOutput RefinementImpl::forward(const torch::Tensor& image, const GcNetOutput& in,
                                    SampleContext& ctx) {
  std::vector<torch::Tensor> parts{image, (in.disparity * disparity_scale_).unsqueeze(1)};
  if (aleatoric_) parts.push_back(in.log_var.unsqueeze(1));
  auto x = torch::relu(first_(torch::cat(parts, 1), ctx));
  for (size_t i = 0; i + 1 < res_.size(); i += 2) {
    auto y = torch::relu(res_[i](x, ctx));
    y = torch::relu(res_[i + 1](y, ctx));
    x = x + y;
  }
  GcNetOutput out = in;  // the log scale passes unchanged
  out.disparity = in.disparity + out_(x, ctx).select(1, 0);
  return out;
}

GcNetImpl::GcNetImpl(const ModelOptions& options) : options_(options) {
  options_.validate();
  tower_ = register_module("features", FeatureTower(options_));
  // The regulariser's layers under their own names, in its order (see regularizer_).
  regularizer_ = CostRegularizer(options_, volumeChannels());
  for (const auto& layer : regularizer_->named_children())
    register_module(layer.key(), layer.value());
  head_ =
      register_module("head", Deconv3d(options_.volume_features, options_.hasAleatoric() ? 2 : 1));
  if (options_.refine_blocks > 0) refine_ = register_module("refine", Refinement(options_));
  for (auto& m : modules(false)) {
    if (auto c = std::dynamic_pointer_cast<BayesConvImpl>(m); c && c->bayesian())
      bayes_layers_.push_back(BayesConv(c));
  }
}

torch::Tensor GcNetImpl::costVolume(const torch::Tensor& fl, const torch::Tensor& fr,
                                    int64_t levels) {
  const auto b = fl.size(0), c = fl.size(1), h = fl.size(2), w = fl.size(3);
  auto vol = torch::zeros({b, 2 * c, levels, h, w}, fl.options());
  using torch::indexing::None;
  using torch::indexing::Slice;
  for (int64_t d = 0; d < levels && d < w; ++d) {
    vol.index({Slice(), Slice(0, c), d, Slice(), Slice(d, None)})
        .copy_(fl.index({Slice(), Slice(), Slice(), Slice(d, None)}));
    vol.index({Slice(), Slice(c, None), d, Slice(), Slice(d, None)})
        .copy_(fr.index({Slice(), Slice(), Slice(), Slice(0, w - d)}));
  }
  return vol;
}

namespace {
// out [B, total, D, h, w]: channels [0, C) left features, [C, 2C) right features shifted by d,
// times mod [B, 1, D, h, w] where mod != nullptr; 0 where x < d.
template <typename T>
void writeVolume(const float* fl, const float* fr, const float* mod, T* out, int64_t b, int64_t c,
                 int64_t total, int64_t levels, int64_t h, int64_t w) {
  at::parallel_for(0, b * 2 * c * levels, 1, [&](int64_t begin, int64_t end) {
    for (int64_t idx = begin; idx < end; ++idx) {
      const int64_t d = idx % levels, ch = (idx / levels) % (2 * c), bi = idx / (levels * 2 * c);
      const bool right = ch >= c;
      const float* src = (right ? fr : fl) + (bi * c + (right ? ch - c : ch)) * h * w;
      const float* m = mod ? mod + (bi * levels + d) * h * w : nullptr;
      T* dst = out + ((bi * total + ch) * levels + d) * h * w;
      const int64_t x0 = std::min(d, w), shift = right ? d : 0;
      for (int64_t y = 0; y < h; ++y) {
        const float* sr = src + y * w - shift;
        T* o = dst + y * w;
        for (int64_t x = 0; x < x0; ++x) o[x] = static_cast<T>(0.0f);
        if (m) {
          const float* mr = m + y * w;
          for (int64_t x = x0; x < w; ++x) o[x] = static_cast<T>(sr[x] * mr[x]);
        } else {
          for (int64_t x = x0; x < w; ++x) o[x] = static_cast<T>(sr[x]);
        }
      }
    }
  });
}
}  // namespace

torch::Tensor GcNetImpl::modulatedCostVolume(const torch::Tensor& fl, const torch::Tensor& fr,
                                             int64_t levels, const torch::Tensor& modulation,
                                             const torch::Tensor& extra, torch::ScalarType dtype) {
  TORCH_CHECK(fl.dim() == 4 && fl.sizes() == fr.sizes() && fl.scalar_type() == torch::kFloat &&
                  fr.scalar_type() == torch::kFloat && fl.device().is_cpu() && fr.device().is_cpu(),
              "modulatedCostVolume: fl/fr must be float CPU [B,F,h,w] of one shape, got ",
              fl.sizes(), " and ", fr.sizes());
  TORCH_CHECK(!fl.requires_grad() && !fr.requires_grad(),
              "modulatedCostVolume is not differentiable: use costVolume() when training");
  TORCH_CHECK(dtype == torch::kFloat || dtype == torch::kBFloat16,
              "modulatedCostVolume: dtype must be float or bfloat16");
  TORCH_CHECK(levels >= 1, "modulatedCostVolume: levels must be >= 1, got ", levels);
  const auto b = fl.size(0), c = fl.size(1), h = fl.size(2), w = fl.size(3);
  const std::vector<int64_t> plane{b, 1, levels, h, w};
  TORCH_CHECK(!modulation.defined() ||
                  (modulation.sizes() == plane && modulation.scalar_type() == torch::kFloat),
              "modulatedCostVolume: modulation must be float ", at::IntArrayRef(plane), ", got ",
              modulation.sizes());
  TORCH_CHECK(
      !extra.defined() || (extra.dim() == 5 && extra.size(0) == b && extra.size(2) == levels &&
                           extra.size(3) == h && extra.size(4) == w),
      "modulatedCostVolume: extra must be [B,k,levels,h,w], got ", extra.sizes());
  const int64_t k = extra.defined() ? extra.size(1) : 0, total = 2 * c + k;
  auto out = torch::empty({b, total, levels, h, w}, fl.options().dtype(dtype));
  const auto l = fl.contiguous(), r = fr.contiguous();
  const auto m = modulation.defined() ? modulation.contiguous() : torch::Tensor();
  const float* mp = m.defined() ? m.data_ptr<float>() : nullptr;
  if (dtype == torch::kFloat)
    writeVolume(l.data_ptr<float>(), r.data_ptr<float>(), mp, out.data_ptr<float>(), b, c, total,
                levels, h, w);
  else
    writeVolume(l.data_ptr<float>(), r.data_ptr<float>(), mp, out.data_ptr<at::BFloat16>(), b, c,
                total, levels, h, w);
  if (k > 0) out.narrow(1, 2 * c, k).copy_(extra);
  return out;
}

torch::Tensor GcNetImpl::hintVolume(const torch::Tensor& hints, int64_t scale, int64_t levels) {
  TORCH_CHECK(hints.dim() == 4 && hints.size(1) == 1, "GcNet: hints must be [B,1,H,W], got ",
              hints.sizes());
  namespace F = torch::nn::functional;
  const auto valid = (hints > 0).to(torch::kFloat);
  const auto pool = F::AvgPool2dFuncOptions(scale).stride(scale);
  const auto count = F::avg_pool2d(valid, pool);  // share of hinted pixels in the block
  const auto mean = F::avg_pool2d(hints * valid, pool) / count.clamp_min(1e-6);
  const auto mx = F::max_pool2d(hints * valid, F::MaxPool2dFuncOptions(scale).stride(scale));
  const auto mn = -F::max_pool2d(-(hints * valid + (1 - valid) * 1e6),
                                 F::MaxPool2dFuncOptions(scale).stride(scale));
  const auto ok = ((count >= 0.5) & ((mx - mn) <= static_cast<double>(scale))).to(torch::kFloat);
  const auto level = (mean / static_cast<double>(scale)).unsqueeze(2);  // [B,1,1,h,w]
  const auto d = torch::arange(levels, hints.options()).view({1, 1, levels, 1, 1});
  const auto gauss = torch::exp(-0.5 * (d - level).pow(2)) * ok.unsqueeze(2);
  const auto v = ok.unsqueeze(2).expand_as(gauss);
  return torch::cat({gauss, v}, 1).contiguous();
}

torch::Tensor GcNetImpl::hintModulation(const torch::Tensor& hint_volume) {
  const auto gauss = hint_volume.narrow(1, 0, 1), valid = hint_volume.narrow(1, 1, 1);
  return 1.0 - valid + kHintGain * gauss;
}

namespace {
void checkHints(const torch::Tensor& hints, const torch::Tensor& left) {
  TORCH_CHECK(hints.size(0) == left.size(0) && hints.size(2) == left.size(2) &&
                  hints.size(3) == left.size(3),
              "GcNet: hints ", hints.sizes(), " do not match the images ", left.sizes());
}
}  // namespace

FrameInputs GcNetImpl::prepareFrame(const torch::Tensor& left, const torch::Tensor& hints) const {
  torch::NoGradGuard no_grad;
  const int64_t levels = options_.max_disparity / options_.cost_volume_scale;
  const int64_t s = options_.cost_volume_scale;
  FrameInputs f;
  torch::Tensor g;
  if (options_.hints && hints.defined()) {
    checkHints(hints, left);
    f.vol_hints = hintVolume(hints, s, levels);
    g = hintModulation(f.vol_hints);
  }
  f.modulation = costVolumeModulation(g, left.size(0), levels, left.size(2) / s, left.size(3) / s);
  return f;
}

namespace {
void checkImages(const torch::Tensor& left, const torch::Tensor& right, int64_t multiple) {
  TORCH_CHECK(left.dim() == 4 && left.sizes() == right.sizes() && left.size(1) == 3,
              "GcNet: left/right must be [B,3,H,W] of one shape, got ", left.sizes(), " and ",
              right.sizes());
  TORCH_CHECK(left.size(2) % multiple == 0 && left.size(3) % multiple == 0,
              "GcNet: H and W must be multiples of ", multiple, ", got ", left.size(2), "x",
              left.size(3));
}
}  // namespace

GcNetOutput GcNetImpl::forward(const torch::Tensor& left, const torch::Tensor& right,
                               SampleContext& ctx, const torch::Tensor& hints,
                               const FrameInputs* frame) {
  checkImages(left, right, options_.sizeMultiple());
  const auto both = features(left, right, ctx);
  // Gradients through the trunk, or Flipout's per-example signs: the training graph. Otherwise
  // (evaluation, a frozen trunk) the inference graph, as infer().
  if (both.requires_grad() || ctx.mode == SampleMode::kFlipout)
    return trainingGraph(left, both, hints, ctx);
  return inferenceGraph(left, both, hints, frame, ctx);
}

GcNetOutput GcNetImpl::infer(const torch::Tensor& left, const torch::Tensor& right,
                             SampleContext& ctx, const torch::Tensor& hints,
                             const FrameInputs* frame) {
  TORCH_CHECK(ctx.mode != SampleMode::kFlipout,
              "GcNet::infer: Flipout is for training (use forward())");
  torch::NoGradGuard no_grad;
  checkImages(left, right, options_.sizeMultiple());
  torch::Tensor both;
  {
    StageTimer t("sample.tower");
    both = features(left, right, ctx);
  }
  return inferenceGraph(left, both, hints, frame, ctx);
}

torch::Tensor GcNetImpl::features(const torch::Tensor& left, const torch::Tensor& right,
                                  SampleContext& ctx) {
  // One tower, two passes: the weights (and, when sampling, the drawn weights' generator stream)
  // are shared between the views as in GC-Net. For kSampled the two passes must use the same
  // weights, so both views go through the tower as one batch.
  const int64_t prev_repeat = ctx.flipout_repeat;
  ctx.flipout_repeat = 2;  // Flipout signs: left and right of one example share them
  auto both = tower_(torch::cat({left, right}, 0), ctx);
  ctx.flipout_repeat = prev_repeat;
  return both;
}

torch::Tensor GcNetImpl::trainingVolume(const torch::Tensor& fl, const torch::Tensor& fr,
                                        const torch::Tensor& left,
                                        const torch::Tensor& hints) const {
  const int64_t levels = volumeLevels();
  auto vol = costVolume(fl, fr, levels);
  if (!options_.hints) return vol;
  if (!hints.defined())
    return torch::cat(
        {vol, torch::zeros({left.size(0), 2, levels, vol.size(3), vol.size(4)}, vol.options())}, 1);
  checkHints(hints, left);
  // Poggi et al.'s feature modulation, F' = (1 - v + v k G(d)) F with k = 10, plus the hint
  // channels themselves: a hinted block keeps only the features near its hint.
  const auto hv = hintVolume(hints, options_.cost_volume_scale, levels);
  return torch::cat({vol * hintModulation(hv), hv}, 1);
}

GcNetOutput GcNetImpl::trainingGraph(const torch::Tensor& left, const torch::Tensor& both,
                                     const torch::Tensor& hints, SampleContext& ctx) {
  const auto b = left.size(0);
  const auto fl = both.narrow(0, 0, b), fr = both.narrow(0, b, b);
  const auto z = regularizer_->forward(trainingVolume(fl, fr, left, hints), ctx);
  const auto out = head_(z);  // [B, 1|2, 2*levels, H/s*2, W/s*2]
  GcNetOutput res;
  res.disparity = softArgmin(out.select(1, 0)) * static_cast<double>(options_.headScale());
  if (options_.hasAleatoric()) res.log_var = out.select(1, 1).mean(1);
  return atInputResolution(left, refined(left, res, ctx));
}

GcNetOutput GcNetImpl::inferenceGraph(const torch::Tensor& left, const torch::Tensor& both,
                                      const torch::Tensor& hints, const FrameInputs* frame,
                                      SampleContext& ctx) {
  // The volume is never built (CostRegularizer::infer). The hint volume and the masked, padded
  // modulation depend on the frame only (prepared once per frame by the caller, or here), and
  // one contiguous copy of the features serves both convs that read the volume.
  const FrameInputs in = frame ? *frame : prepareFrame(left, hints);
  const auto b = left.size(0);
  FactoredVolume v;
  v.fl = both.narrow(0, 0, b).contiguous();
  v.fr = both.narrow(0, b, b).contiguous();
  v.levels = volumeLevels();
  v.modulation = in.modulation;
  v.hint_volume = in.vol_hints;
  torch::Tensor z;
  {
    StageTimer t("sample.3d");
    z = regularizer_->infer(v, ctx);
  }
  GcNetOutput head;
  {
    StageTimer t("sample.head");
    head = inferenceHead(z, ctx);
  }
  StageTimer t("sample.refine_and_resize");
  const auto res = refined(left, head, ctx);
  return ctx.head_resolution ? res : atInputResolution(left, res);
}

GcNetOutput GcNetImpl::inferenceHead(const torch::Tensor& z, SampleContext& ctx) {
  GcNetOutput res;
  const double hs = static_cast<double>(options_.headScale());
  if (!options_.hasAleatoric()) {
    const auto cost = head_(z).select(1, 0);
    res.disparity = windowedSoftArgmin(cost, ctx.softargmin_window) * hs;
    return res;
  }
  // Only the log-variance volume's mean over disparity is read: formed without the volume.
  const auto& w = head_->weight();  // [V, 2, 3, 3, 3]
  torch::Tensor cost;
  {
    StageTimer t("sample.head.cost");
    cost = convTranspose3dS2(z, w.narrow(1, 0, 1));
  }
  {
    StageTimer t("sample.head.softargmin");
    res.disparity = windowedSoftArgmin(cost.select(1, 0), ctx.softargmin_window) * hs;
  }
  StageTimer t("sample.head.log_scale");
  res.log_var = convTranspose3dS2DepthMean(z, w.narrow(1, 1, 1)).select(1, 0);
  return res;
}

GcNetOutput GcNetImpl::refined(const torch::Tensor& left, GcNetOutput in, SampleContext& ctx) {
  if (!refine_) return in;
  const int hs = options_.headScale();
  const auto image = hs > 1 ? F::avg_pool2d(left, F::AvgPool2dFuncOptions(hs).stride(hs)) : left;
  return refine_->forward(image, in, ctx);
}

GcNetOutput GcNetImpl::atInputResolution(const torch::Tensor& left, GcNetOutput in) const {
  if (options_.headScale() <= 1) return in;
  in.disparity = upsampleBilinear(in.disparity, left.size(2), left.size(3));
  if (in.log_var.defined()) in.log_var = upsampleBilinear(in.log_var, left.size(2), left.size(3));
  return in;
}

torch::Tensor GcNetImpl::kl() const {
  auto total = torch::zeros({});
  for (const auto& l : bayes_layers_) total = total + l->kl(options_.prior_sigma);
  return total;
}

int64_t GcNetImpl::numBayesianWeights() const {
  int64_t n = 0;
  for (const auto& l : bayes_layers_) n += l->numWeights();
  return n;
}

}  // namespace bayes_stereo::core
