#pragma once

#include <mutex>
#include <opencv2/core.hpp>
#include <optional>
#include <set>
#include <utility>

#include "bayes_stereo/runtime/estimator.hpp"

namespace bayes_stereo::core {

/// \brief The node's frame-time log per input size: which frame of a new size is the one timed
/// at that size, and the mean time of the kFramesMeasured frames after it.
///
/// The first input size is timed on its own first frame (primeInputSize(), then the frame's own
/// estimate): that frame gives the start-up estimate and is left out of the measured mean,
/// which is then a separate check of it. A later new size is logged once (the warm-up model's
/// estimate) and measured from its first frame. Each size once, the first kMaxSizes (a stream
/// of many sizes, e.g. a dataset's, would log each frame); a size change restarts the count.
/// Thread-safe.
class FrameTimeLog {
 public:
  static constexpr int kFramesMeasured = 5;
  static constexpr int kMaxSizes = 8;

  /// What begin() asks of the frame.
  enum class Start {
    kKnown,     ///< nothing to log
    kNewSize,   ///< a new input size: log the warm-up model's estimate for it
    kTimeHere,  ///< the first input size: time this frame at its own size and log that
  };

  /// \brief A frame of `input` is about to be estimated.
  Start begin(const cv::Size& input);

  /// The mean of a size's first kFramesMeasured counted frames.
  struct Measured {
    double mean_ms = 0.0;
    bool after_timed_frame = false;  ///< the size's first frame was kTimeHere (not counted)
  };

  /// \brief A frame of `input` was published after `ms` of inference (StereoEstimate::total_ms);
  /// `timing_frame`: it was the kTimeHere frame (not counted). The size's mean when this frame
  /// is its kFramesMeasured-th counted one, else nothing.
  std::optional<Measured> frameDone(const cv::Size& input, double ms, bool timing_frame);

 private:
  std::mutex mutex_;
  cv::Size current_;                     // the size of the last begin() that changed it
  int counted_ = kFramesMeasured;        // frames of current_ in the mean so far
  double sum_ms_ = 0.0;                  // their summed inference time
  bool timed_ = false;                   // current_'s first frame was kTimeHere
  std::set<std::pair<int, int>> sizes_;  // the sizes logged so far
};

/// \brief primeInputSize()'s timed frames, ms (0: not run).
struct PrimedTimes {
  double own_ms = 0.0;    ///< in the estimator's own mode
  double other_ms = 0.0;  ///< in the other uncertainty mode
  /// In the own mode with the SGBM fusion off, when the own frame ran the fusion's own SGBM
  /// (not the hints' map): the fusion's part of a frame is own_ms minus this.
  double without_fusion_ms = 0.0;
};

/// \brief What a frame at the first input size runs before its own estimate, so that its own
/// estimate is a warm frame of that size: when `time_other_mode`, one untimed and one timed
/// frame in the other uncertainty mode (`est`'s mode restored after, also on a throw), then one
/// untimed frame in `est`'s mode (the size's one-time costs: allocations, oneDNN primitives),
/// when that one ran the fusion's own SGBM one timed with the fusion off (on again after, also
/// on a throw), and last one timed. The node's start-up estimate is the mean of that last frame
/// and the frame's own.
/// Not thread-safe for `est` (one caller, as estimate()).
PrimedTimes primeInputSize(StereoEstimator& est, const cv::Mat& left, const cv::Mat& right,
                           bool time_other_mode);

}  // namespace bayes_stereo::core
