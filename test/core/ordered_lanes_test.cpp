// The ordered multi-lane pipeline: results handed out in submission order whatever order the
// lanes finish in, newest-wins replacement, failures and shutdown accounted, counters add up.
#include "bayes_stereo/runtime/ordered_lanes.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <chrono>
#include <condition_variable>
#include <functional>
#include <mutex>
#include <stdexcept>
#include <thread>

namespace bayes_stereo::core {
namespace {

using namespace std::chrono_literals;
constexpr auto kTimeout = 10s;  // a broken pipeline fails the test instead of hanging it

std::uint64_t droppedFor(const FrameCounters& c, DropReason r) {
  return c.snapshot().dropped[static_cast<int>(r)];
}

// What the stages saw, in order, and a way to wait for it.
struct Recorder {
  std::mutex mutex;
  std::condition_variable cv;
  std::vector<int> ran, delivered;
  std::vector<std::string> failures;
  std::vector<std::pair<std::size_t, std::size_t>> lanes;  // (ran on, delivered on) per item

  void add(std::vector<int>& to, int value) {
    {
      std::lock_guard<std::mutex> lock(mutex);
      to.push_back(value);
    }
    cv.notify_all();
  }
  // Waits until `pred` holds (under the lock); false on timeout.
  template <typename Pred>
  bool waitUntil(Pred pred) {
    std::unique_lock<std::mutex> lock(mutex);
    return cv.wait_for(lock, kTimeout, pred);
  }
  std::vector<int> deliveredNow() {
    std::lock_guard<std::mutex> lock(mutex);
    return delivered;
  }
};

using Lanes = OrderedLanes<int, int>;

// Stages that record each item; `before_run(item)` runs first (to hold an item or throw).
Lanes::Stages recording(Recorder& rec, std::function<void(int)> before_run = {}) {
  Lanes::Stages s;
  s.run = [&rec, before_run](std::size_t, int& item) {
    if (before_run) before_run(item);
    rec.add(rec.ran, item);
    return item * 10;
  };
  s.deliver = [&rec](std::size_t, int& item, int& result) {
    EXPECT_EQ(result, item * 10) << "the result of this item's run";
    rec.add(rec.delivered, item);
  };
  s.failed = [&rec](const std::string& what) {
    std::lock_guard<std::mutex> lock(rec.mutex);
    rec.failures.push_back(what);
  };
  return s;
}

TEST(TicketTurns, TurnsFollowTheTicketsWhateverOrderTheHoldersArriveIn) {
  TicketTurns turns;
  std::mutex m;
  std::vector<int> order;
  std::vector<std::thread> holders;
  for (int ticket : {2, 1, 0}) {
    holders.emplace_back([&, ticket] {
      turns.waitFor(ticket);
      {
        std::lock_guard<std::mutex> lock(m);
        order.push_back(ticket);
      }
      turns.endTurn();
    });
    std::this_thread::sleep_for(5ms);  // arrival order 2, 1, 0 (the result does not depend on it)
  }
  for (auto& t : holders) t.join();
  EXPECT_EQ(order, (std::vector<int>{0, 1, 2}));
  EXPECT_EQ(turns.turn(), 3u);
}

TEST(OrderedLanes, DeliversInSubmissionOrderWhenLanesFinishOutOfOrder) {
  FrameCounters counters;
  Recorder rec;
  Lanes lanes(3, 8, counters);
  for (int i = 0; i < 3; ++i) lanes.submit(i);
  // Item 0 finishes its run last and item 2 first: 0 waits for 1 and 2, 1 waits for 2.
  auto hold = [&rec](int item) {
    auto has = [&rec](int v) {
      return std::find(rec.ran.begin(), rec.ran.end(), v) != rec.ran.end();
    };
    if (item == 0) rec.waitUntil([&] { return has(1) && has(2); });
    if (item == 1) rec.waitUntil([&] { return has(2); });
  };
  Lanes::Stages stages = recording(rec, hold);
  rec.lanes.resize(3);
  stages.run = [&rec, run = stages.run](std::size_t lane, int& item) {
    const int r = run(lane, item);
    std::lock_guard<std::mutex> lock(rec.mutex);
    rec.lanes[item].first = lane;
    return r;
  };
  stages.deliver = [&rec, deliver = stages.deliver](std::size_t lane, int& item, int& r) {
    {
      std::lock_guard<std::mutex> lock(rec.mutex);
      rec.lanes[item].second = lane;
    }
    deliver(lane, item, r);
  };
  lanes.start(stages);
  ASSERT_TRUE(rec.waitUntil([&] { return rec.delivered.size() == 3; }));
  lanes.stop();
  EXPECT_EQ(rec.ran, (std::vector<int>{2, 1, 0})) << "the lanes ran in parallel, 2 first";
  EXPECT_EQ(rec.delivered, (std::vector<int>{0, 1, 2})) << "handed out in submission order";
  for (int i = 0; i < 3; ++i) EXPECT_EQ(rec.lanes[i].first, rec.lanes[i].second) << i;
  const auto s = counters.snapshot();
  EXPECT_EQ(s.received, 3u);
  EXPECT_EQ(s.processed, 3u);
  EXPECT_EQ(s.droppedTotal(), 0u);
  EXPECT_EQ(s.pending, 0u);
}

TEST(OrderedLanes, ANewerItemReplacesTheOldestWaitingOne) {
  FrameCounters counters;
  Recorder rec;
  Lanes lanes(1, 2, counters);
  for (int i = 1; i <= 4; ++i) EXPECT_TRUE(lanes.submit(i));
  EXPECT_EQ(lanes.waiting(), 2u);
  EXPECT_EQ(droppedFor(counters, DropReason::kReplaced), 2u) << "1 and 2 replaced by 3 and 4";
  EXPECT_EQ(counters.snapshot().pending, 2u);
  lanes.start(recording(rec));
  ASSERT_TRUE(rec.waitUntil([&] { return rec.delivered.size() == 2; }));
  lanes.stop();
  EXPECT_EQ(rec.delivered, (std::vector<int>{3, 4}));
  const auto s = counters.snapshot();
  EXPECT_EQ(s.received, 4u);
  EXPECT_EQ(s.processed, 2u);
  EXPECT_EQ(s.received, s.processed + s.droppedTotal());
  EXPECT_EQ(s.toString(), "received 4, processed 2, dropped 2 (replaced 2)");
}

TEST(OrderedLanes, AFailedItemIsCountedAndPassesItsTurn) {
  FrameCounters counters;
  Recorder rec;
  Lanes lanes(2, 8, counters);
  Lanes::Stages stages = recording(rec, [](int item) {
    if (item == 1) throw std::runtime_error("bad pair");
  });
  stages.deliver = [&rec, deliver = stages.deliver](std::size_t lane, int& item, int& r) {
    if (item == 3) throw std::runtime_error("publish failed");
    deliver(lane, item, r);
  };
  for (int i = 0; i < 5; ++i) lanes.submit(i);
  lanes.start(stages);
  ASSERT_TRUE(rec.waitUntil([&] { return rec.delivered.size() == 3; }));
  lanes.stop();
  EXPECT_EQ(rec.delivered, (std::vector<int>{0, 2, 4}));
  std::sort(rec.failures.begin(), rec.failures.end());
  EXPECT_EQ(rec.failures, (std::vector<std::string>{"bad pair", "publish failed"}));
  const auto s = counters.snapshot();
  EXPECT_EQ(s.processed, 3u);
  EXPECT_EQ(droppedFor(counters, DropReason::kEstimateFailed), 2u);
  EXPECT_EQ(s.received, s.processed + s.droppedTotal());
}

TEST(OrderedLanes, StopFinishesTheRunningItemAndCountsTheWaitingOnesAsShutdown) {
  FrameCounters counters;
  Recorder rec;
  std::mutex gate_mutex;
  std::condition_variable gate_cv;
  bool open = false, started = false;
  Lanes lanes(1, 4, counters);
  lanes.start(recording(rec, [&](int item) {
    if (item != 0) return;
    std::unique_lock<std::mutex> lock(gate_mutex);
    started = true;
    gate_cv.notify_all();
    gate_cv.wait_for(lock, kTimeout, [&] { return open; });
  }));
  for (int i = 0; i < 3; ++i) lanes.submit(i);
  {
    std::unique_lock<std::mutex> lock(gate_mutex);
    ASSERT_TRUE(gate_cv.wait_for(lock, kTimeout, [&] { return started; }));
  }
  std::thread stopper([&] { lanes.stop(); });
  const auto t0 = std::chrono::steady_clock::now();
  while (lanes.waiting() > 0 && std::chrono::steady_clock::now() - t0 < kTimeout)
    std::this_thread::yield();  // stop() empties the queue before it joins
  EXPECT_FALSE(lanes.submit(9)) << "refused after stop()";
  {
    std::lock_guard<std::mutex> lock(gate_mutex);
    open = true;
  }
  gate_cv.notify_all();
  stopper.join();
  EXPECT_EQ(rec.deliveredNow(), std::vector<int>{0}) << "the running item is still delivered";
  const auto s = counters.snapshot();
  EXPECT_EQ(s.received, 4u);
  EXPECT_EQ(s.processed, 1u);
  EXPECT_EQ(droppedFor(counters, DropReason::kShutdown), 3u) << "items 1 and 2 waiting, 9 refused";
  EXPECT_EQ(s.received, s.processed + s.droppedTotal());
  EXPECT_EQ(s.pending, 0u);
}

TEST(OrderedLanes, CountersAddUpAndOrderHoldsUnderConcurrentProducers) {
  FrameCounters counters;
  Recorder rec;
  Lanes lanes(3, 2, counters);
  lanes.start(recording(rec, [](int item) {
    if (item % 7 == 0) std::this_thread::sleep_for(1ms);  // uneven work: lanes overtake
  }));
  constexpr int kPerProducer = 300;
  // Producer p submits p * 1000 + 0, 1, 2, ...: its items must come out in that order.
  std::vector<std::thread> producers;
  for (int p = 1; p <= 2; ++p)
    producers.emplace_back([&, p] {
      for (int i = 0; i < kPerProducer; ++i) lanes.submit(p * 1000 + i);
    });
  for (auto& t : producers) t.join();
  const auto t0 = std::chrono::steady_clock::now();
  while (counters.snapshot().pending > 0 && std::chrono::steady_clock::now() - t0 < kTimeout)
    std::this_thread::sleep_for(1ms);
  lanes.stop();
  const auto s = counters.snapshot();
  EXPECT_EQ(s.received, 2u * kPerProducer);
  EXPECT_EQ(s.pending, 0u);
  EXPECT_EQ(s.received, s.processed + s.droppedTotal());
  EXPECT_EQ(s.droppedTotal(), droppedFor(counters, DropReason::kReplaced));
  const auto delivered = rec.deliveredNow();
  EXPECT_EQ(delivered.size(), s.processed);
  int last[3] = {-1, -1, -1};
  for (int item : delivered) {
    const int p = item / 1000, i = item % 1000;
    EXPECT_GT(i, last[p]) << "producer " << p << "'s items out of order";
    last[p] = i;
  }
  ASSERT_FALSE(delivered.empty());
  EXPECT_EQ(delivered.back() % 1000, kPerProducer - 1) << "the newest item is never replaced";
}

}  // namespace
}  // namespace bayes_stereo::core
