#include "bayes_stereo/runtime/volume_conv.hpp"

#include <immintrin.h>

#include <algorithm>
#include <vector>

#include "bayes_stereo/runtime/fast_ops.hpp"

namespace bayes_stereo::core {

namespace {

struct Shape {
  int64_t levels, h, w;
};

// Calls f(k, d, y) for the (kd, ky) taps of stride-1 output (od, oy) that read inside the
// volume: k the tap index of kx = 0 ((kd * 3 + ky) * 3), d and y the level and row it reads.
template <class F>
inline void forEachInsideTap(int64_t od, int64_t oy, int64_t levels, int64_t h, F&& f) {
  for (int64_t kd = 0; kd < 3; ++kd) {
    const int64_t d = od + kd - 1;
    if (d < 0 || d >= levels) continue;
    for (int64_t ky = 0; ky < 3; ++ky) {
      const int64_t y = oy + ky - 1;
      if (y < 0 || y >= h) continue;
      f((kd * 3 + ky) * 3, d, y);
    }
  }
}

// Stride 1: output rows (o, y) in [begin, end), every level, of one batch element. p, q:
// [O, 27, h, w] projections of the left and right features, readable (finite) for h*w + 2 floats
// after the array and levels + 2 before it; mod: [levels, h, w + 2], the modulation times
// [x >= d], 0 at x = -1 and x = w; out: [O, levels, h, w]. The three taps along x are one pass
// over a row, so the inner loop is contiguous and free of bounds: out-of-range taps read a zero
// modulation (times a finite value). (o, y) outermost keeps the rows it reads (3 rows of 27 taps
// of p and q) in cache across the levels. Cloned for AVX2 + FMA (x86-64-v3) and the baseline:
// the package is built for the baseline, and this loop is where wider vectors pay.
__attribute__((target_clones("arch=x86-64-v3", "default"))) void accumulateRows(
    const float* p, const float* q, const float* mod, float* out, const Shape& s, int64_t begin,
    int64_t end) {
  const int64_t h = s.h, w = s.w, plane = h * w, wp = w + 2;
  for (int64_t idx = begin; idx < end; ++idx) {
    const int64_t o = idx / h, oy = idx % h;
    for (int64_t od = 0; od < s.levels; ++od) {
      float* __restrict r = out + ((o * s.levels + od) * h + oy) * w;
      std::fill(r, r + w, 0.0f);
      forEachInsideTap(od, oy, s.levels, h, [&](int64_t k, int64_t d, int64_t y) {
        const float* m = mod + (d * h + y) * wp + 1;
        const float* a0 = p + (o * 27 + k) * plane + y * w;
        const float *a1 = a0 + plane, *a2 = a1 + plane;
        const float* b0 = q + (o * 27 + k) * plane + y * w - d;  // right x - d
        const float *b1 = b0 + plane, *b2 = b1 + plane;
        // Level d's modulation is 0 left of x = d: the taps of x < d - 1 add exact zeros.
        for (int64_t x = std::max<int64_t>(0, d - 1); x < w; ++x)
          r[x] += m[x - 1] * (a0[x - 1] + b0[x - 1]) + m[x] * (a1[x] + b1[x]) +
                  m[x + 1] * (a2[x + 1] + b2[x + 1]);
      });
    }
  }
}

// The fused stride-1 path (AVX2 + FMA). For output row (o, oy), tap k = (kd * 3 + ky) * 3 + kx
// reads row y = oy + ky - 1 of its projections only, and no other output row reads that row of
// tap k. So the 27 rows of each view's projections one output row needs are formed just before
// it, into rows of a small buffer that stays in L1, instead of two [O*27, H*W] products written
// to memory and read back (each projection row is still formed once). Left rows: w floats with
// one zero float either side (the taps x - 1 and x + 1); right rows: two zero floats either side
// (x - 1 - d reaches -2 at the first column a level reads).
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

// One stride-1 tap of an output row as accumulateRowsFused sums it: its modulation row, the
// kx = 0 projection rows (kx = 1, 2 follow at one row length each) and its level.
struct RowTap {
  const float *m, *a, *b;
  int64_t d;
};

// Columns [0, w16) of an output row, 16 at a time (AVX-512F): accumulateRowsFused's 8-column
// sums over the same taps in the same order. A 16-column block skips a tap only where it lies
// wholly left of x = d - 1; in the blocks that straddle it, the taps' columns left of it add
// exact zeros (a zero modulation times a finite value), so every column has the bits of the
// 8-column loop.
__attribute__((target("avx512f,avx2,fma"))) void accumulateRow512(const RowTap* tap, int n,
                                                                  float* r, int64_t w16,
                                                                  int64_t left_len,
                                                                  int64_t right_len) {
  for (int64_t x = 0; x < w16; x += 16) {
    __m512 acc = _mm512_setzero_ps();
    for (int t = 0; t < n; ++t) {
      if (x + 16 <= tap[t].d - 1) continue;
      const float *m = tap[t].m + x, *a = tap[t].a + x, *b = tap[t].b + x;
      acc = _mm512_fmadd_ps(_mm512_loadu_ps(m - 1),
                            _mm512_add_ps(_mm512_loadu_ps(a - 1), _mm512_loadu_ps(b - 1)), acc);
      acc = _mm512_fmadd_ps(
          _mm512_loadu_ps(m),
          _mm512_add_ps(_mm512_loadu_ps(a + left_len), _mm512_loadu_ps(b + right_len)), acc);
      acc = _mm512_fmadd_ps(_mm512_loadu_ps(m + 1),
                            _mm512_add_ps(_mm512_loadu_ps(a + 2 * left_len + 1),
                                          _mm512_loadu_ps(b + 2 * right_len + 1)),
                            acc);
    }
    _mm512_storeu_ps(r + x, acc);
  }
}

// Output rows (o, oy) in [begin, end) of one batch element, as accumulateRows, with each row's
// projections formed in `rows` (27 left rows of w + 2 floats, then 27 right rows of w + 4, pads
// zero). fl, fr: [F, h, w]; wl, wr: the [O*27, F] tap matrices; mod and out as accumulateRows.
__attribute__((target("avx2,fma"))) void accumulateRowsFused(const float* fl, const float* fr,
                                                             const float* wl, const float* wr,
                                                             int64_t nf, const float* mod,
                                                             float* out, const Shape& s,
                                                             int64_t begin, int64_t end) {
  const bool wide = avx512Active();  // read once: every row of the task takes the same loops
  const int64_t h = s.h, w = s.w, plane = h * w, wp = w + 2;
  const int64_t left_len = w + 2 * kLeftFront, right_len = w + 2 * kRightFront;
  std::vector<float> rows(static_cast<size_t>(27 * (left_len + right_len)), 0.0f);
  float* const left = rows.data();
  float* const right = left + 27 * left_len;
  for (int64_t idx = begin; idx < end; ++idx) {
    const int64_t o = idx / h, oy = idx % h;
    for (int64_t ky = 0; ky < 3; ++ky) {
      const int64_t y = oy + ky - 1;
      if (y < 0 || y >= h) continue;
      for (int64_t kd = 0; kd < 3; ++kd) {
        const int64_t k = (kd * 3 + ky) * 3;  // kx = 0
        const float* wkl[3] = {wl + (o * 27 + k) * nf, wl + (o * 27 + k + 1) * nf,
                               wl + (o * 27 + k + 2) * nf};
        const float* wkr[3] = {wr + (o * 27 + k) * nf, wr + (o * 27 + k + 1) * nf,
                               wr + (o * 27 + k + 2) * nf};
        float* dl[3] = {left + k * left_len + kLeftFront, left + (k + 1) * left_len + kLeftFront,
                        left + (k + 2) * left_len + kLeftFront};
        float* dr[3] = {right + k * right_len + kRightFront,
                        right + (k + 1) * right_len + kRightFront,
                        right + (k + 2) * right_len + kRightFront};
        projectRow<3>(wide, fl + y * w, plane, nf, w, wkl, dl);
        projectRow<3>(wide, fr + y * w, plane, nf, w, wkr, dr);
      }
    }
    const int64_t w8 = w - w % 8;
    for (int64_t od = 0; od < s.levels; ++od) {
      // The (kd, ky) taps inside the volume.
      RowTap tap[9];
      int n = 0;
      forEachInsideTap(od, oy, s.levels, h, [&](int64_t k, int64_t d, int64_t y) {
        tap[n++] = {mod + (d * h + y) * wp + 1, left + k * left_len + kLeftFront,
                    right + k * right_len + kRightFront - d /* right x - d */, d};
      });
      float* r = out + ((o * s.levels + od) * h + oy) * w;
      // Eight columns at a time, summed over the taps in a register. Level d's modulation is 0
      // left of x = d: a block wholly left of x = d - 1 adds exact zeros and is skipped, and in
      // a block that straddles it the taps left of it add exact zeros (finite reads: the
      // buffer's pads, or its previous rows).
      int64_t x8 = 0;
      if (wide) {
        x8 = w - w % 16;
        accumulateRow512(tap, n, r, x8, left_len, right_len);
      }
      for (int64_t x = x8; x < w8; x += 8) {
        __m256 acc = _mm256_setzero_ps();
        for (int t = 0; t < n; ++t) {
          if (x + 8 <= tap[t].d - 1) continue;
          const float *m = tap[t].m + x, *a = tap[t].a + x, *b = tap[t].b + x;
          acc = _mm256_fmadd_ps(_mm256_loadu_ps(m - 1),
                                _mm256_add_ps(_mm256_loadu_ps(a - 1), _mm256_loadu_ps(b - 1)), acc);
          acc = _mm256_fmadd_ps(
              _mm256_loadu_ps(m),
              _mm256_add_ps(_mm256_loadu_ps(a + left_len), _mm256_loadu_ps(b + right_len)), acc);
          acc = _mm256_fmadd_ps(_mm256_loadu_ps(m + 1),
                                _mm256_add_ps(_mm256_loadu_ps(a + 2 * left_len + 1),
                                              _mm256_loadu_ps(b + 2 * right_len + 1)),
                                acc);
        }
        _mm256_storeu_ps(r + x, acc);
      }
      for (int64_t x = w8; x < w; ++x) {
        float acc = 0.0f;
        for (int t = 0; t < n; ++t) {
          if (x < tap[t].d - 1) continue;
          const float *m = tap[t].m + x, *a = tap[t].a + x, *b = tap[t].b + x;
          acc = std::fma(m[-1], a[-1] + b[-1], acc);
          acc = std::fma(m[0], a[left_len] + b[right_len], acc);
          acc = std::fma(m[1], a[2 * left_len + 1] + b[2 * right_len + 1], acc);
        }
        r[x] = acc;
      }
    }
  }
}

// Stride 2 reads, along y and x, only one parity of the input per kernel tap: x = 2 ox + kx - 1
// is even for kx = 1 and odd for kx = 0, 2 (so is y), and the right view's x - d is even or odd
// with kx - kd. So each tap's projection is needed on a quarter of the positions, and the
// stride-2 path projects the parity-sampled features instead (ParityTaps), and reads them at
// the output resolution: contiguous rows of out_w, no subsampling.
//
// A tap's source for one view: which parity plane (class cy * 2 + cx, of [out_h, out_w]) holds
// the positions it reads, its row j within that plane's projection ([O * n_class] rows, o
// outer), and the x offset of its reads relative to ox (right view: also minus od).
struct TapSource {
  int cls = 0;
  int64_t row = 0, dx = 0;
};

// The 27 taps' sources for the left (x = 2 ox + kx - 1) and the right (x - d,
// d = 2 od + kd - 1) view, and each class's tap count.
struct ParityTaps {
  TapSource left[27], right[27];
  int64_t count_left[4] = {0, 0, 0, 0}, count_right[4] = {0, 0, 0, 0};
  torch::Tensor index_left[4], index_right[4];  // the taps of each class, ascending (int64)
  ParityTaps() {
    std::vector<int64_t> left_taps[4], right_taps[4];
    for (int kd = 0; kd < 3; ++kd)
      for (int ky = 0; ky < 3; ++ky)
        for (int kx = 0; kx < 3; ++kx) {
          const int k = (kd * 3 + ky) * 3 + kx;
          const int cy = (ky + 1) & 1;  // the parity of y = 2 oy + ky - 1
          const int e = kx - kd;        // x - d = 2 (ox - od) + e
          const int ex = e & 1;
          const int cl = cy * 2 + ((kx + 1) & 1), cr = cy * 2 + ex;
          left[k] = {cl, count_left[cl]++, kx == 0 ? -1 : 0};
          right[k] = {cr, count_right[cr]++, (e - ex) / 2};
          left_taps[cl].push_back(k);
          right_taps[cr].push_back(k);
        }
    for (int c = 0; c < 4; ++c) {
      index_left[c] = torch::tensor(left_taps[c]);
      index_right[c] = torch::tensor(right_taps[c]);
    }
  }
};

struct Stride2Shape {
  int64_t levels, h, out_d, out_h, out_w;
};

// The stride-2 counterpart of accumulateRows for output rows (o, oy) in [begin, end): p[c], q[c]
// the four parity classes' projections ([O * n_c, out_h * out_w], readable out_d + 2 floats
// before and 2 after), mod: [levels, 4, out_h, out_w + 2], the modulation's parity planes with
// a zero column on either side (x = -1 and past the end).
__attribute__((target_clones("arch=x86-64-v3", "default"))) void accumulateRowsStride2(
    const float* const* p, const float* const* q, const int64_t* rows_left,
    const int64_t* rows_right, const ParityTaps& taps, const float* mod, float* out,
    const Stride2Shape& s, int64_t begin, int64_t end) {
  const int64_t ow = s.out_w, plane = s.out_h * ow, mw = ow + 2;
  for (int64_t idx = begin; idx < end; ++idx) {
    const int64_t o = idx / s.out_h, oy = idx % s.out_h;
    for (int64_t od = 0; od < s.out_d; ++od) {
      float* __restrict r = out + ((o * s.out_d + od) * s.out_h + oy) * ow;
      std::fill(r, r + ow, 0.0f);
      for (int64_t kd = 0; kd < 3; ++kd) {
        const int64_t d = 2 * od + kd - 1;
        if (d < 0 || d >= s.levels) continue;
        // Level d's modulation is 0 left of x = d: columns ox < (d - 1) / 2 add exact zeros.
        const int64_t x0 = d > 0 ? (d - 1) / 2 : 0;
        for (int64_t ky = 0; ky < 3; ++ky) {
          const int64_t y = 2 * oy + ky - 1;
          if (y < 0 || y >= s.h) continue;
          const int64_t yy = y >> 1;  // the row within its parity plane
          const float* a[3];
          const float* b[3];
          const float* m[3];
          for (int64_t kx = 0; kx < 3; ++kx) {
            const int64_t k = (kd * 3 + ky) * 3 + kx;
            const TapSource& l = taps.left[k];
            const TapSource& rt = taps.right[k];
            a[kx] = p[l.cls] + (o * rows_left[l.cls] + l.row) * plane + yy * ow + l.dx;
            b[kx] = q[rt.cls] + (o * rows_right[rt.cls] + rt.row) * plane + yy * ow + rt.dx - od;
            m[kx] = mod + ((d * 4 + l.cls) * s.out_h + yy) * mw + 1 + l.dx;
          }
          const float *a0 = a[0], *a1 = a[1], *a2 = a[2], *b0 = b[0], *b1 = b[1], *b2 = b[2];
          const float *m0 = m[0], *m1 = m[1], *m2 = m[2];
          for (int64_t x = x0; x < ow; ++x)
            r[x] += m0[x] * (a0[x] + b0[x]) + m1[x] * (a1[x] + b1[x]) + m2[x] * (a2[x] + b2[x]);
        }
      }
    }
  }
}

// The fused stride-2 path (AVX2 + FMA): accumulateRowsStride2 with each output row's 27 + 27
// projection rows formed just before it from the parity-sampled features, as
// accumulateRowsFused does at stride 1. fs_left[c], fs_right[c]: class c's samples
// ([F, out_h * out_w]); wl, wr: [O, 27, F]; `groups`: the taps of each (ky, view) that read one
// feature row (one class), in threes. Left rows: out_w floats with one zero float either side;
// right rows: two either side.
struct TapGroups {
  // For ky and view (0 left, 1 right): up to 4 groups of up to 3 taps reading one class.
  std::vector<std::vector<int>> of[3][2];
  explicit TapGroups(const ParityTaps& taps) {
    for (int ky = 0; ky < 3; ++ky)
      for (int view = 0; view < 2; ++view) {
        std::vector<int> by_class[4];
        for (int kd = 0; kd < 3; ++kd)
          for (int kx = 0; kx < 3; ++kx) {
            const int k = (kd * 3 + ky) * 3 + kx;
            by_class[(view == 0 ? taps.left[k] : taps.right[k]).cls].push_back(k);
          }
        for (auto& c : by_class)
          for (size_t i = 0; i < c.size(); i += 3)
            of[ky][view].emplace_back(c.begin() + i, c.begin() + std::min(c.size(), i + 3));
      }
  }
};

// One stride-2 tap of an output row (kd, ky inside the volume): for each kx its modulation and
// projection rows, and the first column x0 whose taps can be nonzero.
struct Stride2Tap {
  const float *m[3], *a[3], *b[3];
  int64_t x0;
};

// Columns [0, w16) of a stride-2 output row, 16 at a time (AVX-512F): the 8-column sums of
// accumulateRowsStride2Fused over the same taps in the same order, a tap skipped only where the
// block lies wholly left of its x0 (elsewhere its columns left of x0 add exact zeros): the same
// bits.
__attribute__((target("avx512f,avx2,fma"))) void accumulateRowStride2_512(const Stride2Tap* tap,
                                                                          int n, float* r,
                                                                          int64_t w16) {
  for (int64_t x = 0; x < w16; x += 16) {
    __m512 acc = _mm512_setzero_ps();
    for (int i = 0; i < n; ++i) {
      const Stride2Tap& t = tap[i];
      if (x + 16 <= t.x0) continue;
      for (int kx = 0; kx < 3; ++kx)
        acc = _mm512_fmadd_ps(
            _mm512_loadu_ps(t.m[kx] + x),
            _mm512_add_ps(_mm512_loadu_ps(t.a[kx] + x), _mm512_loadu_ps(t.b[kx] + x)), acc);
    }
    _mm512_storeu_ps(r + x, acc);
  }
}

__attribute__((target("avx2,fma"))) void accumulateRowsStride2Fused(
    const float* const* fs_left, const float* const* fs_right, const float* wl, const float* wr,
    int64_t nf, const ParityTaps& taps, const TapGroups& groups, const float* mod, float* out,
    const Stride2Shape& s, int64_t begin, int64_t end) {
  const bool wide = avx512Active();  // read once: every row of the task takes the same loops
  const int64_t ow = s.out_w, plane = s.out_h * ow, mw = ow + 2;
  const int64_t left_len = ow + 2 * kLeftFront, right_len = ow + 2 * kRightFront;
  std::vector<float> rows(static_cast<size_t>(27 * (left_len + right_len)), 0.0f);
  float* const left = rows.data();
  float* const right = left + 27 * left_len;
  for (int64_t idx = begin; idx < end; ++idx) {
    const int64_t o = idx / s.out_h, oy = idx % s.out_h;
    for (int64_t ky = 0; ky < 3; ++ky) {
      const int64_t y = 2 * oy + ky - 1;
      if (y < 0 || y >= s.h) continue;
      const int64_t yy = y >> 1;
      for (int view = 0; view < 2; ++view) {
        for (const auto& g : groups.of[ky][view]) {
          const TapSource& src = view == 0 ? taps.left[g[0]] : taps.right[g[0]];
          const float* f = (view == 0 ? fs_left : fs_right)[src.cls] + yy * ow;
          const float* wk[3];
          float* dst[3];
          for (size_t t = 0; t < g.size(); ++t) {
            wk[t] = (view == 0 ? wl : wr) + (o * 27 + g[t]) * nf;
            dst[t] = view == 0 ? left + g[t] * left_len + kLeftFront
                               : right + g[t] * right_len + kRightFront;
          }
          if (g.size() == 3)
            projectRow<3>(wide, f, plane, nf, ow, wk, dst);
          else if (g.size() == 2)
            projectRow<2>(wide, f, plane, nf, ow, wk, dst);
          else
            projectRow<1>(wide, f, plane, nf, ow, wk, dst);
        }
      }
    }
    const int64_t w8 = ow - ow % 8;
    for (int64_t od = 0; od < s.out_d; ++od) {
      // The (kd, ky) taps inside the volume.
      Stride2Tap tap[9];
      int n = 0;
      for (int64_t kd = 0; kd < 3; ++kd) {
        const int64_t d = 2 * od + kd - 1;
        if (d < 0 || d >= s.levels) continue;
        for (int64_t ky = 0; ky < 3; ++ky) {
          const int64_t y = 2 * oy + ky - 1;
          if (y < 0 || y >= s.h) continue;
          const int64_t yy = y >> 1;  // the row within its parity plane
          Stride2Tap& t = tap[n++];
          // Level d's modulation is 0 left of x = d: columns ox < (d - 1) / 2 add exact zeros.
          t.x0 = d > 0 ? (d - 1) / 2 : 0;
          for (int64_t kx = 0; kx < 3; ++kx) {
            const int64_t k = (kd * 3 + ky) * 3 + kx;
            const TapSource& l = taps.left[k];
            const TapSource& rt = taps.right[k];
            t.a[kx] = left + k * left_len + kLeftFront + l.dx;
            t.b[kx] = right + k * right_len + kRightFront + rt.dx - od;
            t.m[kx] = mod + ((d * 4 + l.cls) * s.out_h + yy) * mw + 1 + l.dx;
          }
        }
      }
      float* r = out + ((o * s.out_d + od) * s.out_h + oy) * ow;
      // Eight columns at a time, summed over the taps in a register; a block wholly left of a
      // tap's x0 is skipped, and in one that straddles it the columns left of it add exact
      // zeros (finite reads: the buffer's pads or its previous rows).
      int64_t x8 = 0;
      if (wide) {
        x8 = ow - ow % 16;
        accumulateRowStride2_512(tap, n, r, x8);
      }
      for (int64_t x = x8; x < w8; x += 8) {
        __m256 acc = _mm256_setzero_ps();
        for (int i = 0; i < n; ++i) {
          const Stride2Tap& t = tap[i];
          if (x + 8 <= t.x0) continue;
          for (int kx = 0; kx < 3; ++kx)
            acc = _mm256_fmadd_ps(
                _mm256_loadu_ps(t.m[kx] + x),
                _mm256_add_ps(_mm256_loadu_ps(t.a[kx] + x), _mm256_loadu_ps(t.b[kx] + x)), acc);
        }
        _mm256_storeu_ps(r + x, acc);
      }
      for (int64_t x = w8; x < ow; ++x) {
        float acc = 0.0f;
        for (int i = 0; i < n; ++i) {
          const Stride2Tap& t = tap[i];
          if (x < t.x0) continue;
          for (int kx = 0; kx < 3; ++kx) acc = std::fma(t.m[kx][x], t.a[kx][x] + t.b[kx][x], acc);
        }
        r[x] = acc;
      }
    }
  }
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
torch::Tensor tapMatrix(const torch::Tensor& weight, int64_t half, int64_t f) {
  return weight.narrow(1, half * f, f).permute({0, 2, 3, 4, 1}).reshape({-1, f}).contiguous();
}

// [C, H, W] -> the [C, out_h * out_w] samples at (2 Y + cy, 2 X + cx), zero where past the end.
torch::Tensor paritySamples(const torch::Tensor& t, int64_t cy, int64_t cx, int64_t out_h,
                            int64_t out_w) {
  const int64_t h = t.size(-2), w = t.size(-1);
  const auto src = t.slice(-2, cy, h, 2).slice(-1, cx, w, 2);
  auto dst = torch::zeros({t.size(0), out_h, out_w});
  dst.narrow(1, 0, src.size(1)).narrow(2, 0, src.size(2)).copy_(src);
  return dst.view({t.size(0), out_h * out_w});
}

torch::Tensor costVolumeConv3dStride2(const torch::Tensor& fl, const torch::Tensor& fr,
                                      int64_t levels, const torch::Tensor& modulation,
                                      const torch::Tensor& weight) {
  static const ParityTaps taps;
  const int64_t b = fl.size(0), f = fl.size(1), h = fl.size(2), w = fl.size(3);
  const int64_t o = weight.size(0);
  const Stride2Shape s{levels, h, (levels - 1) / 2 + 1, (h - 1) / 2 + 1, (w - 1) / 2 + 1};
  const int64_t plane = s.out_h * s.out_w, front = s.out_d + 2, back = 2;
  auto out = torch::empty({b, o, s.out_d, s.out_h, s.out_w}, fl.options());
  const auto all_l = tapMatrix(weight, 0, f).view({o, 27, f});
  const auto all_r = tapMatrix(weight, 1, f).view({o, 27, f});
  // The modulation's parity planes: [B, levels, 4, out_h, out_w + 2], x = -1 at column 0.
  auto mod = torch::zeros({b, levels, 4, s.out_h, s.out_w + 2});
  for (int c = 0; c < 4; ++c) {
    const int64_t cy = c >> 1, cx = c & 1;
    // modulation's column x + 1 holds x.
    const auto src = modulation.slice(2, cy, h, 2).slice(3, 1 + cx, w + 1, 2);
    mod.select(2, c).narrow(2, 0, src.size(2)).narrow(3, 1, src.size(3)).copy_(src);
  }
  if (hasAvx2Fma()) {
    static const TapGroups groups(taps);
    const float *pl = all_l.data_ptr<float>(), *pr = all_r.data_ptr<float>();
    for (int64_t bi = 0; bi < b; ++bi) {
      torch::Tensor sl[4], sr[4];
      const float* fsl[4];
      const float* fsr[4];
      for (int c = 0; c < 4; ++c) {
        sl[c] = paritySamples(fl[bi], c >> 1, c & 1, s.out_h, s.out_w);
        sr[c] = paritySamples(fr[bi], c >> 1, c & 1, s.out_h, s.out_w);
        fsl[c] = sl[c].data_ptr<float>();
        fsr[c] = sr[c].data_ptr<float>();
      }
      const float* mp = mod[bi].data_ptr<float>();
      float* op = out[bi].data_ptr<float>();
      at::parallel_for(0, o * s.out_h, 1, [&](int64_t begin, int64_t end) {
        accumulateRowsStride2Fused(fsl, fsr, pl, pr, f, taps, groups, mp, op, s, begin, end);
      });
    }
    return out;
  }
  // Each class's rows of the two [O*27, F] tap matrices (o outer, its taps ascending).
  torch::Tensor wl[4], wr[4];
  for (int c = 0; c < 4; ++c) {
    wl[c] = all_l.index_select(1, taps.index_left[c]).reshape({-1, f});
    wr[c] = all_r.index_select(1, taps.index_right[c]).reshape({-1, f});
  }
  std::vector<PaddedMatrix> p, q;
  int64_t rows_left[4], rows_right[4];
  for (int c = 0; c < 4; ++c) {
    rows_left[c] = taps.count_left[c];
    rows_right[c] = taps.count_right[c];
    p.emplace_back(o * rows_left[c], plane, front, back);
    q.emplace_back(o * rows_right[c], plane, front, back);
  }
  for (int64_t bi = 0; bi < b; ++bi) {
    const float* pp[4];
    const float* qp[4];
    for (int c = 0; c < 4; ++c) {
      const int64_t cy = c >> 1, cx = c & 1;
      torch::mm_out(p[c].view, wl[c], paritySamples(fl[bi], cy, cx, s.out_h, s.out_w));
      torch::mm_out(q[c].view, wr[c], paritySamples(fr[bi], cy, cx, s.out_h, s.out_w));
      pp[c] = p[c].view.data_ptr<float>();
      qp[c] = q[c].view.data_ptr<float>();
    }
    const float* mp = mod[bi].data_ptr<float>();
    float* op = out[bi].data_ptr<float>();
    at::parallel_for(0, o * s.out_h, 1, [&](int64_t begin, int64_t end) {
      accumulateRowsStride2(pp, qp, rows_left, rows_right, taps, mp, op, s, begin, end);
    });
  }
  return out;
}

}  // namespace

torch::Tensor costVolumeConv3d(const torch::Tensor& fl, const torch::Tensor& fr, int64_t levels,
                               const torch::Tensor& modulation, const torch::Tensor& weight,
                               int64_t stride) {
  TORCH_CHECK(fl.dim() == 4 && fl.sizes() == fr.sizes() && fl.scalar_type() == torch::kFloat &&
                  fr.scalar_type() == torch::kFloat && fl.device().is_cpu() && fr.device().is_cpu(),
              "costVolumeConv3d: fl/fr must be float CPU [B,F,H,W] of one shape, got ", fl.sizes(),
              " and ", fr.sizes());
  TORCH_CHECK(levels >= 1, "costVolumeConv3d: levels must be >= 1, got ", levels);
  TORCH_CHECK(stride == 1 || stride == 2, "costVolumeConv3d: stride must be 1 or 2, got ", stride);
  const int64_t b = fl.size(0), f = fl.size(1), h = fl.size(2), w = fl.size(3);
  TORCH_CHECK(weight.dim() == 5 && weight.size(1) == 2 * f && weight.size(2) == 3 &&
                  weight.size(3) == 3 && weight.size(4) == 3 &&
                  weight.scalar_type() == torch::kFloat && weight.device().is_cpu(),
              "costVolumeConv3d: weight must be float [O,", 2 * f, ",3,3,3], got ", weight.sizes());
  const std::vector<int64_t> plane{b, levels, h, w + 2};
  TORCH_CHECK(modulation.sizes() == plane && modulation.scalar_type() == torch::kFloat &&
                  modulation.is_contiguous(),
              "costVolumeConv3d: modulation must be costVolumeModulation()'s contiguous float ",
              at::IntArrayRef(plane), ", got ", modulation.sizes());
  torch::NoGradGuard no_grad;
  if (stride == 2) return costVolumeConv3dStride2(fl, fr, levels, modulation, weight);
  const int64_t o = weight.size(0);
  const Shape s{levels, h, w};
  auto out = torch::empty({b, o, levels, h, w}, fl.options());
  const auto wl = tapMatrix(weight, 0, f), wr = tapMatrix(weight, 1, f);
  if (hasAvx2Fma()) {
    const float *pl = wl.data_ptr<float>(), *pr = wr.data_ptr<float>();
    for (int64_t bi = 0; bi < b; ++bi) {
      const auto l = fl[bi].contiguous(), r = fr[bi].contiguous();
      const float *lp = l.data_ptr<float>(), *rp = r.data_ptr<float>();
      const float* mp = modulation[bi].data_ptr<float>();
      float* op = out[bi].data_ptr<float>();
      at::parallel_for(0, o * h, 1, [&](int64_t begin, int64_t end) {
        accumulateRowsFused(lp, rp, pl, pr, f, mp, op, s, begin, end);
      });
    }
    return out;
  }
  const int64_t rows = o * 27, front = levels + 2, back = 2;
  PaddedMatrix p(rows, h * w, front, back), q(rows, h * w, front, back);
  for (int64_t bi = 0; bi < b; ++bi) {
    torch::mm_out(p.view, wl, fl[bi].reshape({f, h * w}));  // [O*27, H*W]
    torch::mm_out(q.view, wr, fr[bi].reshape({f, h * w}));
    const float* pp = p.view.data_ptr<float>();
    const float* qp = q.view.data_ptr<float>();
    const float* mp = modulation[bi].data_ptr<float>();
    float* op = out[bi].data_ptr<float>();
    at::parallel_for(0, o * h, 1, [&](int64_t begin, int64_t end) {
      accumulateRows(pp, qp, mp, op, s, begin, end);
    });
  }
  return out;
}

torch::Tensor costVolumeModulation(const torch::Tensor& modulation, int64_t b, int64_t levels,
                                   int64_t h, int64_t w) {
  const std::vector<int64_t> plane{b, 1, levels, h, w};
  TORCH_CHECK(!modulation.defined() ||
                  (modulation.sizes() == plane && modulation.scalar_type() == torch::kFloat),
              "costVolumeModulation: modulation must be float ", at::IntArrayRef(plane), ", got ",
              modulation.sizes());
  torch::NoGradGuard no_grad;
  auto mod = torch::zeros({b, levels, h, w + 2});
  const auto mask = (torch::arange(w).view({1, 1, w}) >= torch::arange(levels).view({levels, 1, 1}))
                        .to(torch::kFloat);
  auto inner = mod.narrow(3, 1, w);
  if (modulation.defined())
    torch::mul_out(inner, modulation.select(1, 0), mask);
  else
    inner.copy_(mask.expand({b, levels, h, w}));
  return mod;
}

}  // namespace bayes_stereo::core
