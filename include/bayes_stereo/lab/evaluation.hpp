#pragma once

#include <cstdint>
#include <filesystem>
#include <memory>
#include <opencv2/core.hpp>
#include <string>
#include <utility>
#include <vector>

#include "bayes_stereo/lab/cli_args.hpp"
#include "bayes_stereo/lab/dataset.hpp"
#include "bayes_stereo/lab/domain_shift.hpp"
#include "bayes_stereo/lab/grid_measure.hpp"
#include "bayes_stereo/lab/metrics.hpp"
#include "bayes_stereo/runtime/estimator.hpp"
#include "bayes_stereo/runtime/hints.hpp"
#include "bayes_stereo/runtime/stereo_model.hpp"

namespace bayes_stereo::core {

/// \brief Settings of one evaluation of models against SGBM on a dataset with ground truth (px
/// unless named otherwise). Plain data: `evaluate` fills it from its flags; validate() before use.
struct EvaluationOptions {
  std::string kind;                ///< dataset kind (openDataset())
  std::string root;                ///< dataset folder
  std::string out_dir;             ///< where the tables and plots go
  std::vector<std::string> specs;  ///< models: checkpoints or random:<variant>:<preset>, >= 1
  SamplerOptions so;               ///< of every model's estimator
  bool fidelity = false;           ///< also the propagation and MC rows of each stochastic model
  std::vector<int> fid_t = {8, 16, 64};        ///< T of the fidelity MC rows, increasing, each >= 2
  long long limit = 0;                         ///< pairs; 0 = all pairs
  long long panels = 4;                        ///< panel_*.png for this many first pairs
  int steps = 100;                             ///< sparsification steps, >= 1
  int panel_width = 900;                       ///< px, >= 1
  double budget = 8e9;                         ///< memory budget (bytes), > 0
  bool convergence = false;                    ///< also the std of repeated estimates against T
  std::vector<int> conv_t = {1, 2, 4, 8, 16};  ///< T of the convergence rows, each >= 1
  int conv_repeats = 3;                        ///< estimates per T, >= 2
  std::vector<DomainShift> shifts;             ///< without kNone: the clean pass always runs
  DomainShiftOptions shift_opt;
  HintSource hint_source = HintSource::kSgbm;
  bool bf16_3d = false;          ///< 3D convs in bfloat16 (requested by the caller)
  OutputFlags output;            ///< the node's pixel budget, upsampling, soft-argmin window
  PropagationFlags propagation;  ///< overrides of the checkpoints' propagation settings
  InferenceFlags inference;      ///< every model's InferenceOptions (default: the node's)
  /// Throws ConfigError naming the field and the value.
  void validate() const;
};

/// \brief One row of the fidelity table: a mode (propagation or MC with T samples) of one model.
/// Not thread-safe.
struct FidelityRow {
  std::string name;  ///< "propagation" or "MC T=<T>"
  std::unique_ptr<StereoEstimator> estimator;
  ErrorAccumulator acc;
  double ms_sum = 0.0;  ///< estimate time summed over the pairs (ms)
  /// Pooled sums for the Pearson correlation of epistemic sigma (px) with the reference row.
  double n = 0, sx = 0, sy = 0, sxx = 0, syy = 0, sxy = 0;
  /// Pearson correlation of the pooled sums; 0 when either side has no variance.
  double pearson() const;
};

/// \brief One model of an evaluation and everything pooled over the pairs for it. Not
/// thread-safe.
struct ModelRun {
  std::vector<FidelityRow> fidelity;  ///< with fidelity: propagation, then MC by increasing T
  std::string spec;                   ///< as given
  std::string label;                  ///< modelLabel(spec), made unique among the models
  std::shared_ptr<StereoModel> model;
  std::unique_ptr<StereoEstimator> estimator;
  ErrorAccumulator acc;                     ///< the clean pass
  std::vector<ErrorAccumulator> shift_acc;  ///< one per EvaluationOptions::shifts entry
  GridAccumulator grid_d, grid_a, grid_e;   ///< disparity, aleatoric and epistemic sigma
  double ms_sum = 0.0;                      ///< estimate time summed over the pairs (ms)
  double scale_sum = 0.0;                   ///< the pairs' network scales (budgetScale), summed
  int pairs = 0;
  int samples_run = 0;  ///< T of the last estimate
};

/// \brief Totals of the pass over the pairs (pixel counts at the input resolution, times in ms).
struct PassTotals {
  size_t n = 0;  ///< pairs evaluated
  ErrorAccumulator sgbm_dense, sgbm_valid;
  ErrorAccumulator padded_dense, padded_valid;  ///< SGBM with the hints' left padding (context)
  double sgbm_ms = 0.0;                         ///< SGBM, summed over the pairs
  GridAccumulator sgbm_grid;                    ///< SGBM's dense disparity
  int masked_pairs = 0;                         ///< pairs with an occlusion mask
  long long gt_pixels = 0, range_pixels = 0;    ///< valid GT pixels; those also in the range
  std::vector<std::string> panel_files;         ///< panel_*.png written, in order
  DatasetSample conv_sample;                    ///< the first pair, for the convergence rows
  cv::Mat conv_mask;                            ///< its evaluation mask
};

/// \brief One point of a convergence curve: the std over repeated estimates of one pair with T
/// samples each, mean over its evaluated pixels (the paper's Fig. 5).
struct ConvergencePoint {
  int samples = 0;                ///< T
  double std_disparity_px = 0.0;  ///< of the disparity
  double std_sigma_px = 0.0;      ///< of the combined sigma
};

/// \brief The convergence curve of one stochastic model.
struct ConvergenceCurve {
  std::string label;                     ///< ModelRun::label
  std::vector<ConvergencePoint> points;  ///< one per EvaluationOptions::conv_t entry, in order
};

/// \brief The input scale a dataset kind is evaluated at by default: 1.0 for middlebury2001 and
/// synthetic, 0.5 for the others.
double defaultInputScale(const std::string& kind);

/// \brief `s` with every character other than [A-Za-z0-9._-] replaced by '_' (file names).
std::string fileSafe(std::string s);

/// \brief A model's name in the tables and file names: the file-safe spec of a random model, the
/// file's stem of a checkpoint (its folder's name for "checkpoint.pt").
std::string modelLabel(const std::string& spec);

/// \brief Mask (CV_8UC1) of the pixels evaluated for a pair: GT, non-occluded where the set says,
/// GT in (0, max_disp) px.
cv::Mat evaluationMask(const DatasetSample& s, double max_disp);

/// \brief As evaluationMask(), counting the pair's occlusion mask, its GT pixels and those in
/// range into `p`.
cv::Mat countedMask(const DatasetSample& s, double max_disp, PassTotals& p);

/// \brief Loads every model of `o.specs` (with the hint source, the propagation, inference and
/// output overrides) with its estimator, its shift accumulators and, with `o.fidelity`, its
/// fidelity rows. Labels are made unique by appending "_<index>". Changes no process-wide setting:
/// a tool calls configureCpuRuntime() first. Throws ModelLoadError / ConfigError as
/// StereoModel::load.
std::vector<ModelRun> loadModels(const EvaluationOptions& o);

/// \brief The fidelity rows of a stochastic model: propagation, then MC with each T of `fid_t`
/// (seed so.seed + 1000 + T, so that the rows are independent of each other).
void addFidelityRows(ModelRun& r, const SamplerOptions& so, const std::vector<int>& fid_t);

/// \brief The smallest disparity range (px) of the models (2^30 when there is none).
int minRange(const std::vector<ModelRun>& runs);

/// \brief SGBM as the evaluation runs it beside models of range `min_range` px at `input_scale`:
/// the range rounded up to a multiple of 16. Throws ConfigError as SgbmOptions::validate().
SgbmOptions evaluationSgbm(int min_range, double input_scale);

/// \brief One model on one pair: its errors (within `mask`), grid ratios, time and scale and,
/// with `panel`, its panel_<label>_<pair>.png in `out` (appended to `panel_files`).
void evaluateModel(ModelRun& r, const DatasetSample& s, const cv::Mat& mask, bool panel,
                   int panel_width, const std::filesystem::path& out,
                   std::vector<std::string>& panel_files);

/// \brief The fidelity rows of one model on one pair: their errors, times and the pooled sums of
/// the Pearson correlation of their epistemic sigma with the last row's (MC with the largest T).
void evaluateFidelity(ModelRun& r, const DatasetSample& s, const cv::Mat& mask);

/// \brief Every model on pair `index` (`s`) under each shift of `o.shifts`, into shift_acc.
void evaluateShifts(std::vector<ModelRun>& runs, const DatasetSample& s, size_t index,
                    const EvaluationOptions& o, double max_disp);

/// \brief The pass over the pairs (the first `o.limit`, or all): SGBM (as is and left-padded)
/// and every model with its fidelity rows and shifts on each pair, panels into `out`. Checks each
/// pair against the models' memory budget first (InputError). Progress on stderr.
PassTotals evaluatePairs(const Dataset& dataset, const EvaluationOptions& o, double max_disp,
                         const SgbmOptions& sgbm_opt, std::vector<ModelRun>& runs,
                         const std::filesystem::path& out);

/// \brief Throws InputError when pairs were evaluated but none had a GT pixel in (0, max_disp).
void checkEvaluatedPixels(const EvaluationOptions& o, const PassTotals& p, double max_disp);

/// \brief Std (px) over `repeats` estimates of `s` with T = `t` samples each (seeds 1000003 (r +
/// 1) + t), mean over `mask`: of the disparity (first) and of the combined sigma (second).
std::pair<double, double> repeatStd(const std::shared_ptr<StereoModel>& model, SamplerOptions so,
                                    int t, int repeats, const DatasetSample& s,
                                    const cv::Mat& mask);

/// \brief The convergence curves of every stochastic model on the first pair of the pass (T of
/// `o.conv_t`, `o.conv_repeats` repeats each). Progress on stderr.
std::vector<ConvergenceCurve> evaluateConvergence(const std::vector<ModelRun>& runs,
                                                  const EvaluationOptions& o, const PassTotals& p);

}  // namespace bayes_stereo::core
