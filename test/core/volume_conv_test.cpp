// costVolumeConv3d is the conv of the (modulated) concatenation cost volume, without the volume.
#include "bayes_stereo/runtime/volume_conv.hpp"

#include <gtest/gtest.h>

#include "bayes_stereo/runtime/gcnet.hpp"

namespace bayes_stereo::core {
namespace {

torch::Tensor referenceConv(const torch::Tensor& fl, const torch::Tensor& fr, int64_t levels,
                            const torch::Tensor& mod, const torch::Tensor& w, int64_t stride) {
  auto vol = GcNetImpl::costVolume(fl, fr, levels);
  if (mod.defined()) vol = vol * mod;
  return torch::conv3d(vol, w, {}, stride, 1);
}

TEST(VolumeConv, EqualsTheConvOfTheModulatedVolume) {
  torch::manual_seed(3);
  // levels 9 > w 7 at stride 1: the levels past the width are all zero, as in the volume.
  for (const auto& [levels, h, w] :
       std::vector<std::tuple<int64_t, int64_t, int64_t>>{{6, 5, 11}, {9, 4, 7}, {8, 6, 16}}) {
    const int64_t b = 2, f = 3, o = 5;
    auto fl = torch::randn({b, f, h, w}), fr = torch::randn({b, f, h, w});
    auto wt = torch::randn({o, 2 * f, 3, 3, 3});
    auto mod = torch::rand({b, 1, levels, h, w}) * 4.0;
    for (const int64_t stride : {1, 2}) {
      for (const bool modulated : {false, true}) {
        const auto m = modulated ? mod : torch::Tensor();
        const auto ref = referenceConv(fl, fr, levels, m, wt, stride);
        const auto got =
            costVolumeConv3d(fl, fr, levels, costVolumeModulation(m, b, levels, h, w), wt, stride);
        ASSERT_EQ(got.sizes(), ref.sizes()) << "stride " << stride;
        const double scale = ref.abs().max().item<double>();
        EXPECT_GT(scale, 1.0);
        EXPECT_LT((got - ref).abs().max().item<double>(), 1e-5 * scale)
            << "levels " << levels << " h " << h << " w " << w << " stride " << stride
            << " modulated " << modulated;
      }
    }
  }
}

TEST(VolumeConv, RejectsMismatchedInputs) {
  auto fl = torch::randn({1, 3, 4, 8}), fr = torch::randn({1, 3, 4, 8});
  auto wt = torch::randn({2, 6, 3, 3, 3});
  const auto mod = costVolumeModulation({}, 1, 4, 4, 8);
  EXPECT_THROW(costVolumeConv3d(fl, fr.narrow(3, 0, 7), 4, mod, wt, 1), c10::Error);
  EXPECT_THROW(costVolumeConv3d(fl, fr, 4, mod, torch::randn({2, 5, 3, 3, 3}), 1), c10::Error);
  EXPECT_THROW(costVolumeConv3d(fl, fr, 4, mod, wt, 3), c10::Error);
  EXPECT_THROW(costVolumeConv3d(fl, fr, 0, mod, wt, 1), c10::Error);
  // A modulation prepared for other levels, or not prepared at all.
  EXPECT_THROW(costVolumeConv3d(fl, fr, 4, costVolumeModulation({}, 1, 3, 4, 8), wt, 1),
               c10::Error);
  EXPECT_THROW(costVolumeConv3d(fl, fr, 4, torch::ones({1, 1, 4, 4, 8}), wt, 1), c10::Error);
  EXPECT_THROW(costVolumeModulation(torch::ones({1, 1, 3, 4, 8}), 1, 4, 4, 8), c10::Error);
}

}  // namespace
}  // namespace bayes_stereo::core
