// Frame accounting: received = processed + dropped + pending, per-reason drops, the log line.
#include "bayes_stereo/runtime/frame_counters.hpp"

#include <gtest/gtest.h>

namespace bayes_stereo::core {
namespace {

TEST(FrameCounters, AddUp) {
  FrameCounters c;
  c.received();
  c.received();
  c.received();
  c.dropped(DropReason::kReplaced);
  c.processed();
  c.rejected(DropReason::kEncoding);
  auto s = c.snapshot();
  EXPECT_EQ(s.received, 4u);
  EXPECT_EQ(s.processed, 1u);
  EXPECT_EQ(s.pending, 1u);
  EXPECT_EQ(s.droppedTotal(), 2u);
  EXPECT_EQ(s.received, s.processed + s.droppedTotal() + s.pending);
  EXPECT_EQ(s.toString(),
            "received 4, processed 1, dropped 2 (replaced 1, unsupported_encoding 1), pending 1");
}

TEST(FrameCounters, CountsSeveralRejectedFramesAtOnce) {
  FrameCounters c;
  c.received();
  c.processed();
  c.rejected(DropReason::kLostUpstream, 3);
  const auto s = c.snapshot();
  EXPECT_EQ(s.received, 4u);
  EXPECT_EQ(s.dropped[static_cast<int>(DropReason::kLostUpstream)], 3u);
  EXPECT_EQ(s.received, s.processed + s.droppedTotal());
  EXPECT_EQ(s.toString(), "received 4, processed 1, dropped 3 (lost_upstream 3)");
}

}  // namespace
}  // namespace bayes_stereo::core
