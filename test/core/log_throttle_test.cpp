// Throttled logging: one message per distinct problem per period, measured values masked.
#include "bayes_stereo/runtime/log_throttle.hpp"

#include <gtest/gtest.h>

namespace bayes_stereo::core {
namespace {

using namespace std::chrono_literals;

TEST(LogThrottle, MasksMeasuredValuesButKeepsWholeNumbers) {
  EXPECT_EQ(LogThrottle::problemOf("stamps are 1.003 s apart (max 0.5 s), skew +2.25 at 640 px"),
            "stamps are # s apart (max # s), skew # at 640 px");
}

TEST(LogThrottle, AdmitsOneMessagePerProblemPerPeriod) {
  LogThrottle t;
  const auto t0 = LogThrottle::Clock::time_point{} + 100s;
  EXPECT_TRUE(t.admit("skew 1.003 s", 1.0, t0));
  EXPECT_FALSE(t.admit("skew 2.500 s", 1.0, t0 + 500ms)) << "the same problem within the period";
  EXPECT_TRUE(t.admit("bad encoding 32FC1", 1.0, t0 + 500ms)) << "another problem";
  EXPECT_FALSE(t.admit("skew 9.1 s", 1.0, t0 + 999ms));
  EXPECT_TRUE(t.admit("skew 9.1 s", 1.0, t0 + 1000ms)) << "a period later";
  EXPECT_FALSE(t.admit("skew 9.1 s", 1.0, t0 + 1500ms)) << "the period restarts when admitted";
  EXPECT_TRUE(t.admit("skew 9.1 s", 0.0, t0 + 1500ms)) << "period 0: every message";
}

TEST(LogThrottle, ForgetsEveryProblemBeyondTheBound) {
  LogThrottle t;
  const auto t0 = LogThrottle::Clock::time_point{} + 100s;
  EXPECT_TRUE(t.admit("problem 0", 60.0, t0));
  EXPECT_FALSE(t.admit("problem 0", 60.0, t0));
  for (std::size_t i = 1; i <= LogThrottle::kMaxProblems; ++i)
    EXPECT_TRUE(t.admit("problem " + std::to_string(i), 60.0, t0));
  EXPECT_TRUE(t.admit("problem 0", 60.0, t0)) << "forgotten: memory is bounded";
}

}  // namespace
}  // namespace bayes_stereo::core
