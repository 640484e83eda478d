#pragma once

#include <torch/torch.h>

#include <cstdint>
#include <deque>
#include <memory>
#include <mutex>
#include <opencv2/core.hpp>
#include <string>
#include <utility>
#include <vector>

#include "bayes_stereo/runtime/checkpoint.hpp"
#include "bayes_stereo/runtime/posterior_anchor.hpp"

namespace bayes_stereo::core {

/// \brief Settings of online self-supervised adaptation (the node's background lane). Plain
/// data; validate() before use.
struct OnlineAdaptationOptions {
  int ring_frames = 8;   ///< recent accepted frames the steps draw from
  int guard_frames = 4;  ///< recent accepted frames held back for the guard (never trained on)
  int guard_every = 4;   ///< every n-th accepted frame is held back (>= 2)
  int round_steps = 25;  ///< adaptation steps between two guard decisions
  double learning_rate = 2e-5;      ///< RMSProp's
  double photometric_weight = 1.0;  ///< MADNet's reconstruction loss of the warped right view
  /// SGBM's left-right-checked disparities as a proxy: their Laplace NLL under the predicted
  /// scale (models with an aleatoric head, as adapt), else L1 (px).
  double proxy_weight = 1.0;
  /// KL / this is the ELBO's KL term per step (the lab's default: 20,000 examples of 256x128 px).
  double kl_denominator = 20000.0 * 256 * 128;
  /// The KL term is to the shipped posterior, KL(q || q_shipped), instead of to the N(0, s^2)
  /// prior of training: the posterior the model shipped with is the prior of its adaptation
  /// (variational continual learning, Nguyen et al. 2018), so a weight moves from where it
  /// was in proportion to how unsure the shipped posterior was of it.
  bool anchor_to_shipped = true;
  /// Batch-norm layers keep the shipped running statistics during the steps (eval-mode batch
  /// norm; its scale and shift still learn): one rig's crops would otherwise replace them.
  bool freeze_batch_norm = true;
  int crop_width = 256;  ///< px at the network's input: each step's random crop (<= the frame)
  int crop_height = 128;
  double min_view_std = 2.0;    ///< grey levels: a flatter view is refused (black, covered)
  double frozen_change = 0.25;  ///< mean |change| (grey levels) below which a view is frozen
  /// SGBM's checked share below which a frame is refused. At the node's budget the real pairs of
  /// Middlebury 2005/2006 check 0.69-0.95 and EuRoC's 0.87; another scene's left view beside a
  /// right view (a frozen right camera) 0.14-0.20, with a match residual that alone does not
  /// tell it from EuRoC's grey views (0.46 against 0.34-0.39).
  double min_hint_density = 0.35;
  /// A frame is unmatched when the left view and the right view warped by SGBM's checked
  /// disparities differ by more than this times the left view's contrast (grey std) on average
  /// (SGBM's smoothness finds "consistent" disparities even between unrelated views).
  double max_match_residual = 0.5;
  /// The frame is taken for swapped views when SGBM with the views exchanged checks this much
  /// more of it (share of pixels) than with the views as given.
  double swap_margin = 0.05;
  /// The guard publishes a candidate whose signals (photometric, SGBM error, SGBM NLL) are each
  /// at most (1 + this) times those of the weights in use: 0 = no worse.
  double guard_tolerance = 0.0;
  std::uint64_t seed = 0;  ///< crops and Flipout noise of step k come from (seed, k)
  /// Throws ConfigError naming the field and the value.
  void validate() const;
};

/// \brief Why a frame is or is not learnt from.
enum class FrameVerdict {
  kAccepted,      ///< learnt from (or held back for the guard)
  kFlatView,      ///< a view has almost no contrast (black or covered camera)
  kFrozenView,    ///< one view did not change while the other did (a stalled driver)
  kSwappedViews,  ///< the views match better exchanged (left and right swapped)
  kUnmatched,     ///< too few pixels pass SGBM's left-right check (not a rectified pair)
};
/// \brief "accepted", "flat view", "frozen view", "swapped views", "unmatched".
const char* frameVerdictName(FrameVerdict v);

/// \brief The screen of one frame: the verdict and, when it was computed, SGBM's checked
/// disparities (CV_32FC1 px, 0 = none: the proxy labels and the guard's agreement reference).
struct FrameScreen {
  FrameVerdict verdict = FrameVerdict::kAccepted;
  double hint_density = 0.0;     ///< share of pixels SGBM checked, views as given
  double swapped_density = 0.0;  ///< the same with the views exchanged (0 when not computed)
  double match_residual = 0.0;   ///< mean |left - warped right| / the left's grey std
  cv::Mat hints;
};

/// \brief Screens a rectified pair (CV_8UC3 BGR, one size) against the streams that cannot be
/// learnt from; `previous_*` are the last offered frame's views (empty: none). Runs SGBM twice
/// over [0, max_disparity) px. Throws InputError on images of different sizes or types.
FrameScreen screenFrame(const cv::Mat& left, const cv::Mat& right, const cv::Mat& previous_left,
                        const cv::Mat& previous_right, int max_disparity,
                        const OnlineAdaptationOptions& options);

/// \brief Weights the inference lanes may take: every parameter and buffer of the network, in
/// named_parameters() then named_buffers() order, as immutable copies. version 0 = shipped.
struct PublishedWeights {
  long long version = 0;
  std::vector<std::pair<std::string, torch::Tensor>> state;
};

/// \brief The guard's figures on the held-back frames, candidate against the weights in use.
/// \brief The guard's signals of one set of weights (mean weights) on the held-back frames,
/// each a mean over the frames.
struct GuardSignals {
  double photometric = 0.0;  ///< photometricLoss()
  double sgbm_error = 0.0;   ///< mean |d - SGBM| over SGBM's checked pixels (px)
  /// Laplace NLL of SGBM's checked disparities under the predicted scale (0: no aleatoric head):
  /// the check that the published sigma still fits what the robot can see.
  double sgbm_nll = 0.0;
};

/// \brief One guard round: the weights in use against the candidate.
struct GuardDecision {
  bool published = false;
  GuardSignals in_use, candidate;
};

/// \brief Counters of an OnlineAdapter (a copy).
struct OnlineAdaptationStats {
  long long offered = 0, accepted = 0, refused_flat = 0, refused_frozen = 0, refused_swapped = 0,
            refused_unmatched = 0, dropped = 0;  ///< frames (dropped: pending overflow)
  long long steps = 0, rounds = 0, swaps = 0, rollbacks = 0, resets = 0;
  double last_loss = 0.0;     ///< of the last step
  double work_seconds = 0.0;  ///< wall time inside work()
  GuardDecision last_guard;
  long long version = 0;  ///< of the published weights
};

/// \brief Online self-supervised adaptation of a network on the frames it runs on: the
/// photometric + SGBM-proxy + KL loss of the lab's `adapt` on random crops of recent frames,
/// and a guard that publishes the adapted weights only when, on held-back recent frames, they do
/// no worse than the weights in use by both the photometric error and the agreement with SGBM's
/// checked pixels; otherwise the adaptation rolls back to the weights in use.
/// Threading: offer(), published() and stats() are thread-safe and cheap (copies under a
/// mutex); work(), save(), resume() and reset() serialise on a second mutex, so they may be
/// called from different threads but run one at a time.
class OnlineAdapter {
 public:
  /// `shipped`: the network the node loaded (its options and meta); its weights are copied.
  OnlineAdapter(const LoadedNetwork& shipped, const OnlineAdaptationOptions& options);
  ~OnlineAdapter();
  OnlineAdapter(const OnlineAdapter&) = delete;
  OnlineAdapter& operator=(const OnlineAdapter&) = delete;

