// The CPU speed-ups are built in, not left to the user's environment.
#include "bayes_stereo/runtime/cpu_runtime.hpp"

#include <dlfcn.h>
#include <gtest/gtest.h>
#include <malloc.h>
#include <torch/torch.h>

#include <cstdlib>
#include <string>
#include <thread>

#include "bayes_stereo/runtime/fast_ops.hpp"
#include "bayes_stereo/runtime/stereo_model.hpp"

namespace bayes_stereo::core {
namespace {

TEST(CpuRuntime, LargeTensorsStayInTheHeapInsteadOfFreshMmaps) {
  configureCpuRuntime();
  // With glibc's defaults a 64 MiB block is mmapped (and unmapped on free: a page-fault storm
  // per forward). After configureCpuRuntime() it comes from the heap: no new mmapped block.
  const auto before = mallinfo2().hblks;
  {
    auto t = torch::empty({16 * 1024 * 1024}, torch::kFloat);  // 64 MiB
    t.fill_(1.0f);
    EXPECT_EQ(mallinfo2().hblks, before);
  }
}

TEST(CpuRuntime, Bf16SupportMatchesTheCpuAndWarnsUnlessNative) {
  const auto support = configureBf16Conv3d(true);
  configureBf16Conv3d(false);
  const bool dnn = __builtin_cpu_supports("avx512bw") && __builtin_cpu_supports("avx512vl") &&
                   __builtin_cpu_supports("avx512dq");
  if (!dnn) {
    EXPECT_EQ(support, Bf16Support::kNone);
  } else {
    EXPECT_EQ(support,
              __builtin_cpu_supports("avx512bf16") ? Bf16Support::kNative : Bf16Support::kEmulated);
  }
  EXPECT_TRUE(bf16Warning(Bf16Support::kNative).empty());
  EXPECT_NE(bf16Warning(Bf16Support::kNone).find("run in float"), std::string::npos);
  EXPECT_NE(bf16Warning(Bf16Support::kEmulated).find("slower"), std::string::npos);
}

TEST(CpuRuntime, OpenBlasRunsOneThread) {
  // OpenBLAS's own pool spins in sched_yield beside LibTorch's threads (DEVELOPERS.md).
  using GetThreads = int (*)();
  auto* get_threads = reinterpret_cast<GetThreads>(dlsym(RTLD_DEFAULT, "openblas_get_num_threads"));
  // scripts/setup.sh installs libopenblas0-pthread: without it training is ~6x slower.
  ASSERT_NE(get_threads, nullptr) << "libblas.so.3 is not OpenBLAS: install libopenblas0-pthread";
  configureCpuRuntime();
  EXPECT_EQ(get_threads(), 1);
}

TEST(CpuRuntime, WorkerThreadsGetTheirOwnIntraOpThreadCount) {
  auto model = StereoModel::load("random:gcnet:tiny");
  int seen = 0;
  std::thread t([&] {
    model->initWorkerThread(3);
    seen = at::get_num_threads();
  });
  t.join();
  EXPECT_EQ(seen, 3);
}

// The startup log names the loops that run and OpenMP's wait policy as the process has it.
TEST(CpuRuntime, LoopsSummaryNamesTheLoopsAndTheWaitPolicy) {
  const char* before = std::getenv("OMP_WAIT_POLICY");
  const std::string saved = before ? before : "";
  const std::string prefix = avx512Active() ? "AVX-512 loops"
                             : hasAvx2Fma() ? "AVX2 loops"
                                            : "baseline loops";
  ASSERT_EQ(setenv("OMP_WAIT_POLICY", "passive", 1), 0);
  EXPECT_EQ(cpuLoopsSummary(), prefix + "; OMP_WAIT_POLICY passive");
  ASSERT_EQ(unsetenv("OMP_WAIT_POLICY"), 0);
  EXPECT_EQ(cpuLoopsSummary(), prefix + "; OMP_WAIT_POLICY unset (spin, then sleep)");
  if (before) setenv("OMP_WAIT_POLICY", saved.c_str(), 1);
  // On a CPU with AVX-512F the switch changes the name; without it, it stays.
  setAvx512Enabled(false);
  EXPECT_EQ(cpuLoopsSummary().rfind(hasAvx2Fma() ? "AVX2 loops;" : "baseline loops;", 0), 0u)
      << cpuLoopsSummary();
  setAvx512Enabled(true);
  EXPECT_EQ(cpuLoopsSummary().rfind(prefix + ";", 0), 0u) << cpuLoopsSummary();
  EXPECT_EQ(prefix == "AVX-512 loops", hasAvx512());
}

TEST(CpuRuntime, OnlyAPassiveWaitPolicyCountsAsPassive) {
  EXPECT_TRUE(ompWaitIsPassive("passive"));
  EXPECT_TRUE(ompWaitIsPassive("PASSIVE"));
  EXPECT_FALSE(ompWaitIsPassive("active"));
  EXPECT_FALSE(ompWaitIsPassive("passive "));
  EXPECT_FALSE(ompWaitIsPassive(""));
  EXPECT_FALSE(ompWaitIsPassive(nullptr));
}

}  // namespace
}  // namespace bayes_stereo::core
