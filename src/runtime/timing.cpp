#include "bayes_stereo/runtime/timing.hpp"

namespace bayes_stereo::core {

double msSince(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
}

}  // namespace bayes_stereo::core
