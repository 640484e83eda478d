#include "bayes_stereo/runtime/adaptation_lane.hpp"

#include <ATen/Parallel.h>

#include <chrono>

#include "bayes_stereo/runtime/error.hpp"

namespace bayes_stereo::core {

namespace {
void checkPeriod(int period) {
  if (period < 1 || period > 1'000'000)
    throw ConfigError("AdaptationLane: period = " + std::to_string(period) +
                      ": must be in [1, 1000000] frames");
}
}  // namespace

AdaptationLane::AdaptationLane(std::shared_ptr<OnlineAdapter> adapter, int period, int threads)
    : adapter_(std::move(adapter)), period_(period), start_(std::chrono::steady_clock::now()) {
  checkPeriod(period);
  if (!adapter_) throw ConfigError("AdaptationLane: no adapter");
  if (threads < 1 || threads > 256)
    throw ConfigError("AdaptationLane: threads = " + std::to_string(threads) +
                      ": must be in [1, 256]");
  thread_ = std::thread([this, threads] { run(threads); });
}

AdaptationLane::~AdaptationLane() {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    stop_ = true;
  }
  wake_.notify_all();
  thread_.join();
}

void AdaptationLane::frameProcessed() {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    ++frames_;
  }
  wake_.notify_one();
}

void AdaptationLane::setPeriod(int period) {
  checkPeriod(period);
  std::lock_guard<std::mutex> lock(mutex_);
  period_ = period;
}

int AdaptationLane::period() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return period_;
}

long long AdaptationLane::unitsDone() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return units_;
}

double AdaptationLane::busyShare() const {
  std::lock_guard<std::mutex> lock(mutex_);
  const double life =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - start_).count();
  return life > 0.0 ? busy_s_ / life : 0.0;
}

long long AdaptationLane::errors() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return errors_;
}

std::string AdaptationLane::lastError() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return last_error_;
}

void AdaptationLane::run(int threads) {
  at::set_num_threads(threads);  // acts on this thread
  std::unique_lock<std::mutex> lock(mutex_);
  while (true) {
    wake_.wait(lock, [this] { return stop_ || frames_ >= period_; });
    if (stop_) return;
    frames_ -= period_;
    lock.unlock();
    const auto t0 = std::chrono::steady_clock::now();
    bool did = false;
    std::string error;
    try {
      did = adapter_->work();
    } catch (const std::exception& e) {
      error = e.what();  // nothing learnt from this unit; counted, the lane goes on
    }
    const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    lock.lock();
    if (!error.empty()) {
      ++errors_;
      last_error_ = error;
    }
    busy_s_ += s;
    if (did) ++units_;
    // While nothing can be learnt, credits do not pile up into a burst later.
    if (!did) frames_ = std::min<long long>(frames_, period_ - 1);
  }
}

}  // namespace bayes_stereo::core
