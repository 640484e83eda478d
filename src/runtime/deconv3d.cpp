#include "bayes_stereo/runtime/deconv3d.hpp"

#include <cmath>

#include "bayes_stereo/runtime/conv_dispatch.hpp"

namespace bayes_stereo::core {

Deconv3dImpl::Deconv3dImpl(int64_t in, int64_t out) {
  // Glorot uniform (the paper's initialisation of the transposed convs).
  const double fan_in = in * 27.0, fan_out = out * 27.0;
  const double bound = std::sqrt(6.0 / (fan_in + fan_out));
  weight_ = register_parameter("weight", torch::empty({in, out, 3, 3, 3}).uniform_(-bound, bound));
}

torch::Tensor Deconv3dImpl::forward(const torch::Tensor& x) {
  return convTranspose3dS2(x, weight_);
}

}  // namespace bayes_stereo::core
