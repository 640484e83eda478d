#pragma once

#include <torch/torch.h>

namespace bayes_stereo::core {

/// \brief Deterministic 3D transposed conv (kernel 3, stride 2), Glorot-initialised: the 3D
/// regulariser's upsampling and GC-Net's output layer. Parameter name ("weight") frozen.
class Deconv3dImpl : public torch::nn::Module {
 public:
  Deconv3dImpl(int64_t in, int64_t out);
  /// x [B,in,D,H,W] -> [B,out,2D,2H,2W].
  torch::Tensor forward(const torch::Tensor& x);
  const torch::Tensor& weight() const { return weight_; }

 private:
  torch::Tensor weight_;  // [in, out, 3, 3, 3]
};
TORCH_MODULE(Deconv3d);

}  // namespace bayes_stereo::core
