#include "bayes_stereo/runtime/ordered_lanes.hpp"

namespace bayes_stereo::core {

void TicketTurns::waitFor(std::uint64_t ticket) {
  std::unique_lock<std::mutex> lock(mutex_);
  cv_.wait(lock, [&] { return turn_ == ticket; });
}

void TicketTurns::endTurn() {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    ++turn_;
  }
  cv_.notify_all();
}

std::uint64_t TicketTurns::turn() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return turn_;
}

}  // namespace bayes_stereo::core
