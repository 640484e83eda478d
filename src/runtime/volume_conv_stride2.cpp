#include "volume_conv_stride2.hpp"

#include <immintrin.h>

#include <algorithm>
#include <vector>

#include "bayes_stereo/runtime/fast_ops.hpp"
#include "volume_conv_kernels.hpp"

namespace bayes_stereo::core {

namespace {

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

// The 27 + 27 projection rows stride-2 output row (o, oy) reads, into `left` and `right` (27
// rows of left_len and right_len floats): for each row y = 2 oy + ky - 1 inside the volume, each
// view's tap groups, one projectRow per group.
__attribute__((target("avx2,fma"))) inline void projectOutputRowStride2(
    bool wide, const float* const* fs_left, const float* const* fs_right, const float* wl,
    const float* wr, int64_t nf, const ParityTaps& taps, const TapGroups& groups,
    const Stride2Shape& s, int64_t o, int64_t oy, float* left, float* right) {
  const int64_t ow = s.out_w, plane = s.out_h * ow;
  const int64_t left_len = ow + 2 * kLeftFront, right_len = ow + 2 * kRightFront;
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
}

// The (kd, ky) taps of stride-2 output (od, oy) inside the volume, into tap[0, n): returns n.
// Their rows in the projection buffers `left` and `right`, and their modulation rows.
inline int stride2RowTaps(const ParityTaps& taps, const float* mod, const float* left,
                          const float* right, const Stride2Shape& s, int64_t od, int64_t oy,
                          Stride2Tap* tap) {
  const int64_t mw = s.out_w + 2;
  const int64_t left_len = s.out_w + 2 * kLeftFront, right_len = s.out_w + 2 * kRightFront;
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
  return n;
}

// Columns [x8, ow) of a stride-2 output row: eight at a time up to w8, then one at a time,
// summed over the n taps in a register in tap order; a block wholly left of a tap's x0 is
// skipped, and in one that straddles it the columns left of it add exact zeros (finite reads:
// the buffer's pads or its previous rows).
__attribute__((target("avx2,fma"))) inline void accumulateRowStride2Tail(const Stride2Tap* tap,
                                                                         int n, float* r,
                                                                         int64_t x8, int64_t w8,
                                                                         int64_t ow) {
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

__attribute__((target("avx2,fma"))) void accumulateRowsStride2Fused(
    const float* const* fs_left, const float* const* fs_right, const float* wl, const float* wr,
    int64_t nf, const ParityTaps& taps, const TapGroups& groups, const float* mod, float* out,
    const Stride2Shape& s, int64_t begin, int64_t end) {
  const bool wide = avx512Active();  // read once: every row of the task takes the same loops
  const int64_t ow = s.out_w;
  const int64_t left_len = ow + 2 * kLeftFront, right_len = ow + 2 * kRightFront;
  std::vector<float> rows(static_cast<size_t>(27 * (left_len + right_len)), 0.0f);
  float* const left = rows.data();
  float* const right = left + 27 * left_len;
  for (int64_t idx = begin; idx < end; ++idx) {
    const int64_t o = idx / s.out_h, oy = idx % s.out_h;
    projectOutputRowStride2(wide, fs_left, fs_right, wl, wr, nf, taps, groups, s, o, oy, left,
                            right);
    const int64_t w8 = ow - ow % 8;
    for (int64_t od = 0; od < s.out_d; ++od) {
      Stride2Tap tap[9];
      const int n = stride2RowTaps(taps, mod, left, right, s, od, oy, tap);
      float* r = out + ((o * s.out_d + od) * s.out_h + oy) * ow;
      int64_t x8 = 0;
      if (wide) {
        x8 = ow - ow % 16;
        accumulateRowStride2_512(tap, n, r, x8);
      }
      accumulateRowStride2Tail(tap, n, r, x8, w8, ow);
    }
  }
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

}  // namespace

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

}  // namespace bayes_stereo::core
