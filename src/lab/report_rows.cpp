#include "bayes_stereo/lab/report_rows.hpp"

#include <cstdio>
#include <sstream>

namespace bayes_stereo::core {

std::string fixedText(double v, int digits) {
  char buf[32];
  std::snprintf(buf, sizeof(buf), "%.*f", digits, v);
  return buf;
}

nlohmann::json statsJson(const ErrorStats& s, double ms) {
  return {{"pixels", s.pixels},
          {"density", s.density()},
          {"bad1_percent", s.bad1},
          {"bad3_percent", s.bad3},
          {"bad5_percent", s.bad5},
          {"mae_px", s.mae},
          {"rmse_px", s.rmse},
          {"mean_sigma_aleatoric_px", s.mean_sigma_aleatoric},
          {"mean_sigma_epistemic_px", s.mean_sigma_epistemic},
          {"ms_per_pair", ms}};
}

std::string mdRow(const std::string& name, const ErrorStats& s, double ms, bool sigmas) {
  const auto f2 = [](double v, int digits = 2) { return fixedText(v, digits); };
  std::ostringstream o;
  o << "| " << name << " | " << f2(s.bad1) << " | " << f2(s.bad3) << " | " << f2(s.bad5) << " | "
    << f2(s.mae) << " | " << f2(s.rmse) << " | "
    << (sigmas ? f2(s.mean_sigma_aleatoric) : std::string("-")) << " | "
    << (sigmas ? f2(s.mean_sigma_epistemic) : std::string("-")) << " | "
    << f2(100.0 * s.density(), 1) << " | " << f2(ms, 0) << " |\n";
  return o.str();
}

const char kCsvHeader[] =
    "method,row,bad1_percent,bad3_percent,bad5_percent,mae_px,rmse_px,"
    "mean_sigma_aleatoric_px,mean_sigma_epistemic_px,density,ms_per_pair,"
    "auc_combined,auc_aleatoric,auc_epistemic,auc_random,auc_optimum,ratio_combined,"
    "ratio_aleatoric,ratio_combined_if_calibrated,bad3_at_sgbm_density_percent,sigma_scale,"
    "coverage1_combined,"
    "coverage2_combined,nll_combined,coverage1_aleatoric,coverage2_aleatoric,"
    "nll_aleatoric,coverage1_epistemic,coverage2_epistemic,nll_epistemic,"
    "grid_disparity,grid_sigma_aleatoric,grid_sigma_epistemic\n";
const char kNoUncertaintyCsv[] = ",,,,,,,,,,,,,,,,,,";

std::string csvRow(const std::string& name, const std::string& kind, const ErrorStats& s, double ms,
                   const std::string& uncertainty, const std::string& grid) {
  std::ostringstream o;
  o << name << "," << kind << "," << s.bad1 << "," << s.bad3 << "," << s.bad5 << "," << s.mae << ","
    << s.rmse << "," << s.mean_sigma_aleatoric << "," << s.mean_sigma_epistemic << ","
    << s.density() << "," << ms << "," << uncertainty << "," << grid << "\n";
  return o.str();
}

std::string calibrationRow(const std::string& model, const std::string& sigma, double scale,
                           const CalibrationStats& c) {
  const auto f2 = [](double v, int digits) { return fixedText(v, digits); };
  std::ostringstream o;
  o << "| " << model << " | " << sigma << " | " << f2(scale, 3) << " | " << f2(100 * c.coverage1, 1)
    << " | " << f2(100 * c.coverage2, 1) << " | " << f2(c.nll, 3) << " | "
    << f2(100 * c.mean_abs_coverage_error, 1) << " |\n";
  return o.str();
}

std::string maskText(int masked_pairs, size_t n) {
  if (masked_pairs == static_cast<int>(n))
    return "non-occluded GT pixels (every pair has an occlusion mask)";
  if (masked_pairs == 0) return "all GT pixels (the set has no occlusion mask)";
  return "non-occluded GT pixels for the " + std::to_string(masked_pairs) + " of " +
         std::to_string(n) + " pairs with an occlusion mask, all GT pixels elsewhere";
}

std::string gridText(const GridAccumulator& g) {
  return g.count() > 0 ? fixedText(g.mean().worst()) : "-";
}

std::string gridCsv(const GridAccumulator& g) {
  return g.count() > 0 ? std::to_string(g.mean().worst()) : "";
}

nlohmann::json gridJson(const GridAccumulator& g) {
  if (g.count() == 0) return nullptr;
  const GridRatios m = g.mean();
  return {{"worst", m.worst()}, {"x2", m.x2}, {"x4", m.x4}, {"x8", m.x8},
          {"y2", m.y2},         {"y4", m.y4}, {"y8", m.y8}, {"maps", g.count()}};
}

}  // namespace bayes_stereo::core
