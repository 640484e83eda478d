#pragma once

#include <chrono>

namespace bayes_stereo::core {

/// \brief Wall time from `t0` to now on the steady clock (ms). Thread-safe.
double msSince(std::chrono::steady_clock::time_point t0);

}  // namespace bayes_stereo::core
