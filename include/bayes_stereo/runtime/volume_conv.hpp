#pragma once

#include <torch/torch.h>

namespace bayes_stereo::core {

/// \brief conv3d(costVolume(fl, fr, levels) * modulation, weight) without building the volume:
/// kernel 3, the given stride (1 or 2) along every axis, padding 1, no bias. Inference only
/// (nothing here is differentiable).
///
/// The concatenation volume's voxel (c, d, y, x) is fl[c, y, x] (left channels) or
/// fr[c, y, x - d] (right channels), times modulation[d, y, x], and 0 where x < d. The
/// modulation does not depend on the channel, so the channel sum of every kernel tap is a 1x1
/// projection of the 2D features, formed once: P_k = W[:, :F, k] fl and Q_k = W[:, F:, k] fr
/// (two [O*27, F] x [F, H*W] products). Then
///   out[o, d, y, x] = sum_k mod(d', y', x') [x' >= d'] (P_k[o, y', x'] + Q_k[o, y', x' - d'])
/// with (d', y', x') the voxel tap k reads. That is 27 multiply-adds per output voxel instead of
/// 27 * 2F: for the fast preset's level-0 conv (2F = 32) about 15x fewer operations than the
/// conv on the volume (docs/history/2026-12-speed-log.md). The sums are float, in another order
/// than a conv's, so the result equals the conv's up to float rounding. At stride 2 a tap reads
/// one parity of y and x (of x - d for the right view), so the projections are formed on the
/// parity-sampled features, a quarter of the positions, and read at the output resolution.
/// With AVX2 + FMA the projection rows one output row reads (27 per view; no other output row
/// reads them) are formed just before it into a small buffer instead of as the two products,
/// which were written to memory and read back (docs/history/2026-12-speed-log.md).
///
/// fl, fr: float CPU [B, F, H, W] of one shape; modulation: costVolumeModulation() of the
/// volume's modulation for these B, levels, H and W; weight: float [O, 2F, 3, 3, 3]. Returns
/// float [B, O, levels', H', W'] with n' = (n - 1) / stride + 1, as the conv's. Uses
/// at::parallel_for over output rows.
torch::Tensor costVolumeConv3d(const torch::Tensor& fl, const torch::Tensor& fr, int64_t levels,
                               const torch::Tensor& modulation, const torch::Tensor& weight,
                               int64_t stride);

/// \brief The modulation as costVolumeConv3d reads it: [B, levels, H, W + 2], the volume's
/// modulation ([B, 1, levels, H, W] float, undefined = 1) times its mask [x >= d], with a zero
/// column on either side. Formed once for all the convs that read one volume.
torch::Tensor costVolumeModulation(const torch::Tensor& modulation, int64_t b, int64_t levels,
                                   int64_t h, int64_t w);

}  // namespace bayes_stereo::core
