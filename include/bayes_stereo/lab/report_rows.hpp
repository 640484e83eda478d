#pragma once

#include <nlohmann/json.hpp>
#include <string>

#include "bayes_stereo/lab/grid_measure.hpp"
#include "bayes_stereo/lab/metrics.hpp"

namespace bayes_stereo::core {

/// \brief `v` with `digits` decimals ("%.*f"), the numbers of table.md.
std::string fixedText(double v, int digits = 2);

/// \brief `s` and `ms` (per pair) as the JSON object of one row of summary.json: pixels,
/// density, bad1/3/5_percent, mae_px, rmse_px, mean_sigma_aleatoric/epistemic_px, ms_per_pair.
nlohmann::json statsJson(const ErrorStats& s, double ms);

/// \brief One row of table.md's disparity error table (Table 1): `name`, >1/>3/>5 px %, MAE,
/// RMSE (2 decimals), the mean sigmas (or "-" without `sigmas`), density % (1 decimal) and
/// ms/pair (0 decimals), newline-terminated.
std::string mdRow(const std::string& name, const ErrorStats& s, double ms, bool sigmas);

/// \brief The CSV header of table.csv (33 fields, newline-terminated).
extern const char kCsvHeader[];
/// \brief The 19 empty uncertainty fields of a row without sigmas (SGBM, or a model with no
/// evaluated pixel), without the grid fields.
extern const char kNoUncertaintyCsv[];

/// \brief One row of table.csv: `name`, `kind`, the 7 error fields of `s` (bad1/3/5, MAE, RMSE,
/// mean sigmas), its density, `ms`, then `uncertainty` (19 fields) and `grid` (3 fields) as
/// given, newline-terminated.
std::string csvRow(const std::string& name, const std::string& kind, const ErrorStats& s, double ms,
                   const std::string& uncertainty, const std::string& grid);

/// \brief One row of table.md's calibration table: model, sigma, `scale` (3 decimals), the +-1
/// and +-2 sigma coverage % (1 decimal), the NLL (3 decimals) and the coverage error % (1).
std::string calibrationRow(const std::string& model, const std::string& sigma, double scale,
                           const CalibrationStats& c);

/// \brief Which GT pixels were evaluated, in words, when `masked_pairs` of `n` pairs had an
/// occlusion mask.
std::string maskText(int masked_pairs, size_t n);

/// \brief A grid ratio for table.md: the worst of the mean ratios (2 decimals), "-" when
/// nothing was measured.
std::string gridText(const GridAccumulator& g);
/// \brief As gridText() for table.csv (std::to_string), "" when nothing was measured.
std::string gridCsv(const GridAccumulator& g);
/// \brief The mean ratios, their worst and the number of maps as JSON; null when nothing was
/// measured.
nlohmann::json gridJson(const GridAccumulator& g);

}  // namespace bayes_stereo::core
