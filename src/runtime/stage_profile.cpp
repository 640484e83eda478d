#include "bayes_stereo/runtime/stage_profile.hpp"

#include <atomic>
#include <mutex>

namespace bayes_stereo::core {

namespace {
std::atomic<bool> g_on{false};
std::mutex g_mutex;
std::vector<StageTotal> g_totals;  // guarded by g_mutex; a few dozen stages, a linear search
}  // namespace

void setStageProfiling(bool on) { g_on.store(on, std::memory_order_relaxed); }
bool stageProfiling() { return g_on.load(std::memory_order_relaxed); }

std::vector<StageTotal> stageTotals() {
  std::lock_guard<std::mutex> lock(g_mutex);
  return g_totals;
}

void resetStageTotals() {
  std::lock_guard<std::mutex> lock(g_mutex);
  g_totals.clear();
}

namespace {
// The stage's entry, made when first seen (so the totals list a stage before its sub-stages).
StageTotal& entry(const char* name) {
  for (auto& t : g_totals)
    if (t.name == name) return t;
  g_totals.push_back({name, 0.0, 0});
  return g_totals.back();
}
}  // namespace

StageTimer::StageTimer(const char* name) : name_(name), on_(stageProfiling()) {
  if (!on_) return;
  {
    std::lock_guard<std::mutex> lock(g_mutex);
    entry(name_);
  }
  t0_ = std::chrono::steady_clock::now();
}

StageTimer::~StageTimer() {
  if (!on_) return;
  const double ms =
      std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0_).count();
  std::lock_guard<std::mutex> lock(g_mutex);
  StageTotal& t = entry(name_);  // a reset between construction and here makes a new one
  t.ms += ms;
  ++t.calls;
}

}  // namespace bayes_stereo::core
