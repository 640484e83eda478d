#pragma once

#include <torch/torch.h>

#include <functional>
#include <vector>

#include "bayes_stereo/runtime/bayes_conv.hpp"
#include "bayes_stereo/runtime/deconv3d.hpp"
#include "bayes_stereo/runtime/model_options.hpp"

namespace bayes_stereo::core {

/// \brief The 3D network's input at inference without the cost volume: the 2D features it would
/// be built from and what the frame adds (FrameInputs). The same volume as the training graph's
/// cat({costVolume(fl, fr, levels) * modulation, hints}, 1).
struct FactoredVolume {
  torch::Tensor fl, fr;       ///< [B,F,H/s,W/s] float, contiguous, without gradient
  int64_t levels = 0;         ///< D/s disparity levels
  torch::Tensor modulation;   ///< costVolumeModulation() of the features' factor
  torch::Tensor hint_volume;  ///< [B,2,D/s,H/s,W/s] hint channels; undefined = none (or all 0)
};

/// \brief GC-Net's 3D regulariser: an encoder-decoder of 3D Bayesian convs over the cost volume
/// with BatchNorm and ReLU, skips between the levels (GC-Net layers 19-35 without the output).
///
/// Level 0: two 3x3x3 convs at the volume's resolution; level l in 1..L: a stride-2 conv (level
/// 1's reads the volume, as GC-Net's layer 21), then two 3x3x3 convs; V channels at level 0, 2V
/// in between, 4V at level L. The decoder: L stride-2 transposed convs with BatchNorm and ReLU,
/// each added to the skip of its level. Layer names ("volume<l>_down", "volume<l>_a",
/// "volume<l>_b", "up<l>", each with "_bn") are the checkpoint format: GcNet registers these
/// layers under these names on itself (see GcNetImpl).
class CostRegularizerImpl : public torch::nn::Module {
 public:
  /// `volume_channels`: the channels of the volume it reads (GcNetImpl::volumeChannels()).
  CostRegularizerImpl(const ModelOptions& o, int64_t volume_channels);
  /// Training graph (autograd, Flipout): volume [B,C,D/s,H/s,W/s] -> [B,V,D/s,H/s,W/s].
  torch::Tensor forward(const torch::Tensor& volume, SampleContext& ctx);
  /// Inference graph, without gradient or Flipout: the two convs that read the volume (level 0's
  /// first, level 1's stride-2 one) run as costVolumeConv3d on the 2D features plus, with hints,
  /// a conv of the hint channels. The same output as forward() on the volume, up to float
  /// rounding of the factored sums.
  torch::Tensor infer(const FactoredVolume& in, SampleContext& ctx);

 private:
  /// relu(bn(conv(volume))) of the layer `i` that reads the volume.
  using VolumeConv = std::function<torch::Tensor(size_t i)>;
  torch::Tensor hourglass(const VolumeConv& volume_conv, SampleContext& ctx);
  torch::Tensor factoredConv(size_t i, const FactoredVolume& in, SampleContext& ctx);

  int levels_;                   // L
  std::vector<BayesConv> conv_;  // per level: [down (l>0)], a, b
  std::vector<torch::nn::BatchNorm3d> bn_;
  std::vector<Deconv3d> deconv_;  // up<L-1> ... up0
  std::vector<torch::nn::BatchNorm3d> deconv_bn_;
};
TORCH_MODULE(CostRegularizer);

}  // namespace bayes_stereo::core
