#pragma once

#include <diagnostic_updater/DiagnosticStatusWrapper.h>

#include <chrono>
#include <cstdint>
#include <mutex>
#include <string>

#include "bayes_stereo/node_options.hpp"
#include "bayes_stereo/runtime/frame_counters.hpp"

namespace bayes_stereo {

/// \brief What the diagnostics report besides the counters: the model, and whether the inputs
/// are subscribed.
struct DiagnosticContext {
  std::string model_name;
  bool random_weights = false;
  bool subscribed = false;
  std::string left_image_topic;  ///< resolved, while subscribed ("" otherwise)
};

/// \brief The nodelet's statistics (latencies, rates) and its diagnostic_updater status: one
/// window between two diagnose() calls, and the totals since start for the final summary.
///
/// Thread-safe: recordFrame() runs on the worker, diagnose() on the diagnostics timer.
class NodeletDiagnostics {
 public:
  NodeletDiagnostics();
  /// One published frame: arrival -> publish (wall clock, ms), stamp -> publish (ros::Time, ms),
  /// the estimate's time (ms) and its number of samples.
  void recordFrame(double arrival_ms, double latency_ms, double inference_ms, int samples);
  /// Fills `stat` with the summary (WARN when frames were dropped for bad input since the last
  /// call), every parameter in effect, the rates, latencies and counters; starts a new window.
  void diagnose(diagnostic_updater::DiagnosticStatusWrapper& stat,
                const core::FrameCounters::Snapshot& counters, const NodeOptions& options,
                const RuntimeOptions& runtime, const DiagnosticContext& context);
  /// One line for the log at shutdown: counters and the mean/max latencies since start.
  std::string summary(const core::FrameCounters::Snapshot& counters) const;

 private:
  using Clock = std::chrono::steady_clock;
  // latency: header stamp -> publish (ros::Time, sim time under a bag with --clock); arrival:
  // the synchronised pair's arrival in the node -> publish (wall clock, steady_clock).
  struct Window {
    double latency_sum_ms = 0, latency_max_ms = 0, inference_sum_ms = 0;
    double arrival_sum_ms = 0, arrival_max_ms = 0;
    std::uint64_t frames = 0;
  };

  mutable std::mutex mutex_;  // guards everything below
  Window window_, total_;
  core::FrameCounters::Snapshot last_snapshot_;
  Clock::time_point last_diagnose_;
  double last_input_rate_ = 0, last_output_rate_ = 0;  // Hz
  int last_samples_ = 0;
};

}  // namespace bayes_stereo
