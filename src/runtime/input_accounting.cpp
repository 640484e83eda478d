#include "bayes_stereo/runtime/input_accounting.hpp"

#include <algorithm>

namespace bayes_stereo::core {

std::uint64_t SequenceGapCounter::observe(std::uint32_t seq) {
  const bool continues = started_ && seq > last_ && seq - last_ - 1 <= kMaxGap;
  const std::uint64_t missing = continues ? seq - last_ - 1 : 0;
  started_ = true;
  last_ = seq;
  return missing;
}

std::uint64_t InputAccounting::leftImage(std::uint32_t seq, std::uint64_t stamp_ns) {
  std::uint64_t lost = 0;
  {
    std::lock_guard<std::mutex> lock(mutex_);
    lost = left_seq_.observe(seq);
    if (lost) {
      const std::uint64_t before = newest_left_, after = stamp_ns;
      // Lost frames whose right half the synchroniser already gave up on are counted already.
      std::uint64_t counted = 0;
      for (auto it = orphans_.begin(); it != orphans_.end();) {
        if (before < *it && *it < after) {
          ++counted;
          it = orphans_.erase(it);
        } else {
          ++it;
        }
      }
      lost -= std::min(lost, counted);
      lost_gaps_.emplace_back(before, after);
      if (lost_gaps_.size() > kLostGaps) lost_gaps_.pop_front();
    }
    newest_left_ = stamp_ns;
  }
  if (lost) counters_.rejected(DropReason::kLostUpstream, lost);
  return lost;
}

void InputAccounting::rightImage(std::uint64_t stamp_ns) {
  std::lock_guard<std::mutex> lock(mutex_);
  newest_right_ = stamp_ns;
}

bool InputAccounting::firstSight(std::uint64_t stamp_ns) {
  std::lock_guard<std::mutex> lock(mutex_);
  if (!seen_.insert(stamp_ns).second) return false;
  seen_order_.push_back(stamp_ns);
  if (seen_order_.size() > kSeenStamps) {
    seen_.erase(seen_order_.front());
    seen_order_.pop_front();
  }
  return true;
}

bool InputAccounting::abandonedSet(std::uint64_t stamp_ns, bool has_left) {
  if (!firstSight(stamp_ns)) return false;  // this frame is counted already
  if (!has_left) {
    std::lock_guard<std::mutex> lock(mutex_);
    if (insideLostGap(stamp_ns)) return false;  // its left image was counted as lost_upstream
  }
  counters_.rejected(DropReason::kUnsynchronised);
  return true;
}

bool InputAccounting::insideLostGap(std::uint64_t stamp_ns) {
  for (const auto& [before, after] : lost_gaps_)
    if (before < stamp_ns && stamp_ns < after) return true;
  orphans_.push_back(stamp_ns);
  if (orphans_.size() > kOrphans) orphans_.pop_front();
  return false;
}

std::optional<double> InputAccounting::skewSeconds(bool left_stream, std::uint64_t stamp_ns) const {
  std::uint64_t other = 0;
  {
    std::lock_guard<std::mutex> lock(mutex_);
    other = left_stream ? newest_left_ : newest_right_;
  }
  if (other == 0 || stamp_ns == 0) return std::nullopt;
  return static_cast<double>(static_cast<std::int64_t>(other - stamp_ns)) * 1e-9;
}

void InputAccounting::restart() {
  std::lock_guard<std::mutex> lock(mutex_);
  left_seq_ = SequenceGapCounter();
}

}  // namespace bayes_stereo::core
