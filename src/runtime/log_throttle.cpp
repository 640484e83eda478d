#include "bayes_stereo/runtime/log_throttle.hpp"

#include <regex>

namespace bayes_stereo::core {

std::string LogThrottle::problemOf(const std::string& what) {
  static const std::regex kMeasured("[+-]?[0-9]+\\.[0-9]+");
  return std::regex_replace(what, kMeasured, "#");
}

bool LogThrottle::admit(const std::string& what, double period_s, Clock::time_point now) {
  const std::string key = problemOf(what);
  std::lock_guard<std::mutex> lock(mutex_);
  if (last_admitted_.size() > kMaxProblems) last_admitted_.clear();
  auto it = last_admitted_.find(key);
  const auto period = std::chrono::duration<double>(period_s);
  if (it != last_admitted_.end() && now - it->second < period) return false;
  last_admitted_[key] = now;
  return true;
}

}  // namespace bayes_stereo::core
