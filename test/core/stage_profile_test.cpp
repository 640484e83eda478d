// The stage clock behind `benchmark --profile`: off, it records nothing; on, it sums each
// stage's calls and wall time across threads, and an inner stage's time lies within its outer's.
#include "bayes_stereo/runtime/stage_profile.hpp"

#include <gtest/gtest.h>

#include <chrono>
#include <thread>

namespace bayes_stereo::core {
namespace {

const StageTotal* find(const std::vector<StageTotal>& totals, const std::string& name) {
  for (const auto& t : totals)
    if (t.name == name) return &t;
  return nullptr;
}

TEST(StageProfile, OffRecordsNothing) {
  setStageProfiling(false);
  resetStageTotals();
  { StageTimer t("test.off"); }
  EXPECT_TRUE(stageTotals().empty());
}

TEST(StageProfile, SumsCallsAndTimeOverThreadsAndNests) {
  resetStageTotals();
  setStageProfiling(true);
  auto work = [] {
    StageTimer outer("test.outer");
    std::this_thread::sleep_for(std::chrono::milliseconds(4));
    StageTimer inner("test.outer.inner");
    std::this_thread::sleep_for(std::chrono::milliseconds(6));
  };
  std::thread a(work), b(work);
  a.join();
  b.join();
  setStageProfiling(false);
  { StageTimer t("test.after"); }  // off again: not recorded
  const auto totals = stageTotals();
  const StageTotal* outer = find(totals, "test.outer");
  const StageTotal* inner = find(totals, "test.outer.inner");
  ASSERT_NE(outer, nullptr);
  ASSERT_NE(inner, nullptr);
  EXPECT_EQ(find(totals, "test.after"), nullptr);
  EXPECT_EQ(outer->calls, 2);
  EXPECT_EQ(inner->calls, 2);
  // Summed over the two threads: >= 2 x 10 ms and 2 x 6 ms; the inner within the outer.
  EXPECT_GE(outer->ms, 20.0);
  EXPECT_GE(inner->ms, 12.0);
  EXPECT_LT(inner->ms, outer->ms);
  EXPECT_EQ(totals.front().name, "test.outer");  // first started first, before its sub-stage
  resetStageTotals();
  EXPECT_TRUE(stageTotals().empty());
}

}  // namespace
}  // namespace bayes_stereo::core
