#pragma once

#include <atomic>
#include <functional>
#include <map>
#include <opencv2/core.hpp>
#include <set>
#include <string>
#include <vector>

#include "bayes_stereo/runtime/estimator.hpp"
#include "bayes_stereo/runtime/stereo_model.hpp"

namespace bayes_stereo::core {

class StereoModel;

/// \brief Minimal `--flag value` / `--switch` parser shared by the command-line tools.
///
/// Unknown flags, missing values and unparsable numbers throw ConfigError naming the flag; the
/// tools print that one line and exit with code 2.
class CliArgs {
 public:
  /// `value_flags` take a value (repeatable); `switches` take none.
  CliArgs(int argc, char** argv, const std::set<std::string>& value_flags,
          const std::set<std::string>& switches);
  /// True when any argument is --help (checked before parsing, so --help works with any flags).
  static bool wantsHelp(int argc, char** argv);
  bool has(const std::string& flag) const;
  /// Last value of `flag`; ConfigError if it is required and absent.
  std::string str(const std::string& flag) const;
  std::string str(const std::string& flag, const std::string& fallback) const;
  std::vector<std::string> all(const std::string& flag) const;
  long long integer(const std::string& flag, long long fallback) const;
  double real(const std::string& flag, double fallback) const;
  /// Comma-separated integers ("1,8,50").
  std::vector<int> integers(const std::string& flag, const std::vector<int>& fallback) const;

  /// As integer(), and the value must lie in [lo, hi] (else ConfigError naming flag, value and
  /// range). Every value that drives a division, an allocation or a loop goes through this.
  long long integer(const std::string& flag, long long fallback, long long lo, long long hi) const;
  /// As real(), and the value must be finite and in [lo, hi].
  double real(const std::string& flag, double fallback, double lo, double hi) const;
  /// As integers(), non-empty, each in [lo, hi].
  std::vector<int> integers(const std::string& flag, const std::vector<int>& fallback, int lo,
                            int hi) const;
  /// Comma-separated numbers ("0.5,1.0"), non-empty, each finite and in [lo, hi].
  std::vector<double> reals(const std::string& flag, const std::vector<double>& fallback, double lo,
                            double hi) const;

 private:
  std::map<std::string, std::vector<std::string>> values_;
  std::set<std::string> switches_;
};

/// \brief `text` as "WxH" (e.g. "320x240"): two integers (px), each in [lo, hi]. Else
/// ConfigError "<flag> <text>: expected WxH with lo <= W, H <= hi (e.g. 320x240)".
cv::Size parseSize(const std::string& flag, const std::string& text, int lo, int hi);

/// \brief Creates `dir` if needed and proves it writable by creating and removing a probe file,
/// so an unwritable output is found before the work. Throws InputError naming `flag` and `dir`.
void ensureWritableDir(const std::string& flag, const std::string& dir);

/// \brief Proves `file` can be written (its folder exists and accepts a new file) without
/// changing an existing file. Throws InputError naming `flag` and `file`.
void ensureWritableFile(const std::string& flag, const std::string& file);

/// \brief `--propagation-correlation L` and `--propagation-variance-scale K` as infer, evaluate
/// and benchmark read them (bounded as checkPropagationSettings bounds the checkpoint's values);
/// absent flags leave the model's own values.
struct PropagationFlags {
  double level_correlation = -1.0;  ///< < 0: absent
  double variance_scale = -1.0;     ///< <= 0: absent
  static PropagationFlags read(const CliArgs& a);
  /// The StereoModel setters for the flags given.
  void applyTo(StereoModel& model) const;
};

/// \brief The lab's inference switches of infer, evaluate and benchmark (InferenceOptions):
/// `--propagation-method channel_mean_field|full` (propagation mode's method; full: the
/// fidelity comparison's) and `--weight-cache-mib N` (MC's weight cache, 0 = off, at most
/// 1024; default 16). Absent flags leave the defaults, what the node runs.
struct InferenceFlags {
  InferenceOptions options;
  static InferenceFlags read(const CliArgs& a);
  /// The value flags it reads, for a tool's CliArgs.
  static std::set<std::string> names();
  /// StereoModel::setInferenceOptions(options).
  void applyTo(StereoModel& model) const;
};

/// \brief The output flags of infer, evaluate and benchmark: `--max-input-pixels N` (the node's
/// pixel budget, 0 = none), `--upsampling bilinear|joint_bilateral`, `--jbu-sigma-colour C`,
/// `--jbu-sigma-space S` (SamplerOptions) and `--softargmin-window K` (the model's, in head
/// levels; absent = the checkpoint's). Every value bounded.
struct OutputFlags {
  long long max_input_pixels = 0;
  UpsampleMethod upsampling = UpsampleMethod::kBilinear;
  JointBilateralOptions joint_bilateral;
  /// `--fusion none|sgbm`, `--fusion-measurement-variance R` (px^2), `--fusion-gate G`
  /// (sigmas), `--fusion-max-innovation P` (px).
  SgbmFusionOptions sgbm_fusion;
  int softargmin_window = -1;  ///< < 0: absent
  static OutputFlags read(const CliArgs& a);
  /// The value flags it reads, for a tool's CliArgs.
  static std::set<std::string> names();
  /// The sampler's budget and upsampling.
  void applyTo(SamplerOptions& so) const;
  /// The model's window (when given) and its output grid: the head's for kJointBilateral, which
  /// then upsamples from the network's own output resolution.
  void applyTo(StereoModel& model) const;
};

/// \brief `--samples N` (default `default_samples`, in [1, 10000]), `--seed S` (>= 0),
/// `--workers W` (default min(2, cores), in [1, 64]) and `--threads-per-worker` (default
/// cores / W, in [1, 64]), read in that order; the other fields keep their defaults. Every value
/// is bounded before any arithmetic on it.
SamplerOptions readSamplerFlags(const CliArgs& a, int default_samples = 8);

/// \brief The tail of a training tool's flag reading: `--threads N` (default the machine's cores,
/// in [1, 256]) applied to LibTorch on this thread (it sees one core otherwise), and the command
/// line as one string (for the run's metadata).
std::string applyThreadsAndCommand(const CliArgs& a, int argc, char** argv);

/// \brief Turns SIGINT and SIGTERM into a request to stop (a training loop writes its checkpoint
/// and returns); the flag it returns is set when one arrives.
const std::atomic<bool>* stopOnSignals();

/// \brief `a` and `b` together (a tool's flag set and a shared group's).
std::set<std::string> unite(std::set<std::string> a, const std::set<std::string>& b);

/// \brief A tool's main: `usage()` and status 0 when any argument is --help; else runs `body` and
/// returns its exit status. What escapes it becomes one line on stderr, "<tool>: <first line of
/// the message>", and a status: 2 for core::Error (bad flags, files, models: the user's to fix),
/// for cv::Exception ("OpenCV: ...", a file OpenCV could not handle) and for std::bad_alloc ("out
/// of memory (<oom_hint>)"); 1 for anything else ("unexpected error: ...").
int runToolMain(const std::string& tool, int argc, char** argv, void (*usage)(),
                const std::function<int()>& body,
                const std::string& oom_hint = "lower --scale or --workers");

}  // namespace bayes_stereo::core
