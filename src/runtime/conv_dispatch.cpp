#include "bayes_stereo/runtime/conv_dispatch.hpp"

#include <algorithm>
#include <vector>

#include "bayes_stereo/runtime/cpu_features.hpp"
#include "bayes_stereo/runtime/winograd_conv.hpp"
#include "direct_conv.hpp"
#include "fast_ops_common.hpp"

namespace bayes_stereo::core {

namespace {
// oneDNN conv, in bf16 for 3D when enabled (the result is float either way).
torch::Tensor mkldnnConv(const torch::Tensor& input, const torch::Tensor& weight,
                         at::IntArrayRef pad, at::IntArrayRef st, at::IntArrayRef dil) {
  if (weight.dim() == 5 && bf16Conv3dActive()) {
    return at::mkldnn_convolution(input.to(torch::kBFloat16).contiguous(),
                                  weight.to(torch::kBFloat16).contiguous(), c10::nullopt, pad, st,
                                  dil, 1)
        .to(torch::kFloat);
  }
  return at::mkldnn_convolution(input.contiguous(), weight.contiguous(), c10::nullopt, pad, st, dil,
                                1);
}

bool useMkldnn(const torch::Tensor& input) {
  return fastOpsEnabled() && input.device().is_cpu() && input.scalar_type() == torch::kFloat &&
         at::hasMKLDNN();
}

// A bf16 3D input (GcNet's inference cost volume) when the 3D convs run in bf16 anyway.
bool bf16Input(const torch::Tensor& input, const torch::Tensor& weight) {
  return input.scalar_type() == torch::kBFloat16 && weight.dim() == 5 && input.device().is_cpu() &&
         bf16Conv3dActive();
}

// For the phase conv's 2x2x2 kernels: per (phase a b e, offset i j k), phase major, the index of
// its tap in a [27] kernel, or 27 for none (a zero appended to the kernel).
torch::Tensor phaseGather() {
  std::vector<int64_t> idx;
  for (int p = 0; p < 8; ++p)
    for (int i = 0; i < 8; ++i) {
      const int ka = kPhaseTap[p >> 2][i >> 2], kb = kPhaseTap[(p >> 1) & 1][(i >> 1) & 1],
                ke = kPhaseTap[p & 1][i & 1];
      idx.push_back(ka < 0 || kb < 0 || ke < 0 ? 27 : (ka * 3 + kb) * 3 + ke);
    }
  return torch::tensor(idx);
}
}  // namespace

namespace {
// One output channel of a 3x3x3 conv, padding 1, stride st, for output depth planes
// [begin, end): in [C, D, H, W + 2] (x padded with a zero on either side), w [C, 27],
// out [D', H', W']. Rows are accumulated at full width and subsampled (stride 2), so the inner
// loop over x is contiguous; cloned for AVX2 + FMA as costVolumeConv3d's loop.
__attribute__((target_clones("arch=x86-64-v3", "default"))) void singleOutputPlanes(
    const float* in, const float* w, float* out, int64_t c, int64_t d, int64_t h, int64_t wd,
    int64_t st, int64_t out_h, int64_t out_w, int64_t begin, int64_t end) {
  const int64_t wp = wd + 2;
  std::vector<float> row(static_cast<size_t>(wd));
  for (int64_t od = begin; od < end; ++od) {
    for (int64_t oy = 0; oy < out_h; ++oy) {
      float* __restrict r = row.data();
      std::fill(r, r + wd, 0.0f);
      for (int64_t ci = 0; ci < c; ++ci) {
        for (int64_t kd = 0; kd < 3; ++kd) {
          const int64_t z = st * od + kd - 1;
          if (z < 0 || z >= d) continue;
          for (int64_t ky = 0; ky < 3; ++ky) {
            const int64_t y = st * oy + ky - 1;
            if (y < 0 || y >= h) continue;
            const float* p = in + ((ci * d + z) * h + y) * wp;
            const float* k = w + ci * 27 + (kd * 3 + ky) * 3;
            const float k0 = k[0], k1 = k[1], k2 = k[2];
            for (int64_t x = 0; x < wd; ++x) r[x] += k0 * p[x] + k1 * p[x + 1] + k2 * p[x + 2];
          }
        }
      }
      float* dst = out + (od * out_h + oy) * out_w;
      for (int64_t ox = 0; ox < out_w; ++ox) dst[ox] = r[ox * st];
    }
  }
}

// convNd of a 3x3x3 (or 3x3, 2D) kernel with one output channel, padding 1, no gradient: oneDNN
// pads the output to a vector of channels (8 here) and the input likewise, so the propagation's
// single-channel variance convs cost as much as the mean convs (a 9 -> 1 conv at the default's
// level 0, 24x60x80: 21.7 ms, 8 -> 8 11.1 ms, one thread; docs/history/2026-12-speed-log.md; the
// 2D tower's 17 -> 1 convs 0.9 ms against 0.76 ms for its 16 -> 16 ones).
bool singleOutputConv(const torch::Tensor& input, const torch::Tensor& weight, int64_t padding,
                      int64_t dilation) {
  const int64_t nd = weight.dim();
  return directEligible(input, weight) && (nd == 5 || nd == 4) && input.dim() == nd &&
         weight.size(0) == 1 && weight.size(2) == 3 && weight.size(3) == 3 &&
         (nd == 4 || weight.size(4) == 3) && padding == 1 && dilation == 1;
}

torch::Tensor singleOutputConv3d(const torch::Tensor& input, const torch::Tensor& weight,
                                 int64_t stride) {
  const int64_t b = input.size(0), c = input.size(1), d = input.size(2), h = input.size(3),
                wd = input.size(4);
  TORCH_CHECK(weight.size(1) == c, "convNd: input has ", c, " channels, weight ", weight.sizes());
  const int64_t od = (d - 1) / stride + 1, oh = (h - 1) / stride + 1, ow = (wd - 1) / stride + 1;
  const auto padded = at::constant_pad_nd(input, {1, 1}).contiguous();  // x only
  const auto w = weight.reshape({c, 27}).contiguous();
  auto out = torch::empty({b, 1, od, oh, ow}, input.options());
  forEachPlane(padded, out, od, [&](const float* in, float* o, int64_t begin, int64_t end) {
    singleOutputPlanes(in, w.data_ptr<float>(), o, c, d, h, wd, stride, oh, ow, begin, end);
  });
  return out;
}
}  // namespace

torch::Tensor convNd(const torch::Tensor& input, const torch::Tensor& weight, int64_t stride,
                     int64_t padding, int64_t dilation) {
  if (singleOutputConv(input, weight, padding, dilation)) {
    if (weight.dim() == 5) return singleOutputConv3d(input, weight, stride);
    // 2D: one plane of depth 1, the 3x3 kernel as the middle plane of a 3x3x3 one (the other
    // two read outside the depth and are skipped).
    auto w3 = torch::zeros({1, weight.size(1), 3, 3, 3});
    w3.select(2, 1).copy_(weight);
    return singleOutputConv3d(input.unsqueeze(2), w3, stride).squeeze(2);
  }
  // Measured against the paths below at the default's shapes (320x240, one thread,
  // docs/history/2026-12-speed-log.md): 8 -> 8 at 24x60x80 1.5x, 16 -> 16 at 12x30x40 1.8x,
  // 32 -> 32 at 6x15x20 1.2x, the tower's 2D 16 -> 16 at 60x80 1.7x faster; its first layer
  // (5x5, stride 2, [2,3,240,320] -> 16) 2.0x.
  if (winogradServes(input, weight, stride, padding, dilation)) {
    return winogradConv(input, weight, stride);
  }
  if (directConv3d(input, weight, stride, padding, dilation)) {
    return directConv3dForward(input, weight);
  }
  const int64_t nd = weight.dim() - 2;
  std::vector<int64_t> st(nd, stride), pad(nd, padding), dil(nd, dilation);
  if (useMkldnn(input) || bf16Input(input, weight)) {
    return mkldnnConv(input, weight, pad, st, dil);
  }
  std::vector<int64_t> out_pad(nd, 0);
  return at::convolution(input, weight, c10::nullopt, st, pad, dil, false, out_pad, 1);
}

namespace {
// [N, 8, D, H, W] (N = B*C, phases a,b,e) <-> [N, 2D, 2H, 2W]. Written as plain loops: LibTorch's
// permute+reshape copy of this layout has a size-2 innermost dimension and ran ~10x slower.
void shuffleKernel(const float* in, float* out, int64_t n, int64_t d, int64_t h, int64_t w,
                   bool inverse) {
  const int64_t plane = d * h * w;
  at::parallel_for(0, n * d * 2, 1, [&](int64_t begin, int64_t end) {
    for (int64_t idx = begin; idx < end; ++idx) {
      const int64_t ni = idx / (d * 2), rem = idx % (d * 2), di = rem / 2, a = rem % 2;
      for (int64_t hi = 0; hi < h; ++hi) {
        for (int64_t b = 0; b < 2; ++b) {
          const float* src0 = in + ((ni * 8 + a * 4 + b * 2 + 0) * plane) + (di * h + hi) * w;
          const float* src1 = src0 + plane;  // phase e = 1
          float* dst = out + ((ni * 2 * d + 2 * di + a) * 2 * h + 2 * hi + b) * 2 * w;
          if (!inverse) {
            for (int64_t x = 0; x < w; ++x) {
              dst[2 * x] = src0[x];
              dst[2 * x + 1] = src1[x];
            }
          } else {
            auto* s0 = const_cast<float*>(src0);
            auto* s1 = const_cast<float*>(src1);
            for (int64_t x = 0; x < w; ++x) {
              s0[x] = dst[2 * x];
              s1[x] = dst[2 * x + 1];
            }
          }
        }
      }
    }
  });
}

torch::Tensor shuffleForward(const torch::Tensor& x) {
  const auto b = x.size(0), c = x.size(1) / 8, d = x.size(2), h = x.size(3), w = x.size(4);
  auto xc = x.contiguous();
  auto out = torch::empty({b, c, 2 * d, 2 * h, 2 * w}, x.options());
  shuffleKernel(xc.data_ptr<float>(), out.data_ptr<float>(), b * c, d, h, w, false);
  return out;
}

torch::Tensor shuffleBackward(const torch::Tensor& g) {
  const auto b = g.size(0), c = g.size(1), d = g.size(2) / 2, h = g.size(3) / 2, w = g.size(4) / 2;
  auto gc = g.contiguous();
  auto out = torch::empty({b, c * 8, d, h, w}, g.options());
  // inverse mode reads `out`-layout (the shuffled gradient) and writes the phase layout
  shuffleKernel(out.data_ptr<float>(), gc.data_ptr<float>(), b * c, d, h, w, true);
  return out;
}

struct PixelShuffle3dFn : public torch::autograd::Function<PixelShuffle3dFn> {
  static torch::Tensor forward(torch::autograd::AutogradContext*, const torch::Tensor& x) {
    return shuffleForward(x);
  }
  static torch::autograd::variable_list backward(torch::autograd::AutogradContext*,
                                                 torch::autograd::variable_list grads) {
    return {shuffleBackward(grads[0])};
  }
};
}  // namespace

torch::Tensor pixelShuffle3d(const torch::Tensor& x) {
  TORCH_CHECK(x.dim() == 5 && x.size(1) % 8 == 0,
              "pixelShuffle3d: expected [B, C*8, D, H, W], got ", x.sizes());
  if (x.scalar_type() != torch::kFloat || !x.device().is_cpu()) {
    const auto b = x.size(0), c = x.size(1) / 8, d = x.size(2), h = x.size(3), w = x.size(4);
    return x.view({b, c, 2, 2, 2, d, h, w})
        .permute({0, 1, 5, 2, 6, 3, 7, 4})
        .reshape({b, c, 2 * d, 2 * h, 2 * w});
  }
  return PixelShuffle3dFn::apply(x);
}

torch::Tensor convTranspose3dS2(const torch::Tensor& input, const torch::Tensor& weight) {
  if (directConvTranspose3d(input, weight)) return directConvTranspose3dForward(input, weight);
  if (!useMkldnn(input)) {
    return at::conv_transpose3d(input, weight, {}, {2, 2, 2}, {1, 1, 1}, {1, 1, 1});
  }
  // W'[co, phase, ci, offset] = w[ci, co, the phase's tap at that offset], 0 where none: a
  // gather (differentiable), where an einsum with 0/1 selectors cost ~0.3 ms per 32 -> 32 layer.
  // A normal tensor even when first made under c10::InferenceMode (infer's forward): an
  // inference tensor cannot be saved for a later training step's backward, which index_select
  // does with its index (found by a test order that ran inference first).
  static const torch::Tensor gather = [] {
    c10::InferenceMode normal(false);
    return phaseGather();
  }();
  const auto cout = weight.size(1), cin = weight.size(0);
  const auto taps = torch::cat(
      {weight.reshape({cin, cout, 27}), torch::zeros({cin, cout, 1}, weight.options())}, 2);
  const auto w8 = taps.index_select(2, gather)
                      .view({cin, cout, 8, 8})
                      .permute({1, 2, 0, 3})
                      .reshape({cout * 8, cin, 2, 2, 2});
  // Odd outputs read input i+1: pad one zero plane at the far end of each spatial axis.
  auto padded = torch::constant_pad_nd(input, {0, 1, 0, 1, 0, 1});
  std::vector<int64_t> one(3, 1), zero(3, 0);
  auto y = mkldnnConv(padded, w8, zero, one, one);
  return pixelShuffle3d(y);
}

torch::Tensor convTranspose3dS2DepthMean(const torch::Tensor& input, const torch::Tensor& weight) {
  TORCH_CHECK(input.dim() == 5 && weight.dim() == 5 && weight.size(0) == input.size(1) &&
                  weight.size(1) == 1 && weight.size(2) == 3 && weight.size(3) == 3 &&
                  weight.size(4) == 3,
              "convTranspose3dS2DepthMean: input ", input.sizes(), ", weight ", weight.sizes());
  // Output plane o = 2 i - 1 + k: every (i, k) lands inside [0, 2D) but (0, 0).
  const auto w = weight.select(1, 0);                                       // [C, 3(k), 3, 3]
  const auto w2 = torch::cat({w.sum(1), -w.select(1, 0)}, 0).unsqueeze(1);  // [2C, 1, 3, 3]
  const auto x2 = torch::cat({input.sum(2), input.select(2, 0)}, 1);        // [B, 2C, H, W]
  // As a 3D transposed conv of depth 1 with the kernel in its middle plane where the direct loop
  // takes it (its output plane 0; plane 1 reads only zeros): LibTorch's 2D one took ~1 ms here.
  auto w3 = torch::zeros({w2.size(0), 1, 3, 3, 3}, w2.options());
  w3.select(2, 1).copy_(w2);
  const auto x3 = x2.unsqueeze(2);
  const auto sum = directConvTranspose3d(x3, w3)
                       ? directConvTranspose3dForward(x3, w3).select(2, 0)
                       : at::conv_transpose2d(x2, w2, {}, {2, 2}, {1, 1}, {1, 1});
  return sum / static_cast<double>(2 * input.size(2));
}

}  // namespace bayes_stereo::core
