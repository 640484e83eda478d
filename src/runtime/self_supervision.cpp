#include "bayes_stereo/runtime/self_supervision.hpp"

#include <algorithm>

namespace bayes_stereo::core {

namespace F = torch::nn::functional;

torch::Tensor maskedL1(const torch::Tensor& d, const torch::Tensor& gt, const torch::Tensor& mask) {
  return ((d - gt).abs() * mask).sum() / mask.sum().clamp_min(1.0);
}

torch::Tensor kendallLoss(const torch::Tensor& d, const torch::Tensor& s, const torch::Tensor& gt,
                          const torch::Tensor& mask) {
  const auto per_pixel = 0.5 * torch::exp(-s) * (d - gt).abs() + 0.5 * s;
  return (per_pixel * mask).sum() / mask.sum().clamp_min(1.0);
}

std::pair<torch::Tensor, torch::Tensor> warpRightToLeft(const torch::Tensor& right,
                                                        const torch::Tensor& disparity) {
  TORCH_CHECK(right.dim() == 4 && disparity.dim() == 3 && right.size(0) == disparity.size(0) &&
                  right.size(2) == disparity.size(1) && right.size(3) == disparity.size(2),
              "warpRightToLeft: right [B,C,H,W] and disparity [B,H,W] must match, got ",
              right.sizes(), " and ", disparity.sizes());
  const auto h = right.size(2), w = right.size(3);
  auto xs = torch::arange(w, disparity.options()).view({1, 1, w}).expand_as(disparity);
  auto ys = torch::arange(h, disparity.options()).view({1, h, 1}).expand_as(disparity);
  auto src_x = xs - disparity;
  auto gx = 2.0 * src_x / std::max<int64_t>(w - 1, 1) - 1.0;
  auto gy = 2.0 * ys / std::max<int64_t>(h - 1, 1) - 1.0;
  auto grid = torch::stack({gx, gy}, 3);
  auto warped = F::grid_sample(right, grid,
                               F::GridSampleFuncOptions()
                                   .mode(torch::kBilinear)
                                   .padding_mode(torch::kZeros)
                                   .align_corners(true));
  auto mask = ((src_x >= 0) & (src_x <= static_cast<double>(w - 1))).to(torch::kFloat);
  return {warped, mask.detach()};
}

torch::Tensor ssim3x3(const torch::Tensor& x, const torch::Tensor& y) {
  const auto pool = [](const torch::Tensor& t) {
    return F::avg_pool2d(F::pad(t, F::PadFuncOptions({1, 1, 1, 1}).mode(torch::kReflect)),
                         F::AvgPool2dFuncOptions(3).stride(1));
  };
  const double c1 = 0.01 * 0.01, c2 = 0.03 * 0.03;
  auto mx = pool(x), my = pool(y);
  auto sx = pool(x * x) - mx * mx, sy = pool(y * y) - my * my, sxy = pool(x * y) - mx * my;
  auto n = (2 * mx * my + c1) * (2 * sxy + c2);
  auto d = (mx * mx + my * my + c1) * (sx + sy + c2);
  return (n / d).mean(1);
}

torch::Tensor photometricLoss(const torch::Tensor& left, const torch::Tensor& right,
                              const torch::Tensor& disparity) {
  auto [warped, mask] = warpRightToLeft(right, disparity);
  auto ssim = ((1.0 - ssim3x3(left, warped)) / 2.0).clamp(0.0, 1.0);
  auto l1 = (left - warped).abs().mean(1);
  auto per_pixel = 0.85 * ssim + 0.15 * l1;
  return (per_pixel * mask).sum() / mask.sum().clamp_min(1.0);
}

}  // namespace bayes_stereo::core
