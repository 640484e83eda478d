#pragma once

#include <torch/torch.h>

#include <memory>
#include <set>
#include <string>
#include <vector>

#include "bayes_stereo/runtime/error.hpp"

namespace bayes_stereo::core {

class CliArgs;

/// \brief A peer rank failed, never joined or could not be reached (message: which rank, when
/// known, and the timeout).
class DistributedError : public Error {
 public:
  using Error::Error;
};

/// \brief Where a rank of a data-parallel run stands. Plain data; validate() before use.
struct DistributedOptions {
  int world_size = 1;                     ///< ranks in all (1 = not distributed)
  int rank = 0;                           ///< this process, in [0, world_size)
  std::string master_host = "127.0.0.1";  ///< rank 0's address: it serves the rendezvous store
  int master_port = 29500;                ///< TCP port of the rendezvous store
  double timeout_s = 60.0;                ///< s: rendezvous, store and every collective
  bool enabled() const { return world_size > 1; }
  void validate() const;
};

/// \brief `--world-size N --rank R --master HOST:PORT --dist-timeout S`, each falling back to the
/// environment (WORLD_SIZE, RANK, MASTER_ADDR, MASTER_PORT); flags win. Values are validated.
DistributedOptions readDistributedFlags(const CliArgs& a);
/// \brief The value flags readDistributedFlags() reads, for a tool's CliArgs.
std::set<std::string> distributedFlagNames();

/// \brief One rank of a data-parallel group over LibTorch's c10d: a TCPStore rendezvous (rank 0
/// serves it) and a Gloo process group on the CPU. Every collective is bounded by
/// DistributedOptions::timeout_s; a failure throws DistributedError. Not thread-safe: one
/// training loop owns it, and every rank must make the same calls in the same order.
class DataParallel {
 public:
  /// Joins the group: throws DistributedError naming the ranks that did not join in time.
  explicit DataParallel(const DistributedOptions& options);
  ~DataParallel();
  DataParallel(const DataParallel&) = delete;
  DataParallel& operator=(const DataParallel&) = delete;

  int rank() const { return options_.rank; }
  int worldSize() const { return options_.world_size; }

  /// Copies rank 0's values of `tensors` (contiguous, same shapes on every rank) into them, in
  /// place (no autograd). Floating tensors travel as one flattened bucket.
  void broadcast(const std::vector<torch::Tensor>& tensors);
  /// Averages the gradients of `params` over the ranks (one flattened float32 bucket, summed by
  /// Gloo, divided by the world size; an absent gradient counts as zero) and, in the same bucket,
  /// `scalars`: they come back as the ranks' means.
  std::vector<double> averageGradients(const std::vector<torch::Tensor>& params,
                                       const std::vector<double>& scalars);
  /// The largest of every rank's `value` (MAX all-reduce, float64).
  double maxOver(double value);
  /// Bytes of the gradient bucket of the last averageGradients() call (float32 elements x 4).
  long long lastBucketBytes() const { return last_bucket_bytes_; }

 private:
  struct Impl;
  void allReduce(torch::Tensor& flat, bool max, const char* what);
  std::string peerText() const;
  DistributedOptions options_;
  std::unique_ptr<Impl> impl_;
  long long last_bucket_bytes_ = 0;
};

/// \brief This process's place in a run: the group (none when not distributed), the world size
/// and its rank. Rank 0 alone writes checkpoints, logs and progress.
struct RunRank {
  std::unique_ptr<DataParallel> group;
  int world = 1, rank = 0;
  bool writer() const { return rank == 0; }
  /// Data-parallel runs, on the writer: "<tool>: data-parallel over N ranks, B bytes all-reduced
  /// per step (gradients and `scalars` scalars, float32)" on stdout.
  void reportTraffic(const std::string& tool, int scalars) const;
};

/// \brief The start of a training run: the process's CPU runtime (configureCpuRuntime), the group
/// when `options.enabled()` (before any work: a rank that does not join is found first), and
/// `out_dir` created by the writer.
RunRank startRun(const DistributedOptions& options, const std::string& out_dir);

/// \brief Makes every rank start from rank 0's step, parameters and buffers (BatchNorm statistics,
/// counters): a collective, every rank calls it once before its first step. Later only the
/// gradients travel, so the weights stay equal; the running statistics a checkpoint keeps are rank
/// 0's own. Throws DistributedError when the ranks start at different steps (a rank resumed from
/// another folder than rank 0's).
void alignRanks(DataParallel& dp, torch::nn::Module& net, long long step);

}  // namespace bayes_stereo::core
