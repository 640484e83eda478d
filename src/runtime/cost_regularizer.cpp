#include "bayes_stereo/runtime/cost_regularizer.hpp"

#include <algorithm>
#include <string>

#include "bayes_stereo/runtime/stage_profile.hpp"
#include "bayes_stereo/runtime/volume_conv.hpp"
#include "fused_layers.hpp"

namespace bayes_stereo::core {

CostRegularizerImpl::CostRegularizerImpl(const ModelOptions& o, int64_t volume_channels)
    : levels_(o.hourglass_levels) {
  const bool bayes = o.isBayesian();
  const double s0 = o.posterior_sigma_init;
  const int L = levels_;
  const int64_t v = o.volume_features;
  auto ch = [&](int l) -> int64_t { return l == 0 ? v : (l == L ? 4 * v : 2 * v); };
  auto add = [&](const std::string& name, int64_t in, int64_t out, int64_t stride) {
    conv_.push_back(register_module(name, BayesConv(3, in, out, 3, stride, bayes, s0)));
    bn_.push_back(register_module(name + "_bn", torch::nn::BatchNorm3d(out)));
  };
  for (int l = 0; l <= L; ++l) {
    const std::string p = "volume" + std::to_string(l);
    if (l > 0) add(p + "_down", l == 1 ? volume_channels : ch(l - 1), ch(l), 2);
    add(p + "_a", l == 0 ? volume_channels : ch(l), ch(l), 1);
    add(p + "_b", ch(l), ch(l), 1);
  }
  for (int l = L - 1; l >= 0; --l) {
    const std::string p = "up" + std::to_string(l);
    deconv_.push_back(register_module(p, Deconv3d(ch(l + 1), ch(l))));
    deconv_bn_.push_back(register_module(p + "_bn", torch::nn::BatchNorm3d(ch(l))));
  }
}

torch::Tensor CostRegularizerImpl::forward(const torch::Tensor& volume, SampleContext& ctx) {
  return hourglass([&](size_t i) { return convBnRelu(conv_[i], bn_[i], volume, ctx); }, ctx);
}

torch::Tensor CostRegularizerImpl::infer(const FactoredVolume& in, SampleContext& ctx) {
  return hourglass([&](size_t i) { return factoredConv(i, in, ctx); }, ctx);
}

torch::Tensor CostRegularizerImpl::factoredConv(size_t i, const FactoredVolume& in,
                                                SampleContext& ctx) {
  // The volume's channel sums factor through a 1x1 projection of the features: ~15x fewer
  // operations than the conv on the volume (docs/history/2026-12-speed-log.md).
  const auto w = conv_[i]->weightFor(ctx);
  const auto& conv = conv_[i];
  const auto c = 2 * in.fl.size(1);
  auto y =
      costVolumeConv3d(in.fl, in.fr, in.levels, in.modulation, w.narrow(1, 0, c), conv->stride());
  if (!in.hint_volume.defined()) return bnRelu(bn_[i], y);
  return convAddBnRelu(conv, bn_[i], in.hint_volume, w.narrow(1, c, in.hint_volume.size(1)), y);
}

torch::Tensor CostRegularizerImpl::hourglass(const VolumeConv& volume_conv, SampleContext& ctx) {
  const int L = levels_;
  std::vector<torch::Tensor> skip(L + 1);
  size_t ci = 0;
  torch::Tensor x;
  // The profile's stage names (benchmark --profile); deeper levels share the last name.
  static const char* const kEncoder[] = {"sample.3d.level0", "sample.3d.level1", "sample.3d.level2",
                                         "sample.3d.level3", "sample.3d.level4+"};
  static const char* const kDecoder[] = {"sample.3d.up0", "sample.3d.up1", "sample.3d.up2",
                                         "sample.3d.up3", "sample.3d.up4+"};
  for (int l = 0; l <= L; ++l) {
    StageTimer t(kEncoder[std::min(l, 4)]);
    if (l > 0) {
      x = l == 1 ? volume_conv(ci) : convBnRelu(conv_[ci], bn_[ci], x, ctx);
      ++ci;
    }
    auto y = l == 0 ? volume_conv(ci) : convBnRelu(conv_[ci], bn_[ci], x, ctx);
    ++ci;
    y = convBnRelu(conv_[ci], bn_[ci], y, ctx);
    ++ci;
    skip[l] = y;
  }
  auto z = skip[L];
  for (int i = 0; i < L; ++i) {
    StageTimer t(kDecoder[std::min(L - 1 - i, 4)]);
    z = addSkip(bnRelu(deconv_bn_[i], deconv_[i](z)), skip[L - 1 - i]);
  }
  return z;
}

}  // namespace bayes_stereo::core
