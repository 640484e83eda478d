#pragma once

#include <array>
#include <cstdint>
#include <mutex>
#include <string>

namespace bayes_stereo::core {

/// \brief Why a received frame was not published.
enum class DropReason : int {
  kReplaced = 0,    ///< a newer frame replaced it in the full queue (max_pending)
  kUnsynchronised,  ///< the exact-time synchroniser gave up on it: a partner never arrived
  kEncoding,        ///< an image encoding the node does not convert (e.g. 32FC1, bayer_*)
  kEmptyImage,      ///< an image with zero width, height or data
  kMalformedImage,  ///< step / data size inconsistent with width, height and encoding
  kSizeMismatch,    ///< left and right images differ in size
  kCameraInfo,      ///< camera_info not matching the image, not rectified (P = 0) or NaN
  kEstimateFailed,  ///< the core rejected the pair or the network failed
  kShutdown,        ///< still waiting in the queue when the node stopped
  /// Never reached the node: a gap in the left images' header.seq (the subscriber queue
  /// overflowed, or the transport lost it). Counted when the next left image arrives.
  kLostUpstream,
  kCount
};

/// \brief Stable snake_case name of a reason ("replaced", "unsupported_encoding", ...), used in
/// diagnostics keys and logs.
const char* dropReasonName(DropReason reason);

/// \brief Exact frame accounting: every received frame ends as processed or dropped for one reason,
/// so at rest received == processed + dropped (pending counts the frames in between).
///
/// Thread-safe (one mutex); every method may be called from any thread.
class FrameCounters {
 public:
  struct Snapshot {
    std::uint64_t received = 0;   ///< synchronised pairs that reached the node
    std::uint64_t processed = 0;  ///< frames whose outputs were published
    std::uint64_t pending = 0;    ///< queued or being processed
    std::array<std::uint64_t, static_cast<int>(DropReason::kCount)> dropped{};  ///< per reason
    std::uint64_t droppedTotal() const;
    /// "received 10, processed 8, dropped 2 (replaced 2)"; reasons with zero are left out.
    std::string toString() const;
  };

  /// A frame arrived (pending + 1).
  void received();
  /// `count` frames were rejected before they were queued (received and dropped at once).
  void rejected(DropReason reason, std::uint64_t count = 1);
  /// A pending frame was dropped.
  void dropped(DropReason reason);
  /// A pending frame was published.
  void processed();
  Snapshot snapshot() const;

 private:
  mutable std::mutex mutex_;
  Snapshot s_;
};

}  // namespace bayes_stereo::core
