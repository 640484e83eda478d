#pragma once
// The pieces both cost-volume conv paths share (volume_conv.cpp: stride 1,
// volume_conv_stride2.cpp: stride 2): the AVX2 / AVX-512F projection of feature rows onto tap
// rows, and the padded matrices and tap matrices of the unfused loops. Internal to the runtime
// library, not installed. Everything here has internal linkage (an anonymous namespace, each
// includer its own copy), as when both paths lived in one file: the hot loops keep inlining them.

#include <immintrin.h>
#include <torch/torch.h>

#include <algorithm>
#include <cmath>

namespace bayes_stereo::core {
namespace {

// The fused paths' row buffers (one output row's 27 + 27 projection rows): left rows have one
// zero float either side (the taps x - 1 and x + 1), right rows two (x - 1 - d reaches -2 at the
// first column a level reads).
constexpr int64_t kLeftFront = 1, kRightFront = 2;

// dst[t][x] = sum_c wk[t][c] f[c * plane + x], x in [0, w), for N <= 3 taps t that read the same
// feature row: 16 columns at a time in 2N accumulators (each feature load serves the N taps).
template <int N>
__attribute__((target("avx2,fma"))) void projectTaps(const float* f, int64_t plane, int64_t nf,
                                                     int64_t w, const float* const* wk,
                                                     float* const* dst) {
  int64_t x = 0;
  for (; x + 16 <= w; x += 16) {
    __m256 lo[N], hi[N];
    for (int t = 0; t < N; ++t) lo[t] = hi[t] = _mm256_setzero_ps();
    for (int64_t c = 0; c < nf; ++c) {
      const float* fc = f + c * plane + x;
      const __m256 v0 = _mm256_loadu_ps(fc), v1 = _mm256_loadu_ps(fc + 8);
      for (int t = 0; t < N; ++t) {
        const __m256 wt = _mm256_broadcast_ss(wk[t] + c);
        lo[t] = _mm256_fmadd_ps(wt, v0, lo[t]);
        hi[t] = _mm256_fmadd_ps(wt, v1, hi[t]);
      }
    }
    for (int t = 0; t < N; ++t) {
      _mm256_storeu_ps(dst[t] + x, lo[t]);
      _mm256_storeu_ps(dst[t] + x + 8, hi[t]);
    }
  }
  for (; x + 8 <= w; x += 8) {
    __m256 acc[N];
    for (int t = 0; t < N; ++t) acc[t] = _mm256_setzero_ps();
    for (int64_t c = 0; c < nf; ++c) {
      const __m256 v = _mm256_loadu_ps(f + c * plane + x);
      for (int t = 0; t < N; ++t)
        acc[t] = _mm256_fmadd_ps(_mm256_broadcast_ss(wk[t] + c), v, acc[t]);
    }
    for (int t = 0; t < N; ++t) _mm256_storeu_ps(dst[t] + x, acc[t]);
  }
  for (; x < w; ++x)
    for (int t = 0; t < N; ++t) {
      float acc = 0.0f;
      for (int64_t c = 0; c < nf; ++c) acc = std::fma(wk[t][c], f[c * plane + x], acc);
      dst[t][x] = acc;
    }
}

// projectTaps 32 and 16 columns at a time in 16-float vectors (AVX-512F), the rest as
// projectTaps does: each column is the same multiply-adds in the same order, the same bits.
template <int N>
__attribute__((target("avx512f,avx2,fma"))) void projectTaps512(const float* f, int64_t plane,
                                                                int64_t nf, int64_t w,
                                                                const float* const* wk,
                                                                float* const* dst) {
  int64_t x = 0;
  for (; x + 32 <= w; x += 32) {
    __m512 lo[N], hi[N];
    for (int t = 0; t < N; ++t) lo[t] = hi[t] = _mm512_setzero_ps();
    for (int64_t c = 0; c < nf; ++c) {
      const float* fc = f + c * plane + x;
      const __m512 v0 = _mm512_loadu_ps(fc), v1 = _mm512_loadu_ps(fc + 16);
      for (int t = 0; t < N; ++t) {
        const __m512 wt = _mm512_set1_ps(wk[t][c]);
        lo[t] = _mm512_fmadd_ps(wt, v0, lo[t]);
        hi[t] = _mm512_fmadd_ps(wt, v1, hi[t]);
      }
    }
    for (int t = 0; t < N; ++t) {
      _mm512_storeu_ps(dst[t] + x, lo[t]);
      _mm512_storeu_ps(dst[t] + x + 16, hi[t]);
    }
  }
  for (; x + 16 <= w; x += 16) {
    __m512 acc[N];
    for (int t = 0; t < N; ++t) acc[t] = _mm512_setzero_ps();
    for (int64_t c = 0; c < nf; ++c) {
      const __m512 v = _mm512_loadu_ps(f + c * plane + x);
      for (int t = 0; t < N; ++t) acc[t] = _mm512_fmadd_ps(_mm512_set1_ps(wk[t][c]), v, acc[t]);
    }
    for (int t = 0; t < N; ++t) _mm512_storeu_ps(dst[t] + x, acc[t]);
  }
  if (x == w) return;
  const float* rest_w[N];
  float* rest_dst[N];
  for (int t = 0; t < N; ++t) {
    rest_w[t] = wk[t];
    rest_dst[t] = dst[t] + x;
  }
  projectTaps<N>(f + x, plane, nf, w - x, rest_w, rest_dst);
}

// The projection rows of N <= 3 taps that read one feature row, 16 floats at a time when
// `wide` (the AVX-512 loops run).
template <int N>
__attribute__((target("avx2,fma"))) inline void projectRow(bool wide, const float* f, int64_t plane,
                                                           int64_t nf, int64_t w,
                                                           const float* const* wk,
                                                           float* const* dst) {
  if (wide)
    projectTaps512<N>(f, plane, nf, w, wk, dst);
  else
    projectTaps<N>(f, plane, nf, w, wk, dst);
}

// A [rows, cols] float matrix with `front` and `back` zeroed floats around it (the reads of
// accumulateRows past a row's ends).
struct PaddedMatrix {
  torch::Tensor buffer, view;
  PaddedMatrix(int64_t rows, int64_t cols, int64_t front, int64_t back) {
    buffer = torch::empty({front + rows * cols + back});
    buffer.narrow(0, 0, front).zero_();
    buffer.narrow(0, front + rows * cols, back).zero_();
    view = buffer.narrow(0, front, rows * cols).view({rows, cols});
  }
};

// [O, 2F, 3, 3, 3] -> the [O*27, F] matrix of one half (left: 0, right: 1), row o*27 + k.
inline torch::Tensor tapMatrix(const torch::Tensor& weight, int64_t half, int64_t f) {
  return weight.narrow(1, half * f, f).permute({0, 2, 3, 4, 1}).reshape({-1, f}).contiguous();
}

}  // namespace
}  // namespace bayes_stereo::core
