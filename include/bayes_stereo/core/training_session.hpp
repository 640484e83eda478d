#pragma once

#include <atomic>
#include <functional>
#include <string>

#include "bayes_stereo/core/model_options.hpp"
#include "bayes_stereo/core/trainer.hpp"

namespace bayes_stereo::core {

/// \brief A whole training run on the synthetic generator, resumable bit for bit.
struct TrainRunOptions {
  ModelOptions model;               ///< architecture (variant + preset + knobs)
  TrainOptions train;               ///< recipe (RMSProp lr, crop, KL scaling, seed)
  std::string out_dir;              ///< checkpoint.pt, optimizer.pt, train_log.csv, val_log.csv
  long long steps = 20000;          ///< stop after this many optimiser steps in total
  bool resume = false;              ///< continue from out_dir/checkpoint.pt
  int val_every = 1000;             ///< steps between validations (0 = never)
  int val_count = 20;               ///< synthetic val-split pairs per validation
  double checkpoint_minutes = 5.0;  ///< wall time between checkpoints
  int log_every = 50;               ///< steps per progress line / CSV row
  bool progress_bar = true;         ///< draw a \r progress bar on stderr
  std::string command;              ///< the command line, stored in the checkpoint's provenance
  void validate() const;
};

/// \brief Runs (or resumes) training until `steps` or until `stop` becomes true (SIGINT), then
/// writes a checkpoint. Returns the number of steps done in total. Throws ConfigError /
/// ModelLoadError / InputError.
long long runTraining(const TrainRunOptions& options, const std::atomic<bool>* stop = nullptr);

}  // namespace bayes_stereo::core
