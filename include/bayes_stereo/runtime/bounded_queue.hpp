#pragma once

#include <condition_variable>
#include <deque>
#include <mutex>
#include <optional>
#include <vector>

namespace bayes_stereo::core {

/// \brief FIFO of at most `capacity` items where a push into a full queue evicts the oldest item
/// (a newer frame replaces a waiting one), so memory is bounded whatever the producer's rate.
///
/// Thread-safe: any number of producers and consumers.
template <typename T>
class BoundedQueue {
 public:
  /// `capacity` >= 1 (the caller validates).
  explicit BoundedQueue(std::size_t capacity) : capacity_(capacity) {}

  /// Appends `item`. Returns the evicted oldest item when the queue was full. After close() the
  /// item is refused: `*accepted` (when given) says which happened.
  std::optional<T> push(T item, bool* accepted = nullptr) {
    std::optional<T> evicted;
    {
      std::lock_guard<std::mutex> lock(mutex_);
      if (accepted) *accepted = !closed_;
      if (closed_) return std::nullopt;
      if (items_.size() >= capacity_) {
        evicted = std::move(items_.front());
        items_.pop_front();
      }
      items_.push_back(std::move(item));
    }
    cv_.notify_one();
    return evicted;
  }

  /// Blocks until an item is available (returns it) or the queue is closed (returns nullopt).
  std::optional<T> pop() {
    std::unique_lock<std::mutex> lock(mutex_);
    cv_.wait(lock, [&] { return closed_ || !items_.empty(); });
    if (items_.empty()) return std::nullopt;
    T item = std::move(items_.front());
    items_.pop_front();
    return item;
  }

  /// Wakes every pop(); later pushes are refused. Returns the items still queued.
  std::vector<T> close() {
    std::vector<T> rest;
    {
      std::lock_guard<std::mutex> lock(mutex_);
      closed_ = true;
      for (auto& item : items_) rest.push_back(std::move(item));
      items_.clear();
    }
    cv_.notify_all();
    return rest;
  }

  std::size_t size() const {
    std::lock_guard<std::mutex> lock(mutex_);
    return items_.size();
  }

 private:
  const std::size_t capacity_;
  mutable std::mutex mutex_;
  std::condition_variable cv_;
  std::deque<T> items_;
  bool closed_ = false;
};

}  // namespace bayes_stereo::core
