#include "bayes_stereo/core/fast_ops.hpp"

#include <atomic>

namespace bayes_stereo::core {

namespace {
std::atomic<bool> g_fast_ops{true};

bool useMkldnn(const torch::Tensor& input) {
  return g_fast_ops.load(std::memory_order_relaxed) && input.device().is_cpu() &&
         input.scalar_type() == torch::kFloat && at::hasMKLDNN();
}

// Per output phase p along one axis, which of the 3 transposed-conv taps lands on input offset
// 0 and 1 (-1 = none). Derived from o = 2 i - 1 + k: even o = 2m takes k=1 at i=m; odd o = 2m+1
// takes k=2 at i=m and k=0 at i=m+1.
torch::Tensor phaseSelector() {
  // S[p][offset][k]
  auto s = torch::zeros({2, 2, 3});
  auto a = s.accessor<float, 3>();
  a[0][0][1] = 1.0f;
  a[1][0][2] = 1.0f;
  a[1][1][0] = 1.0f;
  return s;
}
}  // namespace

void setFastOpsEnabled(bool enabled) { g_fast_ops.store(enabled); }
bool fastOpsEnabled() { return g_fast_ops.load(); }

torch::Tensor convNd(const torch::Tensor& input, const torch::Tensor& weight, int64_t stride,
                     int64_t padding) {
  const int64_t nd = weight.dim() - 2;
  std::vector<int64_t> st(nd, stride), pad(nd, padding), dil(nd, 1);
  if (useMkldnn(input)) {
    return at::mkldnn_convolution(input.contiguous(), weight.contiguous(), c10::nullopt, pad, st,
                                  dil, 1);
  }
  std::vector<int64_t> out_pad(nd, 0);
  return at::convolution(input, weight, c10::nullopt, st, pad, dil, false, out_pad, 1);
}

torch::Tensor pixelShuffle3d(const torch::Tensor& x) {
  const auto b = x.size(0), c = x.size(1) / 8, d = x.size(2), h = x.size(3), w = x.size(4);
  return x.view({b, c, 2, 2, 2, d, h, w})
      .permute({0, 1, 5, 2, 6, 3, 7, 4})
      .reshape({b, c, 2 * d, 2 * h, 2 * w});
}

torch::Tensor convTranspose3dS2(const torch::Tensor& input, const torch::Tensor& weight) {
  if (!useMkldnn(input)) {
    return at::conv_transpose3d(input, weight, {}, {2, 2, 2}, {1, 1, 1}, {1, 1, 1});
  }
  static const torch::Tensor sel = phaseSelector();
  const auto s = sel.to(weight.dtype());
  // W'[co, pa, pb, pe, ci, oa, ob, oe] = sum_k S[pa][oa][ka] S[pb][ob][kb] S[pe][oe][ke] w[ci, co, k]
  auto w8 = torch::einsum("xiu,yjv,zkw,couvw->oxyzcijk", {s, s, s, weight});
  const auto cout = weight.size(1), cin = weight.size(0);
  w8 = w8.reshape({cout * 8, cin, 2, 2, 2});
  // Odd outputs read input i+1: pad one zero plane at the far end of each spatial axis.
  auto padded = torch::constant_pad_nd(input, {0, 1, 0, 1, 0, 1});
  std::vector<int64_t> one(3, 1), zero(3, 0);
  auto y = at::mkldnn_convolution(padded.contiguous(), w8.contiguous(), c10::nullopt, zero, one,
                                  one, 1);
  return pixelShuffle3d(y);
}

torch::Tensor softArgmin(const torch::Tensor& cost) {
  const auto prob = torch::softmax(-cost, 1);
  const auto levels =
      torch::arange(cost.size(1), cost.options()).view({1, cost.size(1), 1, 1});
  return (prob * levels).sum(1);
}

}  // namespace bayes_stereo::core
