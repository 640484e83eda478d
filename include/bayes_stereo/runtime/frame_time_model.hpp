#pragma once

#include <opencv2/core.hpp>

#include "bayes_stereo/runtime/estimator.hpp"

namespace bayes_stereo::core {

/// \brief A frame's wall time on this machine as a fixed part, a part per network pixel and a
/// part per output pixel (the upsampling to the input size), fitted from frames timed at two
/// network sizes. In MC mode the network parts scale with the rounds ceil(T / workers); a
/// propagation frame is one pass whatever T.
struct FrameTimeModel {
  double fixed_ms = 0.0;           ///< per frame, ms (>= 0)
  double ms_per_network_px = 0.0;  ///< ms per network pixel (>= 0)
  double ms_per_output_px = 0.0;   ///< upsampling, ms per output pixel (>= 0)
  /// The SGBM fusion (SamplerOptions::sgbm_fusion; 0: off): ms per input pixel and SGBM level.
  /// SGBM searches fusion_levels_at_scale_1 / scale levels, scale = the network's / the input's.
  double ms_per_fusion_px_level = 0.0;
  double fusion_levels_at_scale_1 = 0.0;
  /// A frame at its input's own size reuses the guided network's hints' SGBM for the fusion
  /// (StereoEstimate::fusion_reused_sgbm): its fusion costs next to nothing.
  bool fusion_free_at_scale_1 = false;
  int samples = 1, workers = 1;  ///< the T and W the frames were timed with
  bool propagation = false;

  /// \brief ms the fusion adds to a frame of `net_px` network pixels whose input is `output`
  /// (empty: the network's own size).
  double fusionMs(double net_px, const cv::Size& output) const;

  /// \brief ms of a frame whose network input is `net` and whose outputs are upsampled to
  /// `output` (empty: not upsampled), with T = `samples` on `workers` workers.
  double predict(const cv::Size& net, const cv::Size& output, int samples, int workers) const;

  /// \brief The most network pixels a frame may have to take at most `ms` (its outputs
  /// upsampled to `output`), with T = `samples` on `workers` workers: the budget that holds a
  /// rate on this machine. 0 when even a frame without network pixels takes longer.
  double networkPixelsFor(double ms, const cv::Size& output, int samples, int workers) const;
};

/// \brief One timed frame: what fitFrameTimeModel() reads.
struct TimedFrame {
  cv::Size net;            ///< the network input, px
  cv::Size output;         ///< the upsampled output, px (empty when not upsampled)
  double total_ms = 0;     ///< StereoEstimate::total_ms
  double upsample_ms = 0;  ///< StereoEstimate::upsample_ms
  /// What the fusion added to the frame (the same frame with it minus without), ms; 0: off.
  double fusion_ms = 0;
  int fusion_levels = 0;       ///< StereoEstimate::fusion_levels of the frame with the fusion
  bool fusion_reused = false;  ///< the fusion at this size reused the hints' SGBM
  /// The fusion's own SGBM's wall time in that frame, ms (0: not timed): the most its part can
  /// be (it runs on its own thread), which bounds a difference of two noisy frame times.
  double fusion_sgbm_ms = 0;
};

/// \brief The model through two frames of different network sizes (a line in the network
/// pixels, its intercept clamped to [0, the larger frame's network time]), the larger frame's
/// upsampling per output pixel and its fusion per input pixel and SGBM level (at most its SGBM's
/// own wall time when timed). Throws ConfigError
/// unless the sizes differ and the times are finite and >= 0.
FrameTimeModel fitFrameTimeModel(const TimedFrame& large, const TimedFrame& small, int samples,
                                 int workers, bool propagation);

/// \brief Times `est` on `left`/`right` and on the pair at half width and height (INTER_AREA),
/// each the faster of two frames after one untimed frame of its size, and fits the model with
/// `est`'s T, workers and mode. With the SGBM fusion on, the larger pair is timed in three
/// pairs of frames with and without it (running its own SGBM), after one untimed frame each:
/// the median difference is the fusion's part at any scale but 1, the fastest frame without it
/// the larger pair's time; a last frame tells whether the fusion at the input's own size reuses
/// the hints' SGBM. The fusion's settings are restored after.
/// Not thread-safe for `est` (one caller, as estimate()).
FrameTimeModel measureFrameTimeModel(StereoEstimator& est, const cv::Mat& left,
                                     const cv::Mat& right);

}  // namespace bayes_stereo::core
