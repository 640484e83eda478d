#include "bayes_stereo/runtime/volume_conv.hpp"

#include <algorithm>
#include <vector>

namespace bayes_stereo::core {

namespace {

struct Shape {
  int64_t levels, h, w, stride, out_d, out_h, out_w;
};

// Output rows (o, oy) in [begin, end), every d_out, of one batch element. p, q: [O, 27, h, w]
// projections of the left and right features, readable (finite) for h*w + 2 floats after the
// array and levels + 2 before it; mod: [levels, h, w + 2], the modulation times [x >= d], 0 at
// x = -1 and x = w; out: [O, out_d, out_h, out_w]. The three taps along x are one pass over a
// row, accumulated at full width and then subsampled, so the inner loop is contiguous and free
// of bounds for either stride: out-of-range taps read a zero modulation (times a finite value).
// (o, oy) outermost keeps the rows it reads (3 rows of 27 taps of p and q) in cache across d.
// Cloned for AVX2 + FMA (x86-64-v3) and the baseline: the package is built for the baseline,
// and this loop is where wider vectors pay.
__attribute__((target_clones("arch=x86-64-v3", "default"))) void accumulateRows(
    const float* p, const float* q, const float* mod, float* out, const Shape& s, int64_t begin,
    int64_t end) {
  const int64_t h = s.h, w = s.w, st = s.stride, plane = h * w, wp = w + 2;
  std::vector<float> row(static_cast<size_t>(w));
  for (int64_t idx = begin; idx < end; ++idx) {
    const int64_t o = idx / s.out_h, oy = idx % s.out_h;
    for (int64_t od = 0; od < s.out_d; ++od) {
      float* __restrict r = row.data();
      std::fill(r, r + w, 0.0f);
      for (int64_t kd = 0; kd < 3; ++kd) {
        const int64_t d = st * od + kd - 1;
        if (d < 0 || d >= s.levels) continue;
        for (int64_t ky = 0; ky < 3; ++ky) {
          const int64_t y = st * oy + ky - 1;
          if (y < 0 || y >= h) continue;
          const float* m = mod + (d * h + y) * wp + 1;
          const int64_t k = (kd * 3 + ky) * 3;  // kx = 0
          const float* a0 = p + (o * 27 + k) * plane + y * w;
          const float *a1 = a0 + plane, *a2 = a1 + plane;
          const float* b0 = q + (o * 27 + k) * plane + y * w - d;  // right x - d
          const float *b1 = b0 + plane, *b2 = b1 + plane;
          // Level d's modulation is 0 left of x = d: the taps of x < d - 1 add exact zeros.
          for (int64_t x = std::max<int64_t>(0, d - 1); x < w; ++x)
            r[x] += m[x - 1] * (a0[x - 1] + b0[x - 1]) + m[x] * (a1[x] + b1[x]) +
                    m[x + 1] * (a2[x + 1] + b2[x + 1]);
        }
      }
      float* dst = out + ((o * s.out_d + od) * s.out_h + oy) * s.out_w;
      for (int64_t ox = 0; ox < s.out_w; ++ox) dst[ox] = r[ox * st];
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
  const int64_t o = weight.size(0);
  const Shape s{
      levels, h, w, stride, (levels - 1) / stride + 1, (h - 1) / stride + 1, (w - 1) / stride + 1};
  auto out = torch::empty({b, o, s.out_d, s.out_h, s.out_w}, fl.options());
  const auto wl = tapMatrix(weight, 0, f), wr = tapMatrix(weight, 1, f);
  const int64_t rows = o * 27, front = levels + 2, back = 2;
  PaddedMatrix p(rows, h * w, front, back), q(rows, h * w, front, back);
  for (int64_t bi = 0; bi < b; ++bi) {
    torch::mm_out(p.view, wl, fl[bi].reshape({f, h * w}));  // [O*27, H*W]
    torch::mm_out(q.view, wr, fr[bi].reshape({f, h * w}));
    const float* pp = p.view.data_ptr<float>();
    const float* qp = q.view.data_ptr<float>();
    const float* mp = modulation[bi].data_ptr<float>();
    float* op = out[bi].data_ptr<float>();
    at::parallel_for(0, o * s.out_h, 1, [&](int64_t begin, int64_t end) {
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
