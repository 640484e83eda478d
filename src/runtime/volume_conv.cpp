#include "bayes_stereo/runtime/volume_conv.hpp"

#include <immintrin.h>

#include <algorithm>
#include <vector>

#include "bayes_stereo/runtime/fast_ops.hpp"
#include "volume_conv_kernels.hpp"
#include "volume_conv_stride2.hpp"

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
// (x - 1 - d reaches -2 at the first column a level reads): kLeftFront and kRightFront in
// volume_conv_kernels.hpp.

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

// The 27 + 27 projection rows output row (o, oy) reads, into `left` (27 rows of left_len floats)
// and `right` (27 of right_len): for each row y = oy + ky - 1 inside the volume, its three kd
// taps' three kx rows.
__attribute__((target("avx2,fma"))) inline void projectOutputRow(
    bool wide, const float* fl, const float* fr, const float* wl, const float* wr, int64_t nf,
    int64_t o, int64_t oy, int64_t h, int64_t w, float* left, float* right) {
  const int64_t plane = h * w, left_len = w + 2 * kLeftFront, right_len = w + 2 * kRightFront;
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
}

// Columns [x8, w) of an output row: eight at a time up to w8, then one at a time, summed over
// the n taps in a register in tap order. Level d's modulation is 0 left of x = d: a block wholly
// left of x = d - 1 adds exact zeros and is skipped, and in a block that straddles it the taps
// left of it add exact zeros (finite reads: the buffer's pads, or its previous rows).
__attribute__((target("avx2,fma"))) inline void accumulateRowTail(const RowTap* tap, int n,
                                                                  float* r, int64_t x8, int64_t w8,
                                                                  int64_t w, int64_t left_len,
                                                                  int64_t right_len) {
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

// Output rows (o, oy) in [begin, end) of one batch element, as accumulateRows, with each row's
// projections formed in `rows` (27 left rows of w + 2 floats, then 27 right rows of w + 4, pads
// zero). fl, fr: [F, h, w]; wl, wr: the [O*27, F] tap matrices; mod and out as accumulateRows.
__attribute__((target("avx2,fma"))) void accumulateRowsFused(const float* fl, const float* fr,
                                                             const float* wl, const float* wr,
                                                             int64_t nf, const float* mod,
                                                             float* out, const Shape& s,
                                                             int64_t begin, int64_t end) {
  const bool wide = avx512Active();  // read once: every row of the task takes the same loops
  const int64_t h = s.h, w = s.w, wp = w + 2;
  const int64_t left_len = w + 2 * kLeftFront, right_len = w + 2 * kRightFront;
  std::vector<float> rows(static_cast<size_t>(27 * (left_len + right_len)), 0.0f);
  float* const left = rows.data();
  float* const right = left + 27 * left_len;
  for (int64_t idx = begin; idx < end; ++idx) {
    const int64_t o = idx / h, oy = idx % h;
    projectOutputRow(wide, fl, fr, wl, wr, nf, o, oy, h, w, left, right);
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
      int64_t x8 = 0;
      if (wide) {
        x8 = w - w % 16;
        accumulateRow512(tap, n, r, x8, left_len, right_len);
      }
      accumulateRowTail(tap, n, r, x8, w8, w, left_len, right_len);
    }
  }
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
