#include "bayes_stereo/runtime/fast_ops.hpp"

#include <immintrin.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <vector>

#include "bayes_stereo/runtime/winograd_conv.hpp"

namespace bayes_stereo::core {

namespace {
std::atomic<bool> g_fast_ops{true};
std::atomic<bool> g_bf16_3d{false};
std::atomic<bool> g_winograd{true};
std::atomic<bool> g_avx512{true};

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

// No autograd graph would be recorded: gradient mode off, or neither tensor requires one (a
// module's parameter under torch::NoGradGuard still says requires_grad).
bool noGradient(const torch::Tensor& input, const torch::Tensor& weight) {
  return !at::GradMode::is_enabled() || (!input.requires_grad() && !weight.requires_grad());
}

// Float CPU tensors without gradient, fast ops on: what every direct loop of this file needs
// (each adds its shapes, the AVX2 ones hasAvx2Fma()).
bool directEligible(const torch::Tensor& a, const torch::Tensor& b) {
  return a.scalar_type() == torch::kFloat && b.scalar_type() == torch::kFloat &&
         a.device().is_cpu() && b.device().is_cpu() && noGradient(a, b) &&
         g_fast_ops.load(std::memory_order_relaxed);
}

// Runs kernel(in, out, begin, end) over planes [0, planes) of each batch element of the
// contiguous float `in` and `out`, the planes split across the intra-op threads (each output is
// written by one thread: the same sums for any thread count).
template <typename Kernel>
void forEachPlane(const torch::Tensor& in, const torch::Tensor& out, int64_t planes,
                  const Kernel& kernel) {
  for (int64_t bi = 0; bi < in.size(0); ++bi) {
    const float* i = in[bi].data_ptr<float>();
    float* o = out[bi].data_ptr<float>();
    at::parallel_for(0, planes, 1, [&](int64_t begin, int64_t end) { kernel(i, o, begin, end); });
  }
}

bool useMkldnn(const torch::Tensor& input) {
  return g_fast_ops.load(std::memory_order_relaxed) && input.device().is_cpu() &&
         input.scalar_type() == torch::kFloat && at::hasMKLDNN();
}

// A bf16 3D input (GcNet's inference cost volume) when the 3D convs run in bf16 anyway.
bool bf16Input(const torch::Tensor& input, const torch::Tensor& weight) {
  return input.scalar_type() == torch::kBFloat16 && weight.dim() == 5 && input.device().is_cpu() &&
         bf16Conv3dActive();
}

// Per output phase p along one axis, which of the 3 transposed-conv taps lands on input offset
// 0 and 1 (-1 = none). Derived from o = 2 i - 1 + k: even o = 2m takes k=1 at i=m; odd o = 2m+1
// takes k=2 at i=m and k=0 at i=m+1.
constexpr int kPhaseTap[2][2] = {{1, -1}, {2, 0}};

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

bool hasAvx2Fma() {
  static const bool yes = __builtin_cpu_supports("avx2") != 0 && __builtin_cpu_supports("fma") != 0;
  return yes;
}

bool hasAvx512() {
  static const bool yes = hasAvx2Fma() && __builtin_cpu_supports("avx512f") != 0;
  return yes;
}
void setAvx512Enabled(bool enabled) { g_avx512.store(enabled); }
bool avx512Enabled() { return g_avx512.load(); }
bool avx512Active() { return hasAvx512() && g_avx512.load(std::memory_order_relaxed); }

void setFastOpsEnabled(bool enabled) { g_fast_ops.store(enabled); }
bool fastOpsEnabled() { return g_fast_ops.load(); }
void setBf16Conv3dEnabled(bool enabled) { g_bf16_3d.store(enabled); }
void setWinogradEnabled(bool enabled) { g_winograd.store(enabled); }
bool winogradEnabled() { return g_winograd.load(); }
bool bf16Conv3dEnabled() { return g_bf16_3d.load(); }
bool bf16Conv3dSupported() {
  // oneDNN's bf16 convolution in LibTorch 1.13 (mkldnn_bf16_device_check) needs these; without
  // them at::mkldnn_convolution throws on a bf16 input.
  static const bool supported = at::hasMKLDNN() && __builtin_cpu_supports("avx512bw") != 0 &&
                                __builtin_cpu_supports("avx512vl") != 0 &&
                                __builtin_cpu_supports("avx512dq") != 0;
  return supported;
}
bool bf16Conv3dActive() {
  return g_bf16_3d.load(std::memory_order_relaxed) && g_fast_ops.load(std::memory_order_relaxed) &&
         bf16Conv3dSupported();
}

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

namespace {
// A 3x3x3 conv, stride 1, padding 1, of at most 8 output channels (a multiple of 4), no gradient:
// oneDNN runs these at ~35 GFLOP/s on one AVX2 core (its 8-channel blocks leave the 27-tap,
// short-channel reduction mostly to reorders and loop overhead), this direct loop at ~70 (the
// default's level-0 8 -> 8 conv at 24x60x80: 11 -> 5.5 ms; docs/history/2026-12-speed-log.md).
bool directConv3d(const torch::Tensor& input, const torch::Tensor& weight, int64_t stride,
                  int64_t padding, int64_t dilation) {
  return hasAvx2Fma() && directEligible(input, weight) && !bf16Conv3dActive() &&
         weight.dim() == 5 && input.dim() == 5 && weight.size(0) % 4 == 0 && weight.size(0) <= 8 &&
         weight.size(1) == input.size(1) && weight.size(2) == 3 && weight.size(3) == 3 &&
         weight.size(4) == 3 && stride == 1 && padding == 1 && dilation == 1;
}

// Output channels [co0, co0 + 4) of the 8 * NV outputs of row (z, y) from x0 (the last `tail`
// lanes masked off when tail > 0, NV = 1): in [C, D, H, W + 2] (x padded with a zero either
// side), w [Co, C, 27], out [Co, D, H, W]. Taps outside the depth or height are skipped, so the
// sum runs in the same order for every pixel and thread.
template <int NV, bool kMasked>
__attribute__((target("avx2,fma"))) inline void directConvBlock(const float* in, const float* w,
                                                                float* out, int64_t c, int64_t d,
                                                                int64_t h, int64_t wd, int64_t z,
                                                                int64_t y, int64_t x0, int64_t co0,
                                                                __m256i mask) {
  constexpr int kCo = 4;
  const int64_t wp = wd + 2;
  __m256 acc[kCo][NV];
  _Pragma("GCC unroll 4") for (int a = 0; a < kCo; ++a) {
    _Pragma("GCC unroll 4") for (int v = 0; v < NV; ++v) acc[a][v] = _mm256_setzero_ps();
  }
  const int64_t kz0 = z == 0 ? 1 : 0, kz1 = z == d - 1 ? 2 : 3;
  const int64_t ky0 = y == 0 ? 1 : 0, ky1 = y == h - 1 ? 2 : 3;
  for (int64_t ci = 0; ci < c; ++ci) {
    for (int64_t kz = kz0; kz < kz1; ++kz) {
      for (int64_t ky = ky0; ky < ky1; ++ky) {
        const float* row = in + ((ci * d + z + kz - 1) * h + y + ky - 1) * wp + x0;
        const float* wt = w + (co0 * c + ci) * 27 + kz * 9 + ky * 3;
        _Pragma("GCC unroll 3") for (int kx = 0; kx < 3; ++kx) {
          __m256 iv[NV];
          _Pragma("GCC unroll 4") for (int v = 0; v < NV; ++v) {
            iv[v] = kMasked ? _mm256_maskload_ps(row + kx + 8 * v, mask)
                            : _mm256_loadu_ps(row + kx + 8 * v);
          }
          _Pragma("GCC unroll 4") for (int a = 0; a < kCo; ++a) {
            const __m256 wv = _mm256_broadcast_ss(wt + a * c * 27 + kx);
            _Pragma("GCC unroll 4") for (int v = 0; v < NV; ++v) {
              acc[a][v] = _mm256_fmadd_ps(iv[v], wv, acc[a][v]);
            }
          }
        }
      }
    }
  }
  _Pragma("GCC unroll 4") for (int a = 0; a < kCo; ++a) {
    float* dst = out + (((co0 + a) * d + z) * h + y) * wd + x0;
    _Pragma("GCC unroll 4") for (int v = 0; v < NV; ++v) {
      if (kMasked) {
        _mm256_maskstore_ps(dst + 8 * v, mask, acc[a][v]);
      } else {
        _mm256_storeu_ps(dst + 8 * v, acc[a][v]);
      }
    }
  }
}

// Depth planes [begin, end) of directConv3d's output, rows in blocks of 16 pixels (the fastest of
// 8..48 measured; 8 accumulators of 4 channels x 2 vectors), then 8, then a masked tail.
__attribute__((target("avx2,fma"))) void directConvPlanes(const float* in, const float* w,
                                                          float* out, int64_t c, int64_t co,
                                                          int64_t d, int64_t h, int64_t wd,
                                                          int64_t begin, int64_t end) {
  const int64_t tail = wd % 8;
  alignas(32) int32_t lanes[8];
  for (int i = 0; i < 8; ++i) lanes[i] = i < tail ? -1 : 0;
  const __m256i mask = _mm256_load_si256(reinterpret_cast<const __m256i*>(lanes));
  for (int64_t z = begin; z < end; ++z) {
    for (int64_t y = 0; y < h; ++y) {
      for (int64_t co0 = 0; co0 < co; co0 += 4) {
        int64_t x = 0;
        for (; x + 16 <= wd; x += 16)
          directConvBlock<2, false>(in, w, out, c, d, h, wd, z, y, x, co0, mask);
        for (; x + 8 <= wd; x += 8)
          directConvBlock<1, false>(in, w, out, c, d, h, wd, z, y, x, co0, mask);
        if (tail > 0) directConvBlock<1, true>(in, w, out, c, d, h, wd, z, y, x, co0, mask);
      }
    }
  }
}

torch::Tensor directConv3dForward(const torch::Tensor& input, const torch::Tensor& weight) {
  const int64_t b = input.size(0), c = input.size(1), d = input.size(2), h = input.size(3),
                wd = input.size(4), co = weight.size(0);
  const auto padded = at::constant_pad_nd(input, {1, 1}).contiguous();  // x only
  const auto w = weight.contiguous();
  auto out = torch::empty({b, co, d, h, wd}, input.options());
  forEachPlane(padded, out, d, [&](const float* in, float* o, int64_t begin, int64_t end) {
    directConvPlanes(in, w.data_ptr<float>(), o, c, co, d, h, wd, begin, end);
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

namespace {
// convTranspose3dS2 of 1, 4 or 8 output channels on rows of a multiple of 8, no gradient, as a
// direct AVX2 loop over each output's real taps (27 per 2x2x2 output block, where the phase conv
// multiplies 64, and no pixel shuffle): the default's head (8 -> 1 at 24x60x80) ~5 -> ~2.5 ms,
// its last decoder deconv (16 -> 8 at 12x30x40) ~4.5 -> ~2.2 ms, one thread
// (docs/history/2026-12-speed-log.md).
bool directConvTranspose3d(const torch::Tensor& input, const torch::Tensor& weight) {
  const int64_t co = weight.dim() == 5 ? weight.size(1) : 0;
  return hasAvx2Fma() && directEligible(input, weight) && !bf16Conv3dActive() && input.dim() == 5 &&
         weight.dim() == 5 && weight.size(0) == input.size(1) && (co == 1 || co == 4 || co == 8) &&
         weight.size(2) == 3 && weight.size(3) == 3 && weight.size(4) == 3 &&
         input.size(4) % 8 == 0;
}

// Per axis, the taps of output o (kPhaseTap): input m = o / 2 at offset 0, and m + 1 at offset 1
// when the phase has one there and m + 1 is inside.
struct TransposedTaps {
  int64_t in[2], k[2], n;
  TransposedTaps(int64_t o, int64_t size) {
    const int64_t m = o >> 1;
    const int p = static_cast<int>(o & 1);
    in[0] = m;
    k[0] = kPhaseTap[p][0];
    n = 1;
    if (kPhaseTap[p][1] >= 0 && m + 1 < size) {
      in[1] = m + 1;
      k[1] = kPhaseTap[p][1];
      n = 2;
    }
  }
};

// Output channels [co0, co0 + NC) of output row (oz, oy), outputs [2 m0, 2 m0 + 16 NV): in
// [C, D, H, W + 1] (x padded with a zero at the end), w [C, Co, 27], out [Co, 2D, 2H, 2W]. Even
// x outputs read input x = m (tap 1), odd ones m (tap 2) and m + 1 (tap 0); kSplit keeps those two
// in separate accumulators (one output channel: the FMA chains are the bound).
template <int NC, int NV, bool kSplit>
__attribute__((target("avx2,fma"))) inline void directConvTransposeBlock(
    const float* in, const float* w, float* out, int64_t c, int64_t co, int64_t d, int64_t h,
    int64_t wd, const TransposedTaps& tz, const TransposedTaps& ty, int64_t oz, int64_t oy,
    int64_t m0, int64_t co0) {
  const int64_t wp = wd + 1;
  __m256 even[NC][NV], odd[NC][NV], odd1[NC][NV];
  _Pragma("GCC unroll 8") for (int a = 0; a < NC; ++a) {
    _Pragma("GCC unroll 4") for (int v = 0; v < NV; ++v) {
      even[a][v] = _mm256_setzero_ps();
      odd[a][v] = _mm256_setzero_ps();
      odd1[a][v] = _mm256_setzero_ps();
    }
  }
  for (int64_t ci = 0; ci < c; ++ci) {
    for (int64_t i = 0; i < tz.n; ++i) {
      for (int64_t j = 0; j < ty.n; ++j) {
        const float* row = in + ((ci * d + tz.in[i]) * h + ty.in[j]) * wp + m0;
        const float* wt = w + (ci * co + co0) * 27 + tz.k[i] * 9 + ty.k[j] * 3;
        _Pragma("GCC unroll 4") for (int v = 0; v < NV; ++v) {
          const __m256 x0 = _mm256_loadu_ps(row + 8 * v), x1 = _mm256_loadu_ps(row + 8 * v + 1);
          _Pragma("GCC unroll 8") for (int a = 0; a < NC; ++a) {
            const float* k = wt + a * 27;
            even[a][v] = _mm256_fmadd_ps(x0, _mm256_broadcast_ss(k + 1), even[a][v]);
            odd[a][v] = _mm256_fmadd_ps(x0, _mm256_broadcast_ss(k + 2), odd[a][v]);
            if (kSplit) {
              odd1[a][v] = _mm256_fmadd_ps(x1, _mm256_broadcast_ss(k), odd1[a][v]);
            } else {
              odd[a][v] = _mm256_fmadd_ps(x1, _mm256_broadcast_ss(k), odd[a][v]);
            }
          }
        }
      }
    }
  }
  _Pragma("GCC unroll 8") for (int a = 0; a < NC; ++a) {
    float* dst = out + (((co0 + a) * 2 * d + oz) * 2 * h + oy) * 2 * wd + 2 * m0;
    _Pragma("GCC unroll 4") for (int v = 0; v < NV; ++v) {
      const __m256 o = kSplit ? _mm256_add_ps(odd[a][v], odd1[a][v]) : odd[a][v];
      // Interleave: [e0 o0 e1 o1 e4 o4 e5 o5], [e2 o2 e3 o3 e6 o6 e7 o7] -> 16 outputs in order.
      const __m256 lo = _mm256_unpacklo_ps(even[a][v], o), hi = _mm256_unpackhi_ps(even[a][v], o);
      _mm256_storeu_ps(dst + 16 * v, _mm256_permute2f128_ps(lo, hi, 0x20));
      _mm256_storeu_ps(dst + 16 * v + 8, _mm256_permute2f128_ps(lo, hi, 0x31));
    }
  }
}

// directConvTransposeBlock with 16-float vectors (AVX-512F): outputs [2 m0, 2 m0 + 32 NV), each
// from the same multiply-adds in the same order, so the same bits.
template <int NC, int NV, bool kSplit>
__attribute__((target("avx512f,avx2,fma"))) inline void directConvTransposeBlock512(
    const float* in, const float* w, float* out, int64_t c, int64_t co, int64_t d, int64_t h,
    int64_t wd, const TransposedTaps& tz, const TransposedTaps& ty, int64_t oz, int64_t oy,
    int64_t m0, int64_t co0) {
  const int64_t wp = wd + 1;
  __m512 even[NC][NV], odd[NC][NV], odd1[NC][NV];
  _Pragma("GCC unroll 8") for (int a = 0; a < NC; ++a) {
    _Pragma("GCC unroll 4") for (int v = 0; v < NV; ++v) {
      even[a][v] = _mm512_setzero_ps();
      odd[a][v] = _mm512_setzero_ps();
      odd1[a][v] = _mm512_setzero_ps();
    }
  }
  for (int64_t ci = 0; ci < c; ++ci) {
    for (int64_t i = 0; i < tz.n; ++i) {
      for (int64_t j = 0; j < ty.n; ++j) {
        const float* row = in + ((ci * d + tz.in[i]) * h + ty.in[j]) * wp + m0;
        const float* wt = w + (ci * co + co0) * 27 + tz.k[i] * 9 + ty.k[j] * 3;
        _Pragma("GCC unroll 4") for (int v = 0; v < NV; ++v) {
          const __m512 x0 = _mm512_loadu_ps(row + 16 * v), x1 = _mm512_loadu_ps(row + 16 * v + 1);
          _Pragma("GCC unroll 8") for (int a = 0; a < NC; ++a) {
            const float* k = wt + a * 27;
            even[a][v] = _mm512_fmadd_ps(x0, _mm512_set1_ps(k[1]), even[a][v]);
            odd[a][v] = _mm512_fmadd_ps(x0, _mm512_set1_ps(k[2]), odd[a][v]);
            if (kSplit) {
              odd1[a][v] = _mm512_fmadd_ps(x1, _mm512_set1_ps(k[0]), odd1[a][v]);
            } else {
              odd[a][v] = _mm512_fmadd_ps(x1, _mm512_set1_ps(k[0]), odd[a][v]);
            }
          }
        }
      }
    }
  }
  // Interleave even and odd outputs: lanes [e0 o0 e1 o1 ... e7 o7], [e8 o8 ... e15 o15].
  const __m512i lo_idx = _mm512_set_epi32(23, 7, 22, 6, 21, 5, 20, 4, 19, 3, 18, 2, 17, 1, 16, 0);
  const __m512i hi_idx =
      _mm512_set_epi32(31, 15, 30, 14, 29, 13, 28, 12, 27, 11, 26, 10, 25, 9, 24, 8);
  _Pragma("GCC unroll 8") for (int a = 0; a < NC; ++a) {
    float* dst = out + (((co0 + a) * 2 * d + oz) * 2 * h + oy) * 2 * wd + 2 * m0;
    _Pragma("GCC unroll 4") for (int v = 0; v < NV; ++v) {
      const __m512 o = kSplit ? _mm512_add_ps(odd[a][v], odd1[a][v]) : odd[a][v];
      _mm512_storeu_ps(dst + 32 * v, _mm512_permutex2var_ps(even[a][v], lo_idx, o));
      _mm512_storeu_ps(dst + 32 * v + 16, _mm512_permutex2var_ps(even[a][v], hi_idx, o));
    }
  }
}

// One output row (oz, oy) of directConvTransposePlanes with 16-float vectors where they fit
// (AVX-512F): returns the first input column m it left to the 8-float blocks.
__attribute__((target("avx512f,avx2,fma"))) int64_t directConvTransposeRow512(
    const float* in, const float* w, float* out, int64_t c, int64_t co, int64_t d, int64_t h,
    int64_t wd, const TransposedTaps& tz, const TransposedTaps& ty, int64_t oz, int64_t oy) {
  int64_t m = 0;
  if (co == 1) {
    for (; m + 64 <= wd; m += 64)
      directConvTransposeBlock512<1, 4, true>(in, w, out, c, co, d, h, wd, tz, ty, oz, oy, m, 0);
    for (; m + 16 <= wd; m += 16)
      directConvTransposeBlock512<1, 1, true>(in, w, out, c, co, d, h, wd, tz, ty, oz, oy, m, 0);
    return m;
  }
  const int64_t m32 = wd - wd % 32, m16 = wd - wd % 16;
  for (int64_t co0 = 0; co0 < co; co0 += 4) {
    for (m = 0; m < m32; m += 32)
      directConvTransposeBlock512<4, 2, false>(in, w, out, c, co, d, h, wd, tz, ty, oz, oy, m, co0);
    for (; m < m16; m += 16)
      directConvTransposeBlock512<4, 1, false>(in, w, out, c, co, d, h, wd, tz, ty, oz, oy, m, co0);
  }
  return m16;
}

// Output depth planes [begin, end): one output channel in blocks of 32 x outputs (split chains),
// 4 or 8 in blocks of 4 channels x 32 outputs; then 16 at a time (W is a multiple of 8).
__attribute__((target("avx2,fma"))) void directConvTransposePlanes(const float* in, const float* w,
                                                                   float* out, int64_t c,
                                                                   int64_t co, int64_t d, int64_t h,
                                                                   int64_t wd, int64_t begin,
                                                                   int64_t end) {
  const bool wide = avx512Active();  // read once: every row of the task takes the same loops
  for (int64_t oz = begin; oz < end; ++oz) {
    const TransposedTaps tz(oz, d);
    for (int64_t oy = 0; oy < 2 * h; ++oy) {
      const TransposedTaps ty(oy, h);
      const int64_t m_wide =
          wide ? directConvTransposeRow512(in, w, out, c, co, d, h, wd, tz, ty, oz, oy) : 0;
      if (co == 1) {
        int64_t m = m_wide;
        for (; m + 32 <= wd; m += 32)
          directConvTransposeBlock<1, 4, true>(in, w, out, c, co, d, h, wd, tz, ty, oz, oy, m, 0);
        for (; m < wd; m += 8)
          directConvTransposeBlock<1, 1, true>(in, w, out, c, co, d, h, wd, tz, ty, oz, oy, m, 0);
        continue;
      }
      for (int64_t co0 = 0; co0 < co; co0 += 4) {
        int64_t m = m_wide;
        for (; m + 16 <= wd; m += 16)
          directConvTransposeBlock<4, 2, false>(in, w, out, c, co, d, h, wd, tz, ty, oz, oy, m,
                                                co0);
        for (; m < wd; m += 8)
          directConvTransposeBlock<4, 1, false>(in, w, out, c, co, d, h, wd, tz, ty, oz, oy, m,
                                                co0);
      }
    }
  }
}

torch::Tensor directConvTranspose3dForward(const torch::Tensor& input,
                                           const torch::Tensor& weight) {
  const int64_t b = input.size(0), c = input.size(1), d = input.size(2), h = input.size(3),
                wd = input.size(4), co = weight.size(1);
  const auto padded = at::constant_pad_nd(input, {0, 1}).contiguous();  // x, at the far end
  const auto w = weight.contiguous();
  auto out = torch::empty({b, co, 2 * d, 2 * h, 2 * wd}, input.options());
  forEachPlane(padded, out, 2 * d, [&](const float* in, float* o, int64_t begin, int64_t end) {
    directConvTransposePlanes(in, w.data_ptr<float>(), o, c, co, d, h, wd, begin, end);
  });
  return out;
}
}  // namespace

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

namespace {
// acc[i] += sum_jk u_j[i] u_k[i] rho_|j-k| over levels j, k (|j - k| < taps) for i < n: u
// [levels, stride] (level k's row at u + k * stride). The quadratic form of softArgminMoments'
// correlated variance.
__attribute__((target_clones("arch=x86-64-v3", "default"))) void correlatedSum(
    const float* u, float* acc, int64_t levels, int64_t stride, int64_t n, const float* rho,
    int64_t taps) {
  for (int64_t k = 0; k < levels; ++k) {
    const float* __restrict uk = u + k * stride;
    for (int64_t i = 0; i < n; ++i) acc[i] += rho[0] * uk[i] * uk[i];
    for (int64_t t = 1; t < taps && k + t < levels; ++t) {
      const float* __restrict ut = u + (k + t) * stride;
      const float r2 = 2.0f * rho[t];
      for (int64_t i = 0; i < n; ++i) acc[i] += r2 * uk[i] * ut[i];
    }
  }
}

// softArgminMoments' sums over positions [begin, end) of one batch element: p [levels, plane],
// v the same shape or null; d, var [plane].
__attribute__((target_clones("arch=x86-64-v3", "default"))) void softArgminRange(
    const float* p, const float* v, float* d, float* var, int64_t levels, int64_t plane,
    int64_t begin, int64_t end, const float* rho, int64_t taps) {
  constexpr int64_t kChunk = 256;
  float mean[kChunk], acc[kChunk];
  std::vector<float> u(taps > 1 ? static_cast<size_t>(levels * kChunk) : 0);
  for (int64_t i0 = begin; i0 < end; i0 += kChunk) {
    const int64_t n = std::min(kChunk, end - i0);
    std::fill(mean, mean + n, 0.0f);
    for (int64_t k = 0; k < levels; ++k) {
      const float* __restrict pk = p + k * plane + i0;
      const float fk = static_cast<float>(k);
      for (int64_t i = 0; i < n; ++i) mean[i] += pk[i] * fk;
    }
    std::copy(mean, mean + n, d + i0);
    if (!v) continue;
    std::fill(acc, acc + n, 0.0f);
    if (taps > 1) {
      for (int64_t k = 0; k < levels; ++k) {
        const float* __restrict pk = p + k * plane + i0;
        const float* __restrict vk = v + k * plane + i0;
        float* __restrict uk = u.data() + k * kChunk;
        const float fk = static_cast<float>(k);
        for (int64_t i = 0; i < n; ++i)
          uk[i] = pk[i] * (fk - mean[i]) * std::sqrt(std::max(vk[i], 0.0f));
      }
      correlatedSum(u.data(), acc, levels, kChunk, n, rho, taps);
      for (int64_t i = 0; i < n; ++i) var[i0 + i] = std::max(acc[i], 0.0f);
      continue;
    }
    for (int64_t k = 0; k < levels; ++k) {
      const float* __restrict pk = p + k * plane + i0;
      const float* __restrict vk = v + k * plane + i0;
      const float fk = static_cast<float>(k);
      for (int64_t i = 0; i < n; ++i) {
        const float g = pk[i] * (fk - mean[i]);
        acc[i] += g * g * vk[i];
      }
    }
    std::copy(acc, acc + n, var + i0);
  }
}
}  // namespace

namespace {
// e^x for x <= 0 (Cephes' expf: 2^n e^r with |r| <= ln2 / 2 and a degree-5 polynomial, ~1 ulp);
// x is clamped to [-87.3, 0], where 2^n stays a normal float.
__attribute__((target("avx2,fma"))) inline __m256 expNonPositive(__m256 x) {
  x = _mm256_max_ps(_mm256_min_ps(x, _mm256_setzero_ps()), _mm256_set1_ps(-87.3365447504f));
  const __m256 n = _mm256_round_ps(_mm256_mul_ps(x, _mm256_set1_ps(1.44269504088896341f)),
                                   _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC);
  __m256 r = _mm256_fnmadd_ps(n, _mm256_set1_ps(0.693359375f), x);
  r = _mm256_fnmadd_ps(n, _mm256_set1_ps(-2.12194440e-4f), r);
  __m256 y = _mm256_set1_ps(1.9875691500e-4f);
  y = _mm256_fmadd_ps(y, r, _mm256_set1_ps(1.3981999507e-3f));
  y = _mm256_fmadd_ps(y, r, _mm256_set1_ps(8.3334519073e-3f));
  y = _mm256_fmadd_ps(y, r, _mm256_set1_ps(4.1665795894e-2f));
  y = _mm256_fmadd_ps(y, r, _mm256_set1_ps(1.6666665459e-1f));
  y = _mm256_fmadd_ps(y, r, _mm256_set1_ps(5.0000001201e-1f));
  y = _mm256_add_ps(_mm256_fmadd_ps(y, _mm256_mul_ps(r, r), r), _mm256_set1_ps(1.0f));
  const __m256i e =
      _mm256_slli_epi32(_mm256_add_epi32(_mm256_cvtps_epi32(n), _mm256_set1_epi32(127)), 23);
  return _mm256_mul_ps(y, _mm256_castsi256_ps(e));
}

// softArgminMoments from the cost itself for pixels [i0, i0 + 8 NV) of one batch element: the
// softmax of -cost (shifted by the pixel's least cost), its mean level and, with v, the
// delta-method variance, in three passes over the levels; buf holds the exponentials
// ([levels, 8 NV]) between the second and the third.
template <int NV>
__attribute__((target("avx2,fma"))) void softArgminBlock(const float* c, const float* v, float* d,
                                                         float* var, int64_t levels, int64_t plane,
                                                         int64_t i0, float* buf, const float* rho,
                                                         int64_t taps) {
  __m256 lo[NV], sum[NV], first[NV];
  _Pragma("GCC unroll 4") for (int j = 0; j < NV; ++j) lo[j] = _mm256_loadu_ps(c + i0 + 8 * j);
  for (int64_t k = 1; k < levels; ++k) {
    _Pragma("GCC unroll 4") for (int j = 0; j < NV; ++j) {
      lo[j] = _mm256_min_ps(lo[j], _mm256_loadu_ps(c + k * plane + i0 + 8 * j));
    }
  }
  _Pragma("GCC unroll 4") for (int j = 0; j < NV; ++j) {
    sum[j] = _mm256_setzero_ps();
    first[j] = _mm256_setzero_ps();
  }
  for (int64_t k = 0; k < levels; ++k) {
    const __m256 fk = _mm256_set1_ps(static_cast<float>(k));
    _Pragma("GCC unroll 4") for (int j = 0; j < NV; ++j) {
      const __m256 e =
          expNonPositive(_mm256_sub_ps(lo[j], _mm256_loadu_ps(c + k * plane + i0 + 8 * j)));
      sum[j] = _mm256_add_ps(sum[j], e);
      first[j] = _mm256_fmadd_ps(fk, e, first[j]);
      if (v) _mm256_storeu_ps(buf + (k * NV + j) * 8, e);
    }
  }
  __m256 inv[NV], mean[NV];
  _Pragma("GCC unroll 4") for (int j = 0; j < NV; ++j) {
    inv[j] = _mm256_div_ps(_mm256_set1_ps(1.0f), sum[j]);
    mean[j] = _mm256_mul_ps(first[j], inv[j]);
    _mm256_storeu_ps(d + i0 + 8 * j, mean[j]);
  }
  if (!v) return;
  __m256 acc[NV];
  _Pragma("GCC unroll 4") for (int j = 0; j < NV; ++j) acc[j] = _mm256_setzero_ps();
  if (taps > 1) {
    // u_k = p_k (k - d) sqrt(v_k) in place of the exponentials, then its quadratic form.
    for (int64_t k = 0; k < levels; ++k) {
      const __m256 fk = _mm256_set1_ps(static_cast<float>(k));
      _Pragma("GCC unroll 4") for (int j = 0; j < NV; ++j) {
        float* bk = buf + (k * NV + j) * 8;
        const __m256 p = _mm256_mul_ps(_mm256_loadu_ps(bk), inv[j]);
        const __m256 s = _mm256_sqrt_ps(
            _mm256_max_ps(_mm256_loadu_ps(v + k * plane + i0 + 8 * j), _mm256_setzero_ps()));
        _mm256_storeu_ps(bk, _mm256_mul_ps(_mm256_mul_ps(p, _mm256_sub_ps(fk, mean[j])), s));
      }
    }
    for (int64_t k = 0; k < levels; ++k) {
      __m256 inner[NV];
      _Pragma("GCC unroll 4") for (int j = 0; j < NV; ++j) {
        inner[j] = _mm256_mul_ps(_mm256_set1_ps(rho[0]), _mm256_loadu_ps(buf + (k * NV + j) * 8));
      }
      for (int64_t t = 1; t < taps && k + t < levels; ++t) {
        const __m256 r2 = _mm256_set1_ps(2.0f * rho[t]);
        _Pragma("GCC unroll 4") for (int j = 0; j < NV; ++j) {
          inner[j] = _mm256_fmadd_ps(r2, _mm256_loadu_ps(buf + ((k + t) * NV + j) * 8), inner[j]);
        }
      }
      _Pragma("GCC unroll 4") for (int j = 0; j < NV; ++j) {
        acc[j] = _mm256_fmadd_ps(_mm256_loadu_ps(buf + (k * NV + j) * 8), inner[j], acc[j]);
      }
    }
    // A truncated Gaussian correlation need not be positive definite: clamp rounding below 0.
    _Pragma("GCC unroll 4") for (int j = 0; j < NV; ++j) {
      _mm256_storeu_ps(var + i0 + 8 * j, _mm256_max_ps(acc[j], _mm256_setzero_ps()));
    }
    return;
  }
  for (int64_t k = 0; k < levels; ++k) {
    const __m256 fk = _mm256_set1_ps(static_cast<float>(k));
    _Pragma("GCC unroll 4") for (int j = 0; j < NV; ++j) {
      const __m256 p = _mm256_mul_ps(_mm256_loadu_ps(buf + (k * NV + j) * 8), inv[j]);
      const __m256 g = _mm256_mul_ps(p, _mm256_sub_ps(fk, mean[j]));
      acc[j] =
          _mm256_fmadd_ps(_mm256_mul_ps(g, g), _mm256_loadu_ps(v + k * plane + i0 + 8 * j), acc[j]);
    }
  }
  _Pragma("GCC unroll 4") for (int j = 0; j < NV; ++j) _mm256_storeu_ps(var + i0 + 8 * j, acc[j]);
}

// Pixels [begin, end) (multiples of 8) of one batch element, 16 at a time, then 8.
__attribute__((target("avx2,fma"))) void softArgminFromCost(const float* c, const float* v,
                                                            float* d, float* var, int64_t levels,
                                                            int64_t plane, int64_t begin,
                                                            int64_t end, const float* rho,
                                                            int64_t taps) {
  std::vector<float> buf(v ? static_cast<size_t>(levels * 16) : 0);
  int64_t i = begin;
  for (; i + 16 <= end; i += 16)
    softArgminBlock<2>(c, v, d, var, levels, plane, i, buf.data(), rho, taps);
  for (; i < end; i += 8) softArgminBlock<1>(c, v, d, var, levels, plane, i, buf.data(), rho, taps);
}
}  // namespace

std::vector<float> levelCorrelationTaps(double level_correlation, int64_t levels) {
  TORCH_CHECK(level_correlation >= 0.0 && level_correlation <= 1000.0,
              "softArgmin: the level correlation must be in [0, 1000] levels, got ",
              level_correlation);
  TORCH_CHECK(levels >= 1, "softArgmin: levels must be >= 1, got ", levels);
  if (level_correlation == 0.0) return {1.0f};
  const int64_t k =
      std::min<int64_t>(levels - 1, static_cast<int64_t>(std::ceil(3.0 * level_correlation)));
  std::vector<float> rho(static_cast<size_t>(k + 1));
  for (int64_t t = 0; t <= k; ++t) {
    const double x = static_cast<double>(t) / level_correlation;
    rho[static_cast<size_t>(t)] = static_cast<float>(std::exp(-0.5 * x * x));
  }
  return rho;
}

std::pair<torch::Tensor, torch::Tensor> softArgminMoments(const torch::Tensor& cost,
                                                          const torch::Tensor& cost_var,
                                                          double level_correlation) {
  TORCH_CHECK(cost.dim() == 4, "softArgmin: cost must be [B, D, H, W], got ", cost.sizes());
  TORCH_CHECK(!cost_var.defined() || cost_var.sizes() == cost.sizes(),
              "softArgmin: the cost variance must be ", cost.sizes(), ", got ", cost_var.sizes());
  const std::vector<float> rho = levelCorrelationTaps(level_correlation, cost.size(1));
  const auto taps = static_cast<int64_t>(rho.size());
  // With AVX2 the softmax is in the kernel too (no probability volume); else after torch's.
  const bool eligible = directEligible(cost, cost_var.defined() ? cost_var : cost);
  const bool from_cost = hasAvx2Fma() && eligible && cost.is_contiguous() && cost.size(1) >= 1 &&
                         (cost.size(2) * cost.size(3)) % 8 == 0;
  torch::Tensor prob;
  if (!from_cost) {
    prob = torch::softmax(-cost, 1);
    if (!eligible || !prob.is_contiguous()) {
      const auto k = torch::arange(cost.size(1), cost.options()).view({1, cost.size(1), 1, 1});
      auto d = (prob * k).sum(1);
      torch::Tensor var;
      if (cost_var.defined() && taps > 1) {
        const auto u = prob * (k - d.unsqueeze(1)) * cost_var.clamp_min(0.0).sqrt();
        const int64_t n = cost.size(1);
        var = rho[0] * (u * u).sum(1);
        for (int64_t t = 1; t < taps; ++t)
          var = var + 2.0 * rho[static_cast<size_t>(t)] *
                          (u.narrow(1, 0, n - t) * u.narrow(1, t, n - t)).sum(1);
        var = var.clamp_min(0.0);
      } else if (cost_var.defined()) {
        const auto g = prob * (k - d.unsqueeze(1));
        var = (g * g * cost_var).sum(1);
      }
      return {d, var};
    }
  }
  const auto& src = from_cost ? cost : prob;
  const int64_t b = cost.size(0), levels = cost.size(1), plane = cost.size(2) * cost.size(3);
  const auto v = cost_var.defined() ? cost_var.contiguous() : torch::Tensor();
  auto d = torch::empty({b, cost.size(2), cost.size(3)}, src.options());
  auto var = v.defined() ? torch::empty_like(d) : torch::Tensor();
  for (int64_t bi = 0; bi < b; ++bi) {
    const float* sp = src.data_ptr<float>() + bi * levels * plane;
    const float* vp = v.defined() ? v.data_ptr<float>() + bi * levels * plane : nullptr;
    float* dp = d.data_ptr<float>() + bi * plane;
    float* varp = var.defined() ? var.data_ptr<float>() + bi * plane : nullptr;
    if (from_cost) {
      at::parallel_for(0, plane / 8, 256, [&](int64_t begin, int64_t end) {
        softArgminFromCost(sp, vp, dp, varp, levels, plane, begin * 8, end * 8, rho.data(), taps);
      });
    } else {
      at::parallel_for(0, plane, 2048, [&](int64_t begin, int64_t end) {
        softArgminRange(sp, vp, dp, varp, levels, plane, begin, end, rho.data(), taps);
      });
    }
  }
  return {d, var};
}

torch::Tensor softArgmin(const torch::Tensor& cost) { return softArgminMoments(cost, {}).first; }

torch::Tensor lowPassNyquist(const torch::Tensor& t, int64_t dilation) {
  if (!t.defined()) return t;
  TORCH_CHECK(t.dim() == 3 && dilation >= 1,
              "lowPassNyquist: t must be [B, H, W] and the dilation >= 1, got ", t.sizes(), ", ",
              dilation);
  namespace F = torch::nn::functional;
  const auto k1 = torch::tensor({0.25f, 0.5f, 0.25f}, t.options());
  const auto k = (k1.view({3, 1}) * k1.view({1, 3})).view({1, 1, 3, 3});
  const int64_t d = dilation;
  const auto x = F::pad(t.unsqueeze(1), F::PadFuncOptions({d, d, d, d}).mode(torch::kReplicate));
  return F::conv2d(x, k, F::Conv2dFuncOptions().dilation(d)).squeeze(1);
}

torch::Tensor windowAroundMinimum(const torch::Tensor& cost, int64_t window) {
  if (window <= 0) return cost;
  TORCH_CHECK(cost.dim() == 4 && cost.scalar_type() == torch::kFloat && cost.device().is_cpu(),
              "windowAroundMinimum: cost must be a float CPU [B, D, H, W], got ", cost.sizes());
  const auto in = cost.contiguous();
  auto out = torch::empty_like(in);
  const int64_t b = in.size(0), levels = in.size(1), plane = in.size(2) * in.size(3);
  const float* src = in.data_ptr<float>();
  float* dst = out.data_ptr<float>();
  // Level-major passes over blocks of pixels (the levels of one pixel lie a plane apart).
  constexpr int64_t kBlock = 256;
  const int64_t blocks = (plane + kBlock - 1) / kBlock;
  at::parallel_for(0, b * blocks, 1, [&](int64_t begin, int64_t end) {
    std::vector<float> best_cost(kBlock);
    std::vector<int32_t> best(kBlock);
    for (int64_t t = begin; t < end; ++t) {
      const int64_t bi = t / blocks, p0 = (t % blocks) * kBlock, n = std::min(kBlock, plane - p0);
      const float* c = src + bi * levels * plane + p0;
      float* o = dst + bi * levels * plane + p0;
      for (int64_t i = 0; i < n; ++i) best_cost[i] = c[i], best[i] = 0;
      for (int64_t k = 1; k < levels; ++k) {
        const float* ck = c + k * plane;
        for (int64_t i = 0; i < n; ++i)
          if (ck[i] < best_cost[i]) best_cost[i] = ck[i], best[i] = static_cast<int32_t>(k);
      }
      for (int64_t k = 0; k < levels; ++k) {
        const float* ck = c + k * plane;
        float* ok = o + k * plane;
        for (int64_t i = 0; i < n; ++i)
          ok[i] = (k < best[i] - window || k > best[i] + window) ? 1e30f : ck[i];
      }
    }
  });
  return out;
}

namespace {
// LibTorch's source coordinate (align_corners false): (dst + 0.5) in / out - 0.5, at least 0;
// i0 = floor, i1 = the next (or i0 at the end), weights 1 - f and f.
struct LinearTaps {
  std::vector<int64_t> i0, i1;
  std::vector<float> l0, l1;
  LinearTaps(int64_t in, int64_t out) : i0(out), i1(out), l0(out), l1(out) {
    const float scale = static_cast<float>(in) / static_cast<float>(out);
    for (int64_t o = 0; o < out; ++o) {
      const float src = std::max(scale * (static_cast<float>(o) + 0.5f) - 0.5f, 0.0f);
      i0[o] = std::min(static_cast<int64_t>(src), in - 1);
      i1[o] = i0[o] + (i0[o] < in - 1 ? 1 : 0);
      l1[o] = src - static_cast<float>(i0[o]);
      l0[o] = 1.0f - l1[o];
    }
  }
};
}  // namespace

torch::Tensor upsampleBilinear(const torch::Tensor& t, int64_t h, int64_t w) {
  TORCH_CHECK(t.dim() == 3 && t.size(1) >= 1 && t.size(2) >= 1 && h >= 1 && w >= 1,
              "upsampleBilinear: t must be a non-empty [B, H, W] and the size positive, got ",
              t.sizes(), " to ", h, "x", w);
  if (!directEligible(t, t)) {
    namespace F = torch::nn::functional;
    return F::interpolate(t.unsqueeze(1), F::InterpolateFuncOptions()
                                              .size(std::vector<int64_t>{h, w})
                                              .mode(torch::kBilinear)
                                              .align_corners(false))
        .squeeze(1);
  }
  const auto src = t.contiguous();
  const int64_t b = t.size(0), ih = t.size(1), iw = t.size(2);
  const LinearTaps ty(ih, h), tx(iw, w);
  auto out = torch::empty({b, h, w}, t.options());
  const float* in = src.data_ptr<float>();
  float* o = out.data_ptr<float>();
  at::parallel_for(0, b * h, 16, [&](int64_t begin, int64_t end) {
    for (int64_t r = begin; r < end; ++r) {
      const int64_t bi = r / h, oy = r % h;
      const float* r0 = in + (bi * ih + ty.i0[oy]) * iw;
      const float* r1 = in + (bi * ih + ty.i1[oy]) * iw;
      const float a = ty.l0[oy], c = ty.l1[oy];
      float* dst = o + r * w;
      for (int64_t ox = 0; ox < w; ++ox) {
        const int64_t x0 = tx.i0[ox], x1 = tx.i1[ox];
        dst[ox] = a * (tx.l0[ox] * r0[x0] + tx.l1[ox] * r0[x1]) +
                  c * (tx.l0[ox] * r1[x0] + tx.l1[ox] * r1[x1]);
      }
    }
  });
  return out;
}

namespace {
__attribute__((target_clones("arch=x86-64-v3", "default"))) void affineReluPlane(float* x, float a,
                                                                                 float b,
                                                                                 int64_t n) {
  for (int64_t i = 0; i < n; ++i) x[i] = std::max(a * x[i] + b, 0.0f);  // NaN stays NaN
}
}  // namespace

bool affineReluInPlace(torch::Tensor& x, const std::vector<float>& scale,
                       const std::vector<float>& shift) {
  if (x.dim() < 2 || x.scalar_type() != torch::kFloat || !x.device().is_cpu() ||
      !x.is_contiguous() || x.requires_grad() || x.size(1) != static_cast<int64_t>(scale.size()) ||
      scale.size() != shift.size())
    return false;
  const int64_t c = x.size(1), planes = x.size(0) * c, n = planes > 0 ? x.numel() / planes : 0;
  float* p = x.data_ptr<float>();
  at::parallel_for(0, planes, 1, [&](int64_t begin, int64_t end) {
    for (int64_t i = begin; i < end; ++i) affineReluPlane(p + i * n, scale[i % c], shift[i % c], n);
  });
  return true;
}

}  // namespace bayes_stereo::core
