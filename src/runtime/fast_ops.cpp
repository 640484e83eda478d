#include "bayes_stereo/runtime/fast_ops.hpp"

#include <immintrin.h>

#include <algorithm>
#include <cmath>
#include <vector>

#include "fast_ops_common.hpp"

namespace bayes_stereo::core {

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

// The delta-method variance of softArgminBlock over levels [kb, ke] only: buf holds the
// exponentials of those levels ([ke - kb + 1, 8 NV], level kb first), inv their sums' inverse
// and mean the mean level. With kb = 0, ke = levels - 1 it is softArgminBlock's own tail.
template <int NV>
__attribute__((target("avx2,fma"))) void softArgminVarianceTail(
    const float* v, float* var, int64_t plane, int64_t i0, float* buf, const __m256* inv,
    const __m256* mean, const float* rho, int64_t taps, int64_t kb, int64_t ke) {
  __m256 acc[NV];
  _Pragma("GCC unroll 4") for (int j = 0; j < NV; ++j) acc[j] = _mm256_setzero_ps();
  if (taps > 1) {
    for (int64_t k = kb; k <= ke; ++k) {
      const __m256 fk = _mm256_set1_ps(static_cast<float>(k));
      _Pragma("GCC unroll 4") for (int j = 0; j < NV; ++j) {
        float* bk = buf + ((k - kb) * NV + j) * 8;
        const __m256 p = _mm256_mul_ps(_mm256_loadu_ps(bk), inv[j]);
        const __m256 s = _mm256_sqrt_ps(
            _mm256_max_ps(_mm256_loadu_ps(v + k * plane + i0 + 8 * j), _mm256_setzero_ps()));
        _mm256_storeu_ps(bk, _mm256_mul_ps(_mm256_mul_ps(p, _mm256_sub_ps(fk, mean[j])), s));
      }
    }
    for (int64_t k = kb; k <= ke; ++k) {
      __m256 inner[NV];
      _Pragma("GCC unroll 4") for (int j = 0; j < NV; ++j) {
        inner[j] =
            _mm256_mul_ps(_mm256_set1_ps(rho[0]), _mm256_loadu_ps(buf + ((k - kb) * NV + j) * 8));
      }
      for (int64_t t = 1; t < taps && k + t <= ke; ++t) {
        const __m256 r2 = _mm256_set1_ps(2.0f * rho[t]);
        _Pragma("GCC unroll 4") for (int j = 0; j < NV; ++j) {
          inner[j] =
              _mm256_fmadd_ps(r2, _mm256_loadu_ps(buf + ((k - kb + t) * NV + j) * 8), inner[j]);
        }
      }
      _Pragma("GCC unroll 4") for (int j = 0; j < NV; ++j) {
        acc[j] = _mm256_fmadd_ps(_mm256_loadu_ps(buf + ((k - kb) * NV + j) * 8), inner[j], acc[j]);
      }
    }
    // A truncated Gaussian correlation need not be positive definite: clamp rounding below 0.
    _Pragma("GCC unroll 4") for (int j = 0; j < NV; ++j) {
      _mm256_storeu_ps(var + i0 + 8 * j, _mm256_max_ps(acc[j], _mm256_setzero_ps()));
    }
    return;
  }
  for (int64_t k = kb; k <= ke; ++k) {
    const __m256 fk = _mm256_set1_ps(static_cast<float>(k));
    _Pragma("GCC unroll 4") for (int j = 0; j < NV; ++j) {
      const __m256 p = _mm256_mul_ps(_mm256_loadu_ps(buf + ((k - kb) * NV + j) * 8), inv[j]);
      const __m256 g = _mm256_mul_ps(p, _mm256_sub_ps(fk, mean[j]));
      acc[j] =
          _mm256_fmadd_ps(_mm256_mul_ps(g, g), _mm256_loadu_ps(v + k * plane + i0 + 8 * j), acc[j]);
    }
  }
  _Pragma("GCC unroll 4") for (int j = 0; j < NV; ++j) _mm256_storeu_ps(var + i0 + 8 * j, acc[j]);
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
  if (v) softArgminVarianceTail<NV>(v, var, plane, i0, buf, inv, mean, rho, taps, 0, levels - 1);
}

// softArgminBlock of windowAroundMinimum(c, window) for pixels [i0, i0 + 8 NV) of one batch
// element without the windowed copy: the least cost and its first level in one pass, then the
// exponentials of the levels [k0, k1] that some pixel of the block has in its window. A level
// outside a pixel's window held 1e30 there, whose exponential (the clamp at -87.3) is the
// constant `e0`: it is added as before, so the mean keeps its bits. The variance reads levels
// [k0, k1] only: outside them p_k = e0 / sum < 1.2e-38, whose terms were exactly 0 without
// level correlation (g^2 underflows) and below 1e-28 levels^2 with it.
template <int NV>
__attribute__((target("avx2,fma"))) void softArgminWindowBlock(const float* c, const float* v,
                                                               float* d, float* var, int64_t levels,
                                                               int64_t plane, int64_t i0,
                                                               int64_t window, float* buf,
                                                               const float* rho, int64_t taps) {
  __m256 lo[NV], best[NV], sum[NV], first[NV];
  _Pragma("GCC unroll 4") for (int j = 0; j < NV; ++j) {
    lo[j] = _mm256_loadu_ps(c + i0 + 8 * j);
    best[j] = _mm256_setzero_ps();
  }
  for (int64_t k = 1; k < levels; ++k) {
    const __m256 fk = _mm256_set1_ps(static_cast<float>(k));
    _Pragma("GCC unroll 4") for (int j = 0; j < NV; ++j) {
      const __m256 ck = _mm256_loadu_ps(c + k * plane + i0 + 8 * j);
      const __m256 less = _mm256_cmp_ps(ck, lo[j], _CMP_LT_OQ);  // the first minimum, as the copy
      lo[j] = _mm256_blendv_ps(lo[j], ck, less);
      best[j] = _mm256_blendv_ps(best[j], fk, less);
    }
  }
  float lanes[8 * NV];
  _Pragma("GCC unroll 4") for (int j = 0; j < NV; ++j) _mm256_storeu_ps(lanes + 8 * j, best[j]);
  const auto [bmin, bmax] = std::minmax_element(lanes, lanes + 8 * NV);
  const int64_t k0 = std::max<int64_t>(0, static_cast<int64_t>(*bmin) - window);
  const int64_t k1 = std::min<int64_t>(levels - 1, static_cast<int64_t>(*bmax) + window);
  const __m256 e0 = expNonPositive(_mm256_set1_ps(-1e30f)), w = _mm256_set1_ps(window);
  _Pragma("GCC unroll 4") for (int j = 0; j < NV; ++j) {
    sum[j] = _mm256_setzero_ps();
    first[j] = _mm256_setzero_ps();
  }
  for (int64_t k = 0; k < levels; ++k) {
    const __m256 fk = _mm256_set1_ps(static_cast<float>(k));
    _Pragma("GCC unroll 4") for (int j = 0; j < NV; ++j) {
      __m256 e = e0;
      if (k >= k0 && k <= k1) {
        const __m256 in = _mm256_and_ps(_mm256_cmp_ps(fk, _mm256_sub_ps(best[j], w), _CMP_GE_OQ),
                                        _mm256_cmp_ps(fk, _mm256_add_ps(best[j], w), _CMP_LE_OQ));
        const __m256 ek =
            expNonPositive(_mm256_sub_ps(lo[j], _mm256_loadu_ps(c + k * plane + i0 + 8 * j)));
        e = _mm256_blendv_ps(e0, ek, in);
        if (v) _mm256_storeu_ps(buf + ((k - k0) * NV + j) * 8, e);
      }
      sum[j] = _mm256_add_ps(sum[j], e);
      first[j] = _mm256_fmadd_ps(fk, e, first[j]);
    }
  }
  __m256 inv[NV], mean[NV];
  _Pragma("GCC unroll 4") for (int j = 0; j < NV; ++j) {
    inv[j] = _mm256_div_ps(_mm256_set1_ps(1.0f), sum[j]);
    mean[j] = _mm256_mul_ps(first[j], inv[j]);
    _mm256_storeu_ps(d + i0 + 8 * j, mean[j]);
  }
  if (v) softArgminVarianceTail<NV>(v, var, plane, i0, buf, inv, mean, rho, taps, k0, k1);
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

std::pair<torch::Tensor, torch::Tensor> windowedSoftArgminMoments(const torch::Tensor& cost,
                                                                  const torch::Tensor& cost_var,
                                                                  int64_t window,
                                                                  double level_correlation) {
  TORCH_CHECK(cost.dim() == 4, "windowedSoftArgmin: cost must be [B, D, H, W], got ", cost.sizes());
  TORCH_CHECK(!cost_var.defined() || cost_var.sizes() == cost.sizes(),
              "windowedSoftArgmin: the cost variance must be ", cost.sizes(), ", got ",
              cost_var.sizes());
  const int64_t b = cost.size(0), levels = cost.size(1), plane = cost.size(2) * cost.size(3);
  const auto& other = cost_var.defined() ? cost_var : cost;
  if (window <= 0 || !hasAvx2Fma() || !directEligible(cost, other) || !cost.is_contiguous() ||
      levels < 1 || plane % 8 != 0 || levels > (1 << 24))
    return softArgminMoments(windowAroundMinimum(cost, window), cost_var, level_correlation);
  const std::vector<float> rho = levelCorrelationTaps(level_correlation, levels);
  const auto taps = static_cast<int64_t>(rho.size());
  const auto v = cost_var.defined() ? cost_var.contiguous() : torch::Tensor();
  auto d = torch::empty({b, cost.size(2), cost.size(3)}, cost.options());
  auto var = v.defined() ? torch::empty_like(d) : torch::Tensor();
  for (int64_t bi = 0; bi < b; ++bi) {
    const float* cp = cost.data_ptr<float>() + bi * levels * plane;
    const float* vp = v.defined() ? v.data_ptr<float>() + bi * levels * plane : nullptr;
    float* dp = d.data_ptr<float>() + bi * plane;
    float* varp = var.defined() ? var.data_ptr<float>() + bi * plane : nullptr;
    at::parallel_for(0, plane / 8, 256, [&](int64_t begin, int64_t end) {
      std::vector<float> buf(vp ? static_cast<size_t>(levels * 16) : 0);
      int64_t i = begin * 8;
      for (; i + 16 <= end * 8; i += 16)
        softArgminWindowBlock<2>(cp, vp, dp, varp, levels, plane, i, window, buf.data(), rho.data(),
                                 taps);
      for (; i < end * 8; i += 8)
        softArgminWindowBlock<1>(cp, vp, dp, varp, levels, plane, i, window, buf.data(), rho.data(),
                                 taps);
    });
  }
  return {d, var};
}

torch::Tensor windowedSoftArgmin(const torch::Tensor& cost, int64_t window) {
  return windowedSoftArgminMoments(cost, {}, window).first;
}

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
