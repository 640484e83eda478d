#pragma once

#include <cstddef>
#include <cstdint>
#include <deque>
#include <mutex>
#include <optional>
#include <set>
#include <utility>

#include "bayes_stereo/runtime/frame_counters.hpp"

namespace bayes_stereo::core {

/// \brief Frames missing from one image stream, from its header.seq: roscpp numbers the messages
/// of each publisher 0, 1, 2, ... (rosbag play keeps the recorded numbers), so a jump from n to
/// n + k + 1 means k messages never reached the subscriber. A number that does not increase
/// (zero-copy nodelet publishers leave it 0; a restarted publisher or a looped bag starts again)
/// and a jump of more than kMaxGap (a new stream) restart the count instead. Not thread-safe.
class SequenceGapCounter {
 public:
  static constexpr std::uint32_t kMaxGap = 10000;
  /// Messages missing between the previous call's `seq` and this one (0 on the first call).
  std::uint64_t observe(std::uint32_t seq);

 private:
  bool started_ = false;
  std::uint32_t last_ = 0;
};

/// \brief The node's input accounting: every frame that reached the node, or that its left
/// images' header.seq says was lost on the way, ends in counters() exactly once, so at rest
/// received == processed + dropped. Frames are known by their stamp, in ns since the epoch
/// (ros::Time::toNSec()); 0 is "no stamp".
///
/// The pieces: a left image's seq gap counts the missing frames as lost_upstream, less those
/// already counted as a set the synchroniser gave up on (a right half without its left image,
/// stamped inside the gap); such a set stamped inside a gap counted already is not counted
/// again; several partial sets of one stamp are one frame. Memory is bounded: the last
/// kSeenStamps stamps, kLostGaps gaps and kOrphans left-less sets are remembered.
///
/// Thread-safe (one mutex for the streams' state; counters() has its own).
class InputAccounting {
 public:
  static constexpr std::size_t kSeenStamps = 1024;
  static constexpr std::size_t kLostGaps = 16;
  static constexpr std::size_t kOrphans = 64;

  /// A left image as it arrives, before synchronisation. Counts the frames its seq says never
  /// arrived as lost_upstream (less those counted already) and returns how many it counted.
  std::uint64_t leftImage(std::uint32_t seq, std::uint64_t stamp_ns);
  /// A right image as it arrives, before synchronisation: its stamp, for skewSeconds().
  void rightImage(std::uint64_t stamp_ns);
  /// True the first time a frame's stamp is seen (a synchronised set or a partial one).
  bool firstSight(std::uint64_t stamp_ns);
  /// A set the synchroniser gave up on, with (`has_left`) or without its left image. True when
  /// it is counted now, as unsynchronised; false when its frame was counted already (an earlier
  /// set of the same stamp, or its left image as lost_upstream).
  bool abandonedSet(std::uint64_t stamp_ns, bool has_left);
  /// The newest left (`left_stream`) or right image's stamp minus `stamp_ns`, s; nullopt when
  /// either is unknown.
  std::optional<double> skewSeconds(bool left_stream, std::uint64_t stamp_ns) const;
  /// The inputs are subscribed again: frames published while unsubscribed were not lost, so the
  /// seq gap count starts afresh.
  void restart();

  FrameCounters& counters() { return counters_; }
  const FrameCounters& counters() const { return counters_; }

 private:
  /// True when `stamp_ns` lies strictly inside a counted gap; otherwise remembers it as an
  /// orphan (a left-less set counted as unsynchronised). Under mutex_.
  bool insideLostGap(std::uint64_t stamp_ns);

  FrameCounters counters_;
  mutable std::mutex mutex_;  // guards everything below
  std::uint64_t newest_left_ = 0, newest_right_ = 0;
  SequenceGapCounter left_seq_;
  std::deque<std::pair<std::uint64_t, std::uint64_t>> lost_gaps_;  // (before, after) stamps
  std::deque<std::uint64_t> orphans_;
  std::deque<std::uint64_t> seen_order_;  // with seen_
  std::set<std::uint64_t> seen_;
};

}  // namespace bayes_stereo::core
