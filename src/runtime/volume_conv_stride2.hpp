#pragma once
// The stride-2 cost-volume conv behind costVolumeConv3d (internal to the runtime library, not
// installed; volume_conv.cpp checks the arguments and calls it).

#include <torch/torch.h>

namespace bayes_stereo::core {

/// \brief costVolumeConv3d(fl, fr, levels, modulation, weight, 2), its arguments already checked
/// (fl, fr float CPU [B,F,H,W]; modulation costVolumeModulation()'s; weight [O,2F,3,3,3]) and run
/// without gradient: [B,O,(levels-1)/2+1,(H-1)/2+1,(W-1)/2+1].
torch::Tensor costVolumeConv3dStride2(const torch::Tensor& fl, const torch::Tensor& fr,
                                      int64_t levels, const torch::Tensor& modulation,
                                      const torch::Tensor& weight);

}  // namespace bayes_stereo::core
