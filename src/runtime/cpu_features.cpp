#include "bayes_stereo/runtime/cpu_features.hpp"

#include <ATen/Context.h>

#include <atomic>

namespace bayes_stereo::core {

namespace {
std::atomic<bool> g_fast_ops{true};
std::atomic<bool> g_bf16_3d{false};
std::atomic<bool> g_winograd{true};
std::atomic<bool> g_avx512{true};
}  // namespace

bool hasAvx2Fma() {
  static const bool yes = __builtin_cpu_supports("avx2") != 0 && __builtin_cpu_supports("fma") != 0;
  return yes;
}

bool hasAvx512() {
  static const bool yes = hasAvx2Fma() && __builtin_cpu_supports("avx512f") != 0;
  return yes;
}
void setAvx512Enabled(bool enabled) { g_avx512.store(enabled); }
bool avx512Enabled() { return g_avx512.load(); }
bool avx512Active() { return hasAvx512() && g_avx512.load(std::memory_order_relaxed); }

void setFastOpsEnabled(bool enabled) { g_fast_ops.store(enabled); }
bool fastOpsEnabled() { return g_fast_ops.load(); }
void setBf16Conv3dEnabled(bool enabled) { g_bf16_3d.store(enabled); }
void setWinogradEnabled(bool enabled) { g_winograd.store(enabled); }
bool winogradEnabled() { return g_winograd.load(); }
bool bf16Conv3dEnabled() { return g_bf16_3d.load(); }
bool bf16Conv3dSupported() {
  // oneDNN's bf16 convolution in LibTorch 1.13 (mkldnn_bf16_device_check) needs these; without
  // them at::mkldnn_convolution throws on a bf16 input.
  static const bool supported = at::hasMKLDNN() && __builtin_cpu_supports("avx512bw") != 0 &&
                                __builtin_cpu_supports("avx512vl") != 0 &&
                                __builtin_cpu_supports("avx512dq") != 0;
  return supported;
}
bool bf16Conv3dActive() {
  return g_bf16_3d.load(std::memory_order_relaxed) && g_fast_ops.load(std::memory_order_relaxed) &&
         bf16Conv3dSupported();
}

}  // namespace bayes_stereo::core
