#include "bayes_stereo/runtime/frame_counters.hpp"

#include <numeric>

namespace bayes_stereo::core {

const char* dropReasonName(DropReason reason) {
  switch (reason) {
    case DropReason::kReplaced:
      return "replaced";
    case DropReason::kUnsynchronised:
      return "unsynchronised";
    case DropReason::kEncoding:
      return "unsupported_encoding";
    case DropReason::kEmptyImage:
      return "empty_image";
    case DropReason::kMalformedImage:
      return "malformed_image";
    case DropReason::kSizeMismatch:
      return "size_mismatch";
    case DropReason::kCameraInfo:
      return "bad_camera_info";
    case DropReason::kEstimateFailed:
      return "estimate_failed";
    case DropReason::kShutdown:
      return "shutdown";
    case DropReason::kLostUpstream:
      return "lost_upstream";
    case DropReason::kCount:
      break;
  }
  return "unknown";
}

std::uint64_t FrameCounters::Snapshot::droppedTotal() const {
  return std::accumulate(dropped.begin(), dropped.end(), std::uint64_t{0});
}

std::string FrameCounters::Snapshot::toString() const {
  std::string s = "received " + std::to_string(received) + ", processed " +
                  std::to_string(processed) + ", dropped " + std::to_string(droppedTotal());
  std::string reasons;
  for (int i = 0; i < static_cast<int>(DropReason::kCount); ++i) {
    if (dropped[i] == 0) continue;
    if (!reasons.empty()) reasons += ", ";
    reasons +=
        std::string(dropReasonName(static_cast<DropReason>(i))) + " " + std::to_string(dropped[i]);
  }
  if (!reasons.empty()) s += " (" + reasons + ")";
  if (pending) s += ", pending " + std::to_string(pending);
  return s;
}

void FrameCounters::received() {
  std::lock_guard<std::mutex> lock(mutex_);
  ++s_.received;
  ++s_.pending;
}

void FrameCounters::rejected(DropReason reason, std::uint64_t count) {
  std::lock_guard<std::mutex> lock(mutex_);
  s_.received += count;
  s_.dropped[static_cast<int>(reason)] += count;
}

void FrameCounters::dropped(DropReason reason) {
  std::lock_guard<std::mutex> lock(mutex_);
  if (s_.pending) --s_.pending;
  ++s_.dropped[static_cast<int>(reason)];
}

void FrameCounters::processed() {
  std::lock_guard<std::mutex> lock(mutex_);
  if (s_.pending) --s_.pending;
  ++s_.processed;
}

FrameCounters::Snapshot FrameCounters::snapshot() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return s_;
}

}  // namespace bayes_stereo::core
