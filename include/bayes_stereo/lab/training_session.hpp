#pragma once

#include <atomic>
#include <functional>
#include <string>

#include "bayes_stereo/lab/distributed.hpp"
#include "bayes_stereo/lab/synthetic_generator.hpp"
#include "bayes_stereo/lab/trainer.hpp"
#include "bayes_stereo/lab/warm_start.hpp"
#include "bayes_stereo/runtime/model_options.hpp"
#include "bayes_stereo/runtime/stereo_model.hpp"

namespace bayes_stereo::core {

/// \brief A whole training run on the synthetic generator, resumable bit for bit.
struct TrainRunOptions {
  ModelOptions model;       ///< architecture (variant + preset + knobs)
  TrainOptions train;       ///< recipe (RMSProp lr, crop, KL scaling, seed)
  std::string out_dir;      ///< checkpoint.pt, optimizer.pt, train_log.csv, val_log.csv
  long long steps = 20000;  ///< stop after this many optimiser steps in total
  /// Examples per optimiser step on each rank (each forwarded alone, gradients accumulated).
  /// Step s of rank r takes the examples (s x world_size + r) x batch + j, j < batch: the ranks'
  /// shards of one stream, and 1 rank x batch N x ... sees the same examples as N ranks x batch 1.
  int batch = 1;
  /// Data-parallel ranks (world_size 1 = this process alone). Rank 0 alone writes the
  /// checkpoint, logs and progress; --resume reads out_dir on every rank (a shared folder).
  DistributedOptions distributed;
  bool resume = false;              ///< continue from out_dir/checkpoint.pt
  int val_every = 1000;             ///< steps between validations (0 = never)
  int val_count = 20;               ///< synthetic val-split pairs per validation
  double checkpoint_minutes = 5.0;  ///< wall time between checkpoints
  int log_every = 50;               ///< steps per progress line / CSV row
  bool progress_bar = true;         ///< draw a \r progress bar on stderr
  std::string command;              ///< the command line, stored in the checkpoint's provenance
  /// Fresh runs only: start from this checkpoint's weights (warmStart(): options may differ in
  /// prior/posterior sigma and hint channels) and its step count, with a fresh optimiser.
  std::string init_from;
  /// With init_from: set every posterior std to model.posterior_sigma_init (else kept).
  bool reset_posterior = false;
  void validate() const;
};

/// \brief The generator options of the training scenes: the recipe's crop and scene mix
/// (TrainOptions::textureless, camouflage), disparities below 0.95 x `max_disparity`.
SyntheticOptions trainingSceneOptions(const TrainOptions& train, int max_disparity);

/// \brief Makes the hints (CV_32FC1 px, 0 = none) wrong in one region, drawn from `seed`: an
/// ellipse centred anywhere in the image, its semi-axes 1/8 to 1/3 of the width and height,
/// where every hint moves by one offset of 3 to 16 px of either sign; a moved hint outside
/// (0, max_disparity) is dropped (0). Hints outside the ellipse are unchanged.
void corruptHints(cv::Mat& hints, float max_disparity, std::uint64_t seed);

/// \brief The training example of `step`: train-split scene `step`, the recipe's augmentation and
/// (hinted models) SGBM hints unless dropped, with one wrong region of them by chance
/// (TrainOptions::hint_corruption), all drawn from (train.seed, step).
TrainingBatch syntheticTrainingBatch(const SyntheticGenerator& gen, const ModelOptions& model,
                                     const TrainOptions& train, long long step);

/// \brief "[####....] done/total": the 24-character bar and count that every training and
/// adaptation progress line starts with.
std::string progressBar(long long done, long long total);

/// \brief A progress line: redrawn in place on stderr (`progress_bar`) or one line on stdout.
void printProgress(const std::string& line, bool progress_bar);

/// \brief Writes the network (checkpoint, with `meta`) and the optimiser state, each replaced
/// atomically, so an interrupted run resumes from a consistent pair.
void saveTrainerState(const std::string& checkpoint, const std::string& optimizer, GcNet& net,
                      Trainer& trainer, const CheckpointMeta& meta);

/// \brief Runs (or resumes) training until `steps` or until `stop` becomes true (SIGINT), then
/// writes a checkpoint. Returns the number of steps done in total. Throws ConfigError /
/// ModelLoadError / InputError.
long long runTraining(const TrainRunOptions& options, const std::atomic<bool>* stop = nullptr);

}  // namespace bayes_stereo::core