  /// Queues a rectified pair at the network's input size (CV_8UC3 BGR; copied). The queue keeps
  /// the newest ring_frames; older pending frames are dropped (counted).
  void offer(const cv::Mat& left, const cv::Mat& right);
  /// Screens the pending frames, then one adaptation step when there is a frame to learn from,
  /// and a guard decision after every round_steps steps. Returns false when it had nothing to do.
  bool work();
  /// The weights in use (shared, never changed after publication).
  std::shared_ptr<const PublishedWeights> published() const;
  OnlineAdaptationStats stats() const;
  /// Writes the weights in use as a checkpoint, atomically (a temporary file, then rename), its
  /// metadata naming the parent model, the steps and the data. Throws ModelLoadError on failure.
  void save(const std::string& path);
  /// Takes the weights of an adapted checkpoint of the same architecture (else ModelLoadError)
  /// as the weights in use and the start of further adaptation.
  void resume(const std::string& path);
  /// Back to the shipped weights (published as a new version); the frames are kept.
  void reset();

 private:
  struct Frame;
  void screenPending();
  double step();
  GuardDecision guardRound();
  void publish();
  std::shared_ptr<PublishedWeights> snapshot(GcNet& net, long long version) const;

  OnlineAdaptationOptions options_;
  LoadedNetwork shipped_;
  mutable std::mutex mutex_;  // guards pending_, published_, stats_
  std::deque<std::pair<cv::Mat, cv::Mat>> pending_;
  std::shared_ptr<const PublishedWeights> published_;
  OnlineAdaptationStats stats_;
  std::mutex work_mutex_;  // guards everything below
  GcNet training_{nullptr}, in_use_{nullptr};
  /// anchor_to_shipped: each Bayesian layer of training_ with the shipped (mu, sigma), detached.
  PosteriorAnchor anchor_;
  torch::Tensor klTerm() const;
  std::unique_ptr<torch::optim::RMSprop> optimizer_;
  std::deque<Frame> ring_, guard_;
  cv::Mat previous_left_, previous_right_;
  long long accepted_ = 0, steps_ = 0, adapted_steps_ = 0;
  std::string resumed_from_;
};

}  // namespace bayes_stereo::core
