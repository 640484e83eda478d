#pragma once

#include <condition_variable>
#include <cstddef>
#include <cstdint>
#include <exception>
#include <functional>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include "bayes_stereo/runtime/bounded_queue.hpp"
#include "bayes_stereo/runtime/frame_counters.hpp"

namespace bayes_stereo::core {

/// \brief Turns taken in ticket order: the turn of ticket n begins once tickets 0 .. n-1 have
/// each ended theirs. Tickets are numbered 0, 1, 2, ... by the caller, with no gaps.
///
/// Thread-safe: any number of threads may wait; endTurn() is called by the holder of the turn.
class TicketTurns {
 public:
  /// Blocks until it is `ticket`'s turn (returns at once when it is already).
  void waitFor(std::uint64_t ticket);
  /// Ends the turn in progress: the next ticket's turn begins. Called once per ticket, by the
  /// ticket's holder, after waitFor(ticket).
  void endTurn();
  /// The ticket whose turn it is.
  std::uint64_t turn() const;

 private:
  mutable std::mutex mutex_;
  std::condition_variable cv_;
  std::uint64_t turn_ = 0;  // guarded by mutex_
};

/// \brief An ordered multi-lane pipeline: items submitted by any thread wait in a BoundedQueue
/// (at most `capacity`; a newer item replaces the oldest waiting one), `lanes` threads take them
/// in submission order and run stage `run` on them in parallel, and stage `deliver` hands the
/// results out one at a time in submission order (an item's ticket is taken with it from the
/// queue). Every submitted item is accounted in the FrameCounters given to the constructor:
/// received on submit(); then exactly one of replaced (evicted by a newer item), shutdown
/// (refused after stop(), or still waiting at stop()), estimate_failed (`run` or `deliver`
/// threw) or processed (`deliver` returned). An item whose stage throws still passes its turn,
/// so later items never wait on it.
///
/// Thread-safety: submit() from any thread; start() once; stop() from one thread (it joins the
/// lanes). The stages run on the lane threads: `run` concurrently on different lanes (each lane
/// with its own `lane` index, so per-lane state needs no lock), `deliver` never concurrently
/// with itself, always in ticket order.
template <typename Item, typename Result>
class OrderedLanes {
 public:
  struct Stages {
    /// On lane `lane` (0 .. lanes - 1), in parallel with the other lanes: the item's work.
    std::function<Result(std::size_t lane, Item& item)> run;
    /// In the item's turn (ticket order), on the lane that ran it.
    std::function<void(std::size_t lane, Item& item, Result& result)> deliver;
    /// After a stage threw (the item is counted as estimate_failed): its message. May be empty.
    std::function<void(const std::string& what)> failed;
  };

  /// `lanes` >= 1 and `capacity` >= 1 (the caller validates). `counters` must outlive this.
  OrderedLanes(std::size_t lanes, std::size_t capacity, FrameCounters& counters)
      : lanes_(lanes), queue_(capacity), counters_(counters) {}
  OrderedLanes(const OrderedLanes&) = delete;
  OrderedLanes& operator=(const OrderedLanes&) = delete;
  /// stop().
  ~OrderedLanes() { stop(); }

  /// Starts the lane threads (once). Items submitted before start() wait for them.
  void start(Stages stages) {
    if (!threads_.empty()) return;
    stages_ = std::move(stages);
    for (std::size_t i = 0; i < lanes_; ++i) threads_.emplace_back([this, i] { loop(i); });
  }

  /// Counts `item` as received and queues it; a full queue evicts its oldest item (counted as
  /// replaced). After stop() the item is refused (counted as shutdown): returns false.
  bool submit(Item item) {
    counters_.received();
    bool accepted = false;
    const bool evicted = queue_.push(std::move(item), &accepted).has_value();
    if (!accepted)
      counters_.dropped(DropReason::kShutdown);
    else if (evicted)
      counters_.dropped(DropReason::kReplaced);
    return accepted;
  }

  /// Refuses later items, counts the waiting ones as shutdown and joins the lanes (the items
  /// being run finish and are delivered in their turn). Idempotent.
  void stop() {
    for (std::size_t i = 0, n = queue_.close().size(); i < n; ++i)
      counters_.dropped(DropReason::kShutdown);
    for (auto& thread : threads_)
      if (thread.joinable()) thread.join();
  }

  std::size_t lanes() const { return lanes_; }
  /// Items waiting for a lane (not counting those being run).
  std::size_t waiting() const { return queue_.size(); }

 private:
  void loop(std::size_t lane) {
    while (true) {
      std::optional<Item> item;
      std::uint64_t ticket = 0;
      {
        // The ticket is taken with the item, so tickets follow the queue's (submission) order.
        std::lock_guard<std::mutex> lock(pop_mutex_);
        item = queue_.pop();
        if (!item) return;
        ticket = next_ticket_++;
      }
      handle(lane, *item, ticket);
    }
  }

  // Every path out of here ends the item's turn once, after waiting for it.
  void handle(std::size_t lane, Item& item, std::uint64_t ticket) {
    std::optional<Result> result;
    try {
      result.emplace(stages_.run(lane, item));
    } catch (const std::exception& e) {
      fail(e.what());
    } catch (...) {
      fail("");
    }
    turns_.waitFor(ticket);
    if (result) {
      try {
        stages_.deliver(lane, item, *result);
        counters_.processed();
      } catch (const std::exception& e) {
        fail(e.what());
      } catch (...) {
        fail("");
      }
    }
    turns_.endTurn();
  }

  void fail(const std::string& what) {
    counters_.dropped(DropReason::kEstimateFailed);
    try {
      if (stages_.failed) stages_.failed(what);
    } catch (...) {
      // Reporting a failure must not end the lane.
    }
  }

  const std::size_t lanes_;
  BoundedQueue<Item> queue_;
  FrameCounters& counters_;
  Stages stages_;  // set by start() before the lanes exist; read-only after
  std::vector<std::thread> threads_;
  std::mutex pop_mutex_;
  std::uint64_t next_ticket_ = 0;  // guarded by pop_mutex_
  TicketTurns turns_;
};

}  // namespace bayes_stereo::core
