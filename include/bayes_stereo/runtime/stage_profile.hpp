#pragma once

#include <chrono>
#include <string>
#include <vector>

namespace bayes_stereo::core {

/// \brief Turns the stage clock on or off (off at start). Process-wide; thread-safe. While off a
/// StageTimer costs one relaxed atomic load.
void setStageProfiling(bool on);

/// \brief Whether the stage clock is on. Thread-safe.
bool stageProfiling();

/// \brief One stage's wall time summed over every thread that ran it since the last reset.
struct StageTotal {
  std::string name;  ///< "a.b": stage b inside stage a (a's time includes b's)
  double ms = 0.0;   ///< summed over calls and threads (ms)
  long calls = 0;
};

/// \brief The stages timed since the last reset, in the order each first started (a stage
/// before its sub-stages). Thread-safe.
std::vector<StageTotal> stageTotals();

/// \brief Forgets every total. Thread-safe.
void resetStageTotals();

/// \brief Adds the wall time from construction to destruction to the stage `name` (a string
/// literal: its pointer is kept) when the clock was on at construction. For the profile of
/// `benchmark --profile`; never read by the pipeline itself.
class StageTimer {
 public:
  explicit StageTimer(const char* name);
  ~StageTimer();
  StageTimer(const StageTimer&) = delete;
  StageTimer& operator=(const StageTimer&) = delete;

 private:
  const char* name_;
  bool on_;
  std::chrono::steady_clock::time_point t0_;
};

}  // namespace bayes_stereo::core
