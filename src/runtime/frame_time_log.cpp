#include "bayes_stereo/runtime/frame_time_log.hpp"

#include <utility>

namespace bayes_stereo::core {

FrameTimeLog::Start FrameTimeLog::begin(const cv::Size& input) {
  std::lock_guard<std::mutex> lock(mutex_);
  if (input == current_) return Start::kKnown;
  current_ = input;
  counted_ = 0;
  sum_ms_ = 0.0;
  timed_ = false;
  if (static_cast<int>(sizes_.size()) >= kMaxSizes ||
      !sizes_.insert({input.width, input.height}).second) {
    counted_ = kFramesMeasured;  // no timing log either
    return Start::kKnown;
  }
  timed_ = sizes_.size() == 1;
  return timed_ ? Start::kTimeHere : Start::kNewSize;
}

std::optional<FrameTimeLog::Measured> FrameTimeLog::frameDone(const cv::Size& input, double ms,
                                                              bool timing_frame) {
  std::lock_guard<std::mutex> lock(mutex_);
  if (timing_frame || input != current_ || counted_ >= kFramesMeasured) return std::nullopt;
  ++counted_;
  sum_ms_ += ms;
  if (counted_ < kFramesMeasured) return std::nullopt;
  return Measured{sum_ms_ / kFramesMeasured, timed_};
}

namespace {

// Runs `undo` when the scope ends, however it ends.
template <typename F>
class Undo {
 public:
  explicit Undo(F undo) : undo_(std::move(undo)) {}
  Undo(const Undo&) = delete;
  Undo& operator=(const Undo&) = delete;
  ~Undo() { undo_(); }

 private:
  F undo_;
};

}  // namespace

PrimedTimes primeInputSize(StereoEstimator& est, const cv::Mat& left, const cv::Mat& right,
                           bool time_other_mode) {
  PrimedTimes t;
  if (time_other_mode) {
    const UncertaintyMode mode = est.options().uncertainty_mode;
    const Undo restore([&] { est.setUncertaintyMode(mode); });  // a mode it had: cannot throw
    est.setUncertaintyMode(mode == UncertaintyMode::kPropagation ? UncertaintyMode::kMonteCarlo
                                                                 : UncertaintyMode::kPropagation);
    est.estimate(left, right);
    t.other_ms = est.estimate(left, right).total_ms;
  }
  // Then its own mode: one untimed frame (the size's one-time costs), one without the fusion
  // when it runs its own SGBM here, and last one timed, so that the caller's estimate follows
  // frames of its own mode and size.
  const StereoEstimate first = est.estimate(left, right);
  if (first.fusion_levels > 0 && !first.fusion_reused_sgbm) {
    const Undo restore([&] { est.setSgbmFusion(true); });
    est.setSgbmFusion(false);
    t.without_fusion_ms = est.estimate(left, right).total_ms;
  }
  t.own_ms = est.estimate(left, right).total_ms;
  return t;
}

}  // namespace bayes_stereo::core
