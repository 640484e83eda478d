// The pending-frame queue: newest-wins eviction when full, close() hands back what waited.
#include "bayes_stereo/runtime/bounded_queue.hpp"

#include <gtest/gtest.h>

#include <thread>

namespace bayes_stereo::core {
namespace {

TEST(BoundedQueue, NewestReplacesOldestAndCloseReturnsTheRest) {
  BoundedQueue<int> q(2);
  EXPECT_FALSE(q.push(1));
  EXPECT_FALSE(q.push(2));
  auto evicted = q.push(3);
  ASSERT_TRUE(evicted);
  EXPECT_EQ(*evicted, 1);
  EXPECT_EQ(q.size(), 2u);
  EXPECT_EQ(*q.pop(), 2);
  const auto rest = q.close();
  EXPECT_EQ(rest, std::vector<int>{3});
  bool accepted = true;
  q.push(4, &accepted);
  EXPECT_FALSE(accepted);
  EXPECT_FALSE(q.pop()) << "closed and empty";
}

TEST(BoundedQueue, CloseWakesAWaitingConsumer) {
  BoundedQueue<int> q(1);
  std::optional<int> got = 7;
  std::thread consumer([&] { got = q.pop(); });
  q.close();
  consumer.join();
  EXPECT_FALSE(got);
}

}  // namespace
}  // namespace bayes_stereo::core
