#include "direct_conv.hpp"

#include <immintrin.h>

#include <algorithm>
#include <vector>

#include "fast_ops_common.hpp"

namespace bayes_stereo::core {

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

namespace {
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
}  // namespace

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

namespace {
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
}  // namespace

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

}  // namespace bayes_stereo::core
