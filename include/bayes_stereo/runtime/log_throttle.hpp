#pragma once

#include <chrono>
#include <cstddef>
#include <map>
#include <mutex>
#include <string>

namespace bayes_stereo::core {

/// \brief Throttles messages per distinct problem: a message is admitted when no message of the
/// same problem was admitted within the last period. The problem is the message with its
/// measured values (numbers with a decimal point: stamps, skews, "1.003 s") masked, so a skew
/// that differs from frame to frame is still one problem. At most kMaxProblems problems are
/// remembered (then all are forgotten), so memory is bounded however many there are.
///
/// Thread-safe (one mutex).
class LogThrottle {
 public:
  using Clock = std::chrono::steady_clock;
  static constexpr std::size_t kMaxProblems = 256;

  /// True when `what` is to be logged at `now`: its problem was not admitted within `period_s`
  /// seconds before `now` (then `now` is remembered for it).
  bool admit(const std::string& what, double period_s, Clock::time_point now);
  /// `what` with every measured value replaced by "#": the problem it is throttled under.
  static std::string problemOf(const std::string& what);

 private:
  std::mutex mutex_;
  std::map<std::string, Clock::time_point> last_admitted_;  // guarded by mutex_
};

}  // namespace bayes_stereo::core
