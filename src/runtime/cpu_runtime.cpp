#include "bayes_stereo/runtime/cpu_runtime.hpp"

#include <dlfcn.h>
#include <malloc.h>
#include <strings.h>

#include <cstdlib>
#include <mutex>

#include "bayes_stereo/runtime/fast_ops.hpp"

namespace bayes_stereo::core {

bool configureCpuRuntime(bool single_arena) {
  static std::once_flag once;
  bool changed = false;
  std::call_once(once, [&] {
    // LibTorch frees and re-maps its multi-MB activations every forward; with glibc's default
    // mmap threshold each one costs a page-fault storm (~40% of a forward here). Keep freed memory
    // in the heap instead (docs/history/2026-12-speed-log.md has the measurement).
    changed = mallopt(M_MMAP_THRESHOLD, 1 << 30) == 1;
    changed = (mallopt(M_TRIM_THRESHOLD, 1 << 30) == 1) && changed;
    changed = (mallopt(M_TOP_PAD, 64 << 20) == 1) && changed;
    // Worker threads otherwise get their own arenas, whose heaps are capped at 64 MiB: larger
    // activations (the paper preset's volumes are ~200 MB) are then mmapped on every forward
    // regardless of the threshold. Measured: paper preset, 256x128, one sample on a 1-thread
    // worker 10.3 s -> 2.1 s with one arena.
    if (single_arena) changed = (mallopt(M_ARENA_MAX, 1) == 1) && changed;
    // Debian's LibTorch calls BLAS through libblas.so.3; with libopenblas0-pthread behind that
    // name, OpenBLAS starts its own thread pool (one thread per core) regardless of
    // at::set_num_threads, and its idle threads busy-wait in sched_yield between the many small
    // sgemm calls. Measured: a 1-thread fast-preset training process spent ~30% of its time in
    // sched_yield and ran at ~2,900 steps/h; with one BLAS thread ~16,000 steps/h. LibTorch
    // parallelises around BLAS with its own pool, so OpenBLAS gets one thread. Looked up at run
    // time: no link dependency, and nothing to do with the reference BLAS.
    using SetThreads = void (*)(int);
    if (auto* set_threads =
            reinterpret_cast<SetThreads>(dlsym(RTLD_DEFAULT, "openblas_set_num_threads"))) {
      set_threads(1);
      changed = true;
    }
  });
  return changed;
}

Bf16Support configureBf16Conv3d(bool enabled) {
  setBf16Conv3dEnabled(enabled);
  if (!bf16Conv3dSupported()) return Bf16Support::kNone;
  return __builtin_cpu_supports("avx512bf16") != 0 ? Bf16Support::kNative : Bf16Support::kEmulated;
}

std::string bf16Warning(Bf16Support support) {
  switch (support) {
    case Bf16Support::kNone:
      return "bf16 3D convolutions asked for, but this CPU cannot run oneDNN's bf16 convolutions "
             "(they need avx512bw, avx512vl and avx512dq): they run in float";
    case Bf16Support::kEmulated:
      return "bf16 3D convolutions on a CPU without avx512_bf16: oneDNN emulates bfloat16, which "
             "is slower than float here";
    case Bf16Support::kNative:
      break;
  }
  return "";
}

std::string requestBf16Conv3d(bool enabled) {
  const auto support = configureBf16Conv3d(enabled);
  return enabled ? bf16Warning(support) : std::string();
}

bool ompWaitIsPassive(const char* policy) {
  return policy != nullptr && strcasecmp(policy, "passive") == 0;
}

std::string cpuLoopsSummary() {
  std::string s = avx512Active() ? "AVX-512 loops" : hasAvx2Fma() ? "AVX2 loops" : "baseline loops";
  const char* policy = std::getenv("OMP_WAIT_POLICY");
  s += policy != nullptr && *policy != '\0'
           ? std::string("; OMP_WAIT_POLICY ") + policy
           : std::string("; OMP_WAIT_POLICY unset (spin, then sleep)");
  return s;
}

}  // namespace bayes_stereo::core
