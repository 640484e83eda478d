#include "fused_layers.hpp"

#include <cmath>
#include <vector>

#include "bayes_stereo/runtime/conv_dispatch.hpp"
#include "bayes_stereo/runtime/fast_ops.hpp"
#include "bayes_stereo/runtime/winograd_conv.hpp"

namespace bayes_stereo::core {

namespace {
// An eval-mode BatchNorm with running statistics, for a float activation without gradient, as
// one affine map per channel: bn(x) = a x + b, a = gamma / sqrt(running_var + eps),
// b = beta - running_mean a. False where the module must run (training, other dtypes).
template <class BatchNorm>
bool bnAffine(BatchNorm& bn, const torch::Tensor& x, std::vector<float>& a, std::vector<float>& b) {
  const auto& o = bn->options;
  if (bn->is_training() || !o.affine() || !o.track_running_stats() || x.requires_grad() ||
      bn->weight.scalar_type() != torch::kFloat || x.scalar_type() != torch::kFloat)
    return false;
  const torch::Tensor g = bn->weight.detach().contiguous(), beta = bn->bias.detach().contiguous();
  const torch::Tensor rm = bn->running_mean.contiguous(), rv = bn->running_var.contiguous();
  const float *pg = g.data_ptr<float>(), *pb = beta.data_ptr<float>();
  const float *pm = rm.data_ptr<float>(), *pv = rv.data_ptr<float>();
  const int64_t c = g.numel();
  a.resize(static_cast<size_t>(c));
  b.resize(static_cast<size_t>(c));
  for (int64_t i = 0; i < c; ++i) {
    a[i] = static_cast<float>(pg[i] / std::sqrt(static_cast<double>(pv[i]) + o.eps()));
    b[i] = pb[i] - pm[i] * a[i];
  }
  return true;
}
}  // namespace

template <class BatchNorm>
torch::Tensor bnRelu(BatchNorm& bn, torch::Tensor x) {
  std::vector<float> a, b;
  if (bnAffine(bn, x, a, b) && affineReluInPlace(x, a, b)) return x;
  return torch::relu(bn(x));
}

// Where Winograd serves the conv, the sum, the BatchNorm and the ReLU run in its output pass
// (~0.2 ms a pass at level 0), written into add when given; otherwise add.add_(conv) and bnRelu.
// The same bits either way.
template <class BatchNorm>
torch::Tensor convAddBnRelu(const BayesConv& conv, BatchNorm& bn, const torch::Tensor& x,
                            const torch::Tensor& w, torch::Tensor add) {
  std::vector<float> a, b;
  if (winogradServes(x, w, conv->stride(), conv->padding(), conv->dilation()) &&
      bnAffine(bn, add.defined() ? add : x, a, b) && (!add.defined() || add.is_contiguous())) {
    ConvEpilogue ep;
    ep.add = add;
    ep.scale = &a;
    ep.shift = &b;
    ep.relu = true;
    return winogradConv(x, w, conv->stride(), ep);
  }
  auto y = convNd(x, w, conv->stride(), conv->padding(), conv->dilation());
  return bnRelu(bn, add.defined() ? add.add_(y) : y);
}

template <class BatchNorm>
torch::Tensor convBnRelu(BayesConv& conv, BatchNorm& bn, const torch::Tensor& x,
                         SampleContext& ctx) {
  if (ctx.mode == SampleMode::kFlipout) return bnRelu(bn, conv(x, ctx));
  return convAddBnRelu(conv, bn, x, conv->weightFor(ctx));
}

// The residual and skip sums at inference: ~0.4 ms a sample of allocation and writes at level 0.
torch::Tensor addSkip(torch::Tensor y, const torch::Tensor& skip) {
  if (y.requires_grad() || skip.requires_grad() || y.sizes() != skip.sizes() ||
      y.scalar_type() != skip.scalar_type())
    return y + skip;
  return y.add_(skip);
}

// The two BatchNorms the network has.
template torch::Tensor bnRelu(torch::nn::BatchNorm2d&, torch::Tensor);
template torch::Tensor bnRelu(torch::nn::BatchNorm3d&, torch::Tensor);
template torch::Tensor convAddBnRelu(const BayesConv&, torch::nn::BatchNorm2d&,
                                     const torch::Tensor&, const torch::Tensor&, torch::Tensor);
template torch::Tensor convAddBnRelu(const BayesConv&, torch::nn::BatchNorm3d&,
                                     const torch::Tensor&, const torch::Tensor&, torch::Tensor);
template torch::Tensor convBnRelu(BayesConv&, torch::nn::BatchNorm2d&, const torch::Tensor&,
                                  SampleContext&);
template torch::Tensor convBnRelu(BayesConv&, torch::nn::BatchNorm3d&, const torch::Tensor&,
                                  SampleContext&);

}  // namespace bayes_stereo::core
