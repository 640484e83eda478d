#include "bayes_stereo/nodelet_diagnostics.hpp"

#include <diagnostic_updater/DiagnosticStatusWrapper.h>
#include <unistd.h>

#include <algorithm>
#include <cstdio>
#include <fstream>

namespace bayes_stereo {

namespace {

double residentMiB() {
  std::ifstream statm("/proc/self/statm");
  long pages = 0, resident = 0;
  if (!(statm >> pages >> resident)) return 0.0;
  return resident * static_cast<double>(sysconf(_SC_PAGESIZE)) / (1024.0 * 1024.0);
}

// Every parameter in effect (launch files pass them all through; tests read them here).
void addParameters(diagnostic_updater::DiagnosticStatusWrapper& stat, const NodeOptions& options,
                   const RuntimeOptions& rt) {
  stat.add("param model", options.model);
  stat.add("param num_samples", options.runtime.num_samples);
  stat.add("param num_workers", options.num_workers);
  stat.add("param threads_per_worker", options.threads_per_worker);
  stat.add("param frames_in_flight", options.frames_in_flight);
  stat.add("param seed", options.seed);
  stat.add("param hints", options.hints);
  stat.add("param bf16_3d", options.bf16_3d);
  stat.add("param approximate_sync", options.approximate_sync);
  stat.add("param image_topic", options.image_topic);
  stat.add("param queue_size", options.queue_size);
  stat.add("param publish_queue_size", options.publish_queue_size);
  stat.add("param max_stamp_skew", options.max_stamp_skew);
  stat.add("param max_pending", options.max_pending);
  stat.add("param input_scale", options.input_scale);
  stat.add("param max_input_pixels", options.max_input_pixels);
  stat.add("param max_sigma", rt.max_sigma);
  stat.add("param viz_auto_range", rt.viz_auto_range);
  stat.add("param viz_disparity_min", rt.viz_disparity_min);
  stat.add("param viz_disparity_max", rt.viz_disparity_max);
  stat.add("param viz_aleatoric_std_max", rt.viz_aleatoric_std_max);
  stat.add("param viz_epistemic_std_max", rt.viz_epistemic_std_max);
  stat.add("param online_adaptation", options.online_adaptation);
  stat.add("param adaptation_period", options.adaptation_period);
  stat.add("param adapted_model_path", options.adapted_model_path);
  stat.add("param diagnostic_period", options.diagnostic_period);
  stat.add("param error_throttle", options.error_throttle);
}

}  // namespace

NodeletDiagnostics::NodeletDiagnostics() : last_diagnose_(Clock::now()) {}

void NodeletDiagnostics::recordFrame(double arrival_ms, double latency_ms, double inference_ms,
                                     int samples) {
  std::lock_guard<std::mutex> lock(mutex_);
  for (Window* w : {&window_, &total_}) {
    w->arrival_sum_ms += arrival_ms;
    w->arrival_max_ms = std::max(w->arrival_max_ms, arrival_ms);
    w->latency_sum_ms += latency_ms;
    w->latency_max_ms = std::max(w->latency_max_ms, latency_ms);
    w->inference_sum_ms += inference_ms;
    ++w->frames;
  }
  last_samples_ = samples;
}

std::string NodeletDiagnostics::summary(const core::FrameCounters::Snapshot& counters) const {
  std::lock_guard<std::mutex> lock(mutex_);
  const double n = total_.frames ? static_cast<double>(total_.frames) : 1.0;
  char line[640];
  std::snprintf(line, sizeof(line),
                "bayes_stereo: %s; latency arrival->publish (wall clock) mean %.1f ms, max %.1f "
                "ms; stamp->publish mean %.1f ms, max %.1f ms; inference mean %.1f ms",
                counters.toString().c_str(), total_.arrival_sum_ms / n, total_.arrival_max_ms,
                total_.latency_sum_ms / n, total_.latency_max_ms, total_.inference_sum_ms / n);
  return line;
}

void NodeletDiagnostics::diagnose(diagnostic_updater::DiagnosticStatusWrapper& stat,
                                  const core::FrameCounters::Snapshot& s,
                                  const NodeOptions& options, const RuntimeOptions& rt,
                                  const DiagnosticContext& context) {
  std::lock_guard<std::mutex> lock(mutex_);
  const auto now = Clock::now();
  const double dt = std::chrono::duration<double>(now - last_diagnose_).count();
  if (dt > 0.0) {
    last_input_rate_ = (s.received - last_snapshot_.received) / dt;
    last_output_rate_ = (s.processed - last_snapshot_.processed) / dt;
  }
  std::uint64_t input_errors = 0;
  for (int i = 0; i < static_cast<int>(core::DropReason::kCount); ++i) {
    const auto r = static_cast<core::DropReason>(i);
    if (r != core::DropReason::kReplaced && r != core::DropReason::kShutdown &&
        r != core::DropReason::kLostUpstream)
      input_errors += s.dropped[i] - last_snapshot_.dropped[i];
  }
  if (input_errors)
    stat.summaryf(diagnostic_msgs::DiagnosticStatus::WARN, "%llu frame(s) dropped for bad input",
                  static_cast<unsigned long long>(input_errors));
  else if (!context.subscribed)
    stat.summary(diagnostic_msgs::DiagnosticStatus::OK, "idle (no output subscribers)");
  else
    stat.summaryf(diagnostic_msgs::DiagnosticStatus::OK, "%.1f Hz in, %.1f Hz out",
                  last_input_rate_, last_output_rate_);
  stat.add("model", context.model_name);
  stat.add("random weights", context.random_weights);
  stat.add("num_samples (T)", rt.num_samples);
  stat.add("samples last frame", last_samples_);
  stat.add("num_workers", options.num_workers);
  stat.add("threads_per_worker", options.threads_per_worker);
  stat.add("max_pending", options.max_pending);
  addParameters(stat, options, rt);
  stat.add("subscribed", context.subscribed);
  stat.add("left image topic", context.left_image_topic);
  stat.addf("input rate (Hz)", "%.2f", last_input_rate_);
  stat.addf("output rate (Hz)", "%.2f", last_output_rate_);
  // Arrival -> publish is wall clock (what a robot waits); stamp -> publish uses ros::Time and is
  // only meaningful when the stamps and the clock agree (a live rig, or a bag under --clock).
  const double n = window_.frames ? static_cast<double>(window_.frames) : 0.0;
  stat.addf("latency arrival->publish mean (ms)", "%.1f", n ? window_.arrival_sum_ms / n : 0.0);
  stat.addf("latency arrival->publish max (ms)", "%.1f", window_.arrival_max_ms);
  stat.addf("latency mean (ms)", "%.1f", n ? window_.latency_sum_ms / n : 0.0);
  stat.addf("latency max (ms)", "%.1f", window_.latency_max_ms);
  stat.addf("inference mean (ms)", "%.1f", n ? window_.inference_sum_ms / n : 0.0);
  stat.add("received", s.received);
  stat.add("processed", s.processed);
  stat.add("pending", s.pending);
  stat.add("dropped", s.droppedTotal());
  for (int i = 0; i < static_cast<int>(core::DropReason::kCount); ++i)
    stat.add(std::string("dropped: ") + core::dropReasonName(static_cast<core::DropReason>(i)),
             s.dropped[i]);
  stat.addf("rss (MiB)", "%.1f", residentMiB());
  window_ = Window{};
  last_snapshot_ = s;
  last_diagnose_ = now;
}

}  // namespace bayes_stereo
