// Input accounting: header.seq gaps counted as lost upstream, sets the synchroniser gave up on
// counted once, the count restarted on resubscribing, and received = processed + dropped.
#include "bayes_stereo/runtime/input_accounting.hpp"

#include <gtest/gtest.h>

namespace bayes_stereo::core {
namespace {

constexpr std::uint64_t kSecond = 1000000000;  // ns

std::uint64_t droppedFor(const InputAccounting& a, DropReason r) {
  return a.counters().snapshot().dropped[static_cast<int>(r)];
}

TEST(SequenceGapCounter, CountsTheMessagesMissingFromAStream) {
  SequenceGapCounter g;
  EXPECT_EQ(g.observe(41), 0u) << "the first message: nothing known before it";
  EXPECT_EQ(g.observe(42), 0u);
  EXPECT_EQ(g.observe(45), 2u) << "43 and 44 missing";
  EXPECT_EQ(g.observe(46), 0u);
  EXPECT_EQ(g.observe(46 + SequenceGapCounter::kMaxGap + 1), SequenceGapCounter::kMaxGap);
}

TEST(SequenceGapCounter, RestartsInsteadOfCountingWhenTheNumbersDoNotIncrease) {
  SequenceGapCounter g;
  EXPECT_EQ(g.observe(0), 0u);
  EXPECT_EQ(g.observe(0), 0u) << "zero-copy nodelet publishers leave seq at 0";
  EXPECT_EQ(g.observe(0), 0u);
  EXPECT_EQ(g.observe(100), 99u);
  EXPECT_EQ(g.observe(3), 0u) << "a restarted publisher or a looped bag";
  EXPECT_EQ(g.observe(5), 1u) << "counting goes on from the new start";
  EXPECT_EQ(g.observe(5 + SequenceGapCounter::kMaxGap + 2), 0u) << "too far: a new stream";
  EXPECT_EQ(g.observe(4294967295u), 0u);
  EXPECT_EQ(g.observe(0), 0u) << "wrap-around restarts";
  EXPECT_EQ(g.observe(2), 1u) << "and counts from 0 on";
}

TEST(InputAccounting, SeqGapsAreCountedAsLostUpstreamAndAddUp) {
  InputAccounting a;
  EXPECT_EQ(a.leftImage(1, 1 * kSecond), 0u);
  EXPECT_EQ(a.leftImage(2, 2 * kSecond), 0u);
  EXPECT_EQ(a.leftImage(5, 5 * kSecond), 2u) << "seq 3 and 4 never arrived";
  for (int i = 0; i < 3; ++i) a.counters().received();  // the three that arrived
  a.counters().processed();
  a.counters().processed();
  a.counters().dropped(DropReason::kReplaced);
  const auto s = a.counters().snapshot();
  EXPECT_EQ(s.received, 5u);
  EXPECT_EQ(droppedFor(a, DropReason::kLostUpstream), 2u);
  EXPECT_EQ(s.received, s.processed + s.droppedTotal());
  EXPECT_EQ(s.toString(), "received 5, processed 2, dropped 3 (replaced 1, lost_upstream 2)");
}

TEST(InputAccounting, ARightHalfInsideACountedGapIsNotCountedAgain) {
  InputAccounting a;
  a.leftImage(10, 1 * kSecond);
  EXPECT_EQ(a.leftImage(13, 4 * kSecond), 2u) << "the frames at 2 s and 3 s";
  EXPECT_FALSE(a.abandonedSet(2 * kSecond, /*has_left=*/false)) << "counted as lost already";
  EXPECT_FALSE(a.abandonedSet(3 * kSecond, false));
  EXPECT_TRUE(a.abandonedSet(4 * kSecond + 1, false)) << "after the gap: a frame of its own";
  const auto s = a.counters().snapshot();
  EXPECT_EQ(s.received, 3u);
  EXPECT_EQ(droppedFor(a, DropReason::kLostUpstream), 2u);
  EXPECT_EQ(droppedFor(a, DropReason::kUnsynchronised), 1u);
  EXPECT_EQ(s.received, s.processed + s.droppedTotal());
}

TEST(InputAccounting, AGapFoundLaterLeavesOutTheRightHalvesCountedBeforeIt) {
  InputAccounting a;
  a.leftImage(1, 1 * kSecond);
  EXPECT_TRUE(a.abandonedSet(2 * kSecond, /*has_left=*/false)) << "unsynchronised for now";
  EXPECT_EQ(a.leftImage(4, 4 * kSecond), 1u) << "seq 2 and 3 missing; the frame at 2 s counted";
  const auto s = a.counters().snapshot();
  EXPECT_EQ(s.received, 2u);
  EXPECT_EQ(droppedFor(a, DropReason::kUnsynchronised), 1u);
  EXPECT_EQ(droppedFor(a, DropReason::kLostUpstream), 1u);
}

TEST(InputAccounting, SeveralPartialSetsOfOneStampAreOneFrame) {
  InputAccounting a;
  EXPECT_TRUE(a.abandonedSet(7 * kSecond, /*has_left=*/true));
  EXPECT_FALSE(a.abandonedSet(7 * kSecond, false)) << "the same frame";
  EXPECT_TRUE(a.firstSight(8 * kSecond)) << "a synchronised set";
  EXPECT_FALSE(a.abandonedSet(8 * kSecond, true)) << "its frame is counted by the pipeline";
  EXPECT_EQ(a.counters().snapshot().received, 1u);
  EXPECT_EQ(droppedFor(a, DropReason::kUnsynchronised), 1u);
}

TEST(InputAccounting, RemembersTheLastStampsOnly) {
  InputAccounting a;
  for (std::uint64_t t = 1; t <= InputAccounting::kSeenStamps + 1; ++t)
    EXPECT_TRUE(a.firstSight(t));
  EXPECT_FALSE(a.firstSight(InputAccounting::kSeenStamps + 1));
  EXPECT_TRUE(a.firstSight(1)) << "forgotten: memory is bounded";
}

TEST(InputAccounting, ResubscribingRestartsTheSeqCount) {
  InputAccounting a;
  a.leftImage(10, 1 * kSecond);
  a.restart();
  EXPECT_EQ(a.leftImage(50, 9 * kSecond), 0u) << "published while unsubscribed: not lost";
  EXPECT_EQ(a.leftImage(52, 10 * kSecond), 1u) << "counting goes on from the new start";
  EXPECT_EQ(a.counters().snapshot().received, 1u);
}

TEST(InputAccounting, ASeqWrapRestartsTheCount) {
  InputAccounting a;
  a.leftImage(4294967294u, 1 * kSecond);
  EXPECT_EQ(a.leftImage(4294967295u, 2 * kSecond), 0u);
  EXPECT_EQ(a.leftImage(0, 3 * kSecond), 0u) << "wrapped, not 4294967295 lost";
  EXPECT_EQ(a.leftImage(3, 4 * kSecond), 2u);
  EXPECT_EQ(droppedFor(a, DropReason::kLostUpstream), 2u);
}

TEST(InputAccounting, SkewIsTheOtherStreamsNewestStampMinusTheSetsStamp) {
  InputAccounting a;
  EXPECT_FALSE(a.skewSeconds(false, 1 * kSecond)) << "no right image yet";
  a.rightImage(2 * kSecond + kSecond / 2);
  a.leftImage(0, 1 * kSecond);
  ASSERT_TRUE(a.skewSeconds(false, 1 * kSecond));
  EXPECT_DOUBLE_EQ(*a.skewSeconds(false, 1 * kSecond), 1.5);
  EXPECT_DOUBLE_EQ(*a.skewSeconds(true, 3 * kSecond), -2.0);
  EXPECT_FALSE(a.skewSeconds(true, 0)) << "a set without a stamp";
}

}  // namespace
}  // namespace bayes_stereo::core
