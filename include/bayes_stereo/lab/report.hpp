#pragma once

#include <filesystem>
#include <string>
#include <vector>

#include "bayes_stereo/lab/evaluation.hpp"
#include "bayes_stereo/lab/metrics.hpp"

namespace bayes_stereo::core {

/// \brief Everything an evaluation gathered, as the report reads it.
struct EvaluationResults {
  double max_disparity = 0.0;                 ///< px: GT below it was evaluated
  SgbmOptions sgbm;                           ///< the baseline as it ran
  std::vector<ModelRun> runs;                 ///< the models after the pass
  PassTotals totals;                          ///< of the pass over the pairs
  std::vector<ConvergenceCurve> convergence;  ///< with EvaluationOptions::convergence
};

/// \brief The text files of an evaluation's report.
struct EvaluationReport {
  std::string table_md;      ///< table.md: settings, error, uncertainty, calibration, ... tables
  std::string table_csv;     ///< table.csv: kCsvHeader and one row per model and SGBM row
  std::string summary_json;  ///< summary.json: the same figures as JSON (2-space indent)
};

/// \brief The report of `r` as evaluated with `o`; writes its plots (sparsification_*.png,
/// hist_*.png, reliability_*.png and, with convergence curves, convergence_*.png) into `out`,
/// which must exist. Throws InputError when a plot cannot be written.
EvaluationReport makeReport(const EvaluationOptions& o, const EvaluationResults& r,
                            const std::filesystem::path& out);

/// \brief Writes table.md, table.csv and summary.json of `report` into `out`.
void writeReport(const EvaluationReport& report, const std::filesystem::path& out);

/// \brief The one-line summary `evaluate` prints: the dataset, the pairs, SGBM's and each
/// model's >3 px rate and the output folder (no newline).
std::string summaryLine(const EvaluationOptions& o, const EvaluationResults& r);

}  // namespace bayes_stereo::core
