#pragma once

#include <torch/torch.h>

#include <atomic>
#include <opencv2/core.hpp>
#include <string>
#include <vector>

#include "bayes_stereo/lab/distributed.hpp"
#include "bayes_stereo/lab/trainer.hpp"
#include "bayes_stereo/runtime/self_supervision.hpp"

namespace bayes_stereo::core {

/// \brief One rectified real stereo pair without ground truth. The matrices own their data.
struct RealPair {
  std::string name;  ///< "<source>/<file stem>"
  cv::Mat left;      ///< CV_8UC3 BGR
  cv::Mat right;     ///< CV_8UC3 BGR, same size
};

/// \brief Pairs from two folders matched by file name (*.png, *.jpg, *.ppm), sorted by name.
/// Throws InputError when a folder is missing, holds no pair, or a pair's sizes differ.
std::vector<RealPair> readPairFolders(const std::string& left_dir, const std::string& right_dir,
                                      const std::string& source);

/// \brief Rectification of an EuRoC MAV stereo rig from its mav0/cam0|cam1/sensor.yaml
/// (pinhole + radial-tangential intrinsics, T_BS body poses; T_c1_c0 = inv(T_B_c1) T_B_c0).
struct EurocRig {
  cv::Size size;            ///< image size (px)
  cv::Mat map_lx, map_ly;   ///< cv::remap maps of the left (cam0) view
  cv::Mat map_rx, map_ry;   ///< and of the right (cam1) view
  double focal_px = 0.0;    ///< rectified focal length (px)
  double baseline_m = 0.0;  ///< rectified baseline (m), > 0
};

/// \brief Reads both sensor.yaml files under `mav0_dir` and computes the rectification
/// (cv::stereoRectify, alpha 0: only valid pixels). Throws InputError naming the file/field.
EurocRig eurocRectification(const std::string& mav0_dir);

/// \brief Every `every`-th frame of mav0/cam0|cam1/data.csv, rectified with `rig`, as BGR pairs.
std::vector<RealPair> readEuroc(const std::string& mav0_dir, const EurocRig& rig, int every = 1);

/// \brief Self-supervised adaptation of a checkpoint on real pairs. Plain data; validate().
struct AdaptRunOptions {
  std::string init;              ///< checkpoint to adapt
  std::string out_dir;           ///< checkpoint.pt, optimizer.pt, adapt_log.csv, state.json
  std::vector<RealPair> pairs;   ///< the unlabeled real pairs
  std::string data_description;  ///< what `pairs` are, stored in the checkpoint's metadata
  /// lr (default here 1e-4), crop, KL scaling, seed, warm-up. Its decay_start counts from the
  /// adaptation's first step (0 = decay over the whole run when lr_final > 0).
  TrainOptions train;
  long long steps = 2000;  ///< adaptation steps of this run (after the init's steps)
  double photometric_weight = 1.0;
  double proxy_weight = 1.0;  ///< SGBM (left-right checked) proxy labels, Kendall/L1
  /// The proxy term as L1 on the disparity even for an aleatoric model. The proxy labels are the
  /// hints the model is fed, so Kendall's loss on them cannot tell a wrong hint from a right one;
  /// with this the aleatoric head learns from the synthetic steps (true GT) only.
  bool proxy_l1 = false;
  /// > 0: the proxy term only on the labels within this many px of the network's own disparity
  /// (detached): it learns precision where the two agree, not SGBM's gross errors. 0 = all labels.
  double proxy_agreement = 0.0;
  int synthetic_every = 2;  ///< every n-th step is a synthetic GT step (0 = none)
  /// The KL term is to the starting checkpoint's posterior (PosteriorAnchor; `init` also when
  /// resuming) instead of to the N(0, s^2) prior of training, as the node's online adaptation.
  bool anchor_to_start = false;
  double min_scale = 0.5;  ///< each step resizes its pair by a factor in [min, max]
  double max_scale = 1.0;
  /// > 0: the init checkpoint (which has no refinement) gets a fresh one of this many blocks
  /// (ModelOptions::refine_blocks) before the first step; a refined init must have this many.
  int refine_blocks = 0;
  bool resume = false;
  /// Examples per step and rank, each forwarded alone (the step's gradient is their mean).
  int batch = 1;
  /// Data-parallel ranks (world_size 1 = one process): gradients averaged over the ranks every
  /// step, each rank its own examples (seeded by rank), rank 0 alone writes out_dir.
  DistributedOptions distributed;
  double checkpoint_minutes = 5.0;
  int log_every = 50;
  bool progress_bar = true;
  std::string command;
  void validate() const;
};

/// \brief Runs (or resumes) the adaptation; returns the total step count of the checkpoint.
long long runAdaptation(const AdaptRunOptions& options, const std::atomic<bool>* stop = nullptr);

}  // namespace bayes_stereo::core
