#pragma once

#include <chrono>
#include <condition_variable>
#include <memory>
#include <mutex>
#include <string>
#include <thread>

#include "bayes_stereo/runtime/online_adapter.hpp"

namespace bayes_stereo::core {

/// \brief The background lane of online adaptation: one thread that runs OnlineAdapter::work()
/// as the processed frames allow, one unit of work per `period` processed frames, so the share
/// of the CPU it takes is the user's to set. Credits do not pile up beyond one period's worth
/// while the adapter has nothing to learn from.
/// Threading: frameProcessed(), setPeriod() and the accessors are thread-safe; the destructor
/// stops the thread (after the unit of work in progress) and joins it.
class AdaptationLane {
 public:
  /// `threads`: intra-op threads of the lane's thread (>= 1); period >= 1 (else ConfigError).
  AdaptationLane(std::shared_ptr<OnlineAdapter> adapter, int period, int threads);
  ~AdaptationLane();
  AdaptationLane(const AdaptationLane&) = delete;
  AdaptationLane& operator=(const AdaptationLane&) = delete;

  /// One more frame processed by the inference lanes.
  void frameProcessed();
  /// One unit of work per `period` frames from now on (>= 1, else ConfigError).
  void setPeriod(int period);
  int period() const;
  OnlineAdapter& adapter() const { return *adapter_; }
  /// Units of work done, and the share of the lane's lifetime its thread spent in them.
  long long unitsDone() const;
  double busyShare() const;
  /// Units of work that threw (the frame is lost to adaptation, the lane goes on) and the last
  /// message ("" when none).
  long long errors() const;
  std::string lastError() const;

 private:
  void run(int threads);
  std::shared_ptr<OnlineAdapter> adapter_;
  mutable std::mutex mutex_;  // guards the counters and stop_
  std::condition_variable wake_;
  long long frames_ = 0, units_ = 0, errors_ = 0;
  std::string last_error_;
  int period_ = 1;
  bool stop_ = false;
  double busy_s_ = 0.0;
  std::chrono::steady_clock::time_point start_;
  std::thread thread_;
};

}  // namespace bayes_stereo::core
