#include "bayes_stereo/lab/report.hpp"

#include <algorithm>
#include <fstream>
#include <iostream>
#include <nlohmann/json.hpp>
#include <sstream>

#include "bayes_stereo/lab/domain_shift.hpp"
#include "bayes_stereo/lab/plots.hpp"
#include "bayes_stereo/lab/report_rows.hpp"
#include "bayes_stereo/runtime/uncertainty.hpp"
#include "bayes_stereo/runtime/upsampling.hpp"

namespace bayes_stereo::core {

namespace fs = std::filesystem;

namespace {
std::string f2(double v, int digits = 2) { return fixedText(v, digits); }

double percentile(std::vector<float> v, double p) {
  if (v.empty()) return 0.0;
  const size_t k = std::min(v.size() - 1, static_cast<size_t>(p / 100.0 * v.size()));
  std::nth_element(v.begin(), v.begin() + k, v.end());
  return v[k];
}

/// The outputs under construction: table.md (with its later sections apart), table.csv and
/// summary.json.
struct Report {
  std::ostringstream md, csv, unc, cal, shift_md, grid;
  std::vector<std::string> notes;
  nlohmann::json j;
};

// summary.json before the per-model entries.
nlohmann::json summaryJson(const EvaluationOptions& c, const PassTotals& p, double max_disp,
                           const SgbmOptions& sgbm_opt, const std::string& mask_text,
                           const ErrorStats& sd, const ErrorStats& sv) {
  nlohmann::json j;
  j["dataset"] = c.kind;
  j["root"] = c.root;
  j["pairs"] = p.n;
  j["scale"] = c.so.input_scale;
  j["max_input_pixels"] = c.so.max_input_pixels;
  j["upsampling"] = upsampleMethodName(c.so.upsampling);
  j["sgbm_fusion"] = nlohmann::json::object();
  if (c.so.sgbm_fusion.enabled)
    j["sgbm_fusion"] = {{"measurement_variance_px2", c.so.sgbm_fusion.measurement_variance},
                        {"gate_sigmas", c.so.sgbm_fusion.gate},
                        {"max_innovation_px", c.so.sgbm_fusion.max_innovation}};
  j["sgbm_scale"] = c.so.input_scale;  // SGBM runs at --scale, never at the budget
  j["max_disparity_px"] = max_disp;
  j["samples"] = c.so.num_samples;
  j["uncertainty_mode"] = uncertaintyModeName(c.so.uncertainty_mode);
  j["bf16_3d"] = c.bf16_3d;
  j["seed"] = c.so.seed;
  j["sampling"] = samplingName(c.so.antithetic);
  j["mask"] = mask_text;
  j["predictive_distribution"] = "laplace (variance sigma^2, scale sigma / sqrt 2)";
  j["shifts"] = nlohmann::json::array();
  for (DomainShift sh : c.shifts) j["shifts"].push_back(shiftName(sh));
  j["shift_options"] = {{"noise_sigma", c.shift_opt.noise_sigma},
                        {"blur_sigma_px", c.shift_opt.blur_sigma}};
  j["gt_pixels"] = p.gt_pixels;
  j["evaluated_pixels"] = p.range_pixels;
  j["sgbm"] = {{"num_disparities", sgbm_opt.num_disparities},
               {"block_size", sgbm_opt.block_size},
               {"dense", statsJson(sd, p.sgbm_ms / p.n)},
               {"valid_only", statsJson(sv, p.sgbm_ms / p.n)}};
  return j;
}

// The mean network scale of the pairs (1 when none ran).
double meanScale(const std::vector<ModelRun>& runs) {
  for (const auto& r : runs)
    if (r.pairs > 0) return r.scale_sum / r.pairs;
  return 1.0;
}

// table.md up to the header of Table 1: the settings and one line per model.
void writePreface(Report& rep, const EvaluationOptions& c, const std::vector<ModelRun>& runs,
                  const PassTotals& p, double max_disp, const SgbmOptions& sgbm_opt,
                  const std::string& mask_text) {
  rep.md << "# evaluate: " << c.kind << " (" << p.n << " pairs)\n\n"
         << "- root: `" << c.root << "`\n";
  if (c.so.max_input_pixels > 0)
    rep.md << "- network input: the node's pixel budget of " << c.so.max_input_pixels
           << " px (per pair min(" << c.so.input_scale << ", sqrt(budget / pixels)), mean scale "
           << f2(meanScale(runs), 3) << "), outputs upsampled to each pair's size ("
           << upsampleMethodName(c.so.upsampling) << ") and scored there; SGBM at scale "
           << c.so.input_scale << "\n";
  rep.md << "- input scale " << c.so.input_scale << " (network and SGBM); evaluated: GT < "
         << f2(max_disp, 1) << " px, " << mask_text << "; " << p.range_pixels << " of "
         << p.gt_pixels << " GT pixels ("
         << f2(100.0 * p.range_pixels / std::max(1LL, p.gt_pixels), 1) << "%) are in range\n"
         << "- T = " << c.so.num_samples << " samples (" << samplingName(c.so.antithetic)
         << " draws), seed " << c.so.seed
         << "; errors pooled over all pixels of all pairs (not per-image means)\n"
         << "- SGBM: OpenCV StereoSGBM MODE_SGBM_3WAY, blockSize 5, numDisparities "
         << sgbm_opt.num_disparities << ", P1 = 600, P2 = 2400, run in this evaluation\n";
  if (c.so.sgbm_fusion.enabled)
    rep.md << "- the network's outputs fused with SGBM's left-right-checked disparity of the pair "
              "at its own size (gated Kalman update: measurement variance "
           << c.so.sgbm_fusion.measurement_variance << " px^2, gate " << c.so.sgbm_fusion.gate
           << " sigma, at most " << c.so.sgbm_fusion.max_innovation << " px)\n";
  for (const auto& r : runs) {
    const auto& m = r.model->meta();
    rep.md << "- model `" << r.label << "`: " << variantName(r.model->options().variant) << ", "
           << r.model->options().preset << " preset, range " << r.model->options().max_disparity
           << " px, " << m.steps << " training steps"
           << (m.random_weights ? " (**UNTRAINED random weights**)" : "") << ", T run "
           << r.samples_run << "\n";
  }
  rep.md << "\n## Disparity error (Table 1)\n\n"
         << "| method | >1 px % | >3 px % | >5 px % | MAE px | RMSE px | mean aleatoric sigma px | "
            "mean epistemic sigma px | density % | ms/pair |\n"
         << "|---|---|---|---|---|---|---|---|---|---|\n";
}

// The headers of the uncertainty, calibration and (with --shifts) domain-shift sections.
void writeSectionHeaders(Report& rep, const EvaluationOptions& c, double sgbm_density) {
  rep.unc << "\n## Uncertainty quality (sparsification of the >3 px error)\n\n"
          << "AUC: area under the >3 px rate (fraction) vs kept density, pixels removed by "
             "decreasing sigma; random order = the overall rate; optimum = eps + (1 - eps) ln(1 - "
             "eps). Ratio = AUC / optimum (1 is perfect). If calibrated: the combined ratio that "
             "sorting by the same sigma would reach if the errors followed the stated Laplace with "
             "that sigma (expected values, the expected >3 px rate in brackets): the ratio a "
             "perfectly calibrated sigma of this sharpness gives. Last columns: the >3 px rate of "
             "the "
          << f2(100.0 * sgbm_density, 1)
          << "% most certain pixels (SGBM's valid density) vs SGBM valid-only.\n\n"
          << "| model | AUC combined | AUC aleatoric | AUC epistemic | AUC random | AUC optimum | "
             "ratio combined | ratio aleatoric | ratio combined if calibrated | >3 px % at SGBM "
             "density | SGBM valid-only >3 px % |\n|---|---|---|---|---|---|---|---|---|---|---|\n";
  rep.cal << "\n## Calibration\n\n"
          << "Stated predictive distribution: a Laplace centred on the disparity with variance "
             "sigma^2 (scale b = sigma / sqrt 2; the aleatoric head models a Laplace residual), so "
             "the +-1 sigma interval should hold "
          << f2(100 * laplaceCoverage(1.0), 1) << "% of the errors and +-2 sigma "
          << f2(100 * laplaceCoverage(2.0), 1)
          << "%. NLL: mean -ln p(error) in nats per pixel (density per px; sigma floored at "
          << kNllSigmaFloor
          << " px). Coverage error: mean |observed - nominal| over central intervals of 5%, "
             "10%, ..., 95% (reliability_*.png). sigma_scale: the checkpoint's post-hoc factor "
             "(fitted by `calibrate` on the synthetic val split, never on this set); rows with "
             "scale 1 show the raw network when it is not 1.\n\n"
          << "| model | sigma | sigma_scale | +-1 sigma % (nominal "
          << f2(100 * laplaceCoverage(1.0), 1) << ") | +-2 sigma % (nominal "
          << f2(100 * laplaceCoverage(2.0), 1)
          << ") | NLL | coverage error % |\n|---|---|---|---|---|---|---|\n";
  if (!c.shifts.empty()) {
    rep.shift_md
        << "\n## Domain shift (the same pairs, changed inputs)\n\n"
        << "noise: Gaussian, std " << c.shift_opt.noise_sigma
        << " grey levels, independent per view; blur: Gaussian, std " << c.shift_opt.blur_sigma
        << " px; invert: 255 - v; flip: left and right swapped and mirrored (GT warped to "
           "the other view, its occlusion mask likewise); grey: both views in grey (luma), as "
           "a mono image_rect reaches the node. x clean: ratio to the clean images.\n\n"
        << "| model | shift | mean epistemic sigma px | x clean | mean aleatoric sigma "
           "px | x clean | >3 px % | MAE px | evaluated pixels |\n"
        << "|---|---|---|---|---|---|---|---|---|\n";
  }
}

// Sparsification AUCs of one model's sigmas (its row of the uncertainty table); returns the
// first uncertainty columns of its CSV row.
std::string writeSparsificationAuc(Report& rep, const ModelRun& r, const ErrorStats& st,
                                   const EvaluationOptions& c, const ErrorStats& sv,
                                   nlohmann::json& mj) {
  const double sgbm_density = sv.density();
  const auto& e = r.acc.absErrors();
  const double eps = st.bad3 / 100.0;
  const auto cc = sparsify(e, r.acc.sigmaCombined(), SparsifyMetric::kBad3, c.steps, c.so.seed);
  const auto ca = sparsify(e, r.acc.sigmaAleatoric(), SparsifyMetric::kBad3, c.steps, c.so.seed);
  const auto ce = sparsify(e, r.acc.sigmaEpistemic(), SparsifyMetric::kBad3, c.steps, c.so.seed);
  const double opt = optimalBadAuc(eps);
  const double at_sgbm =
      sgbm_density > 0 ? badRateAtDensity(e, r.acc.sigmaCombined(), sgbm_density, 3.0, c.so.seed)
                       : 0.0;
  auto ratio = [&](double auc) { return opt > 0 ? auc / opt : 0.0; };
  const ExpectedSparsification cal = calibratedSparsify(r.acc.sigmaCombined(), 3.0, c.steps);
  rep.unc << "| `" << r.label << "` | " << f2(cc.auc, 4) << " | " << f2(ca.auc, 4) << " | "
          << f2(ce.auc, 4) << " | " << f2(eps, 4) << " | " << f2(opt, 4) << " | "
          << f2(ratio(cc.auc)) << " | " << f2(ratio(ca.auc)) << " | "
          << (cal.eps > 0.0 ? f2(cal.ratio) + " (" + f2(100.0 * cal.eps, 1) + "%)"
                            : std::string("- (sigma 0)"))
          << " | " << f2(100.0 * at_sgbm) << " | " << f2(sv.bad3) << " |\n";
  mj["auc_combined"] = cc.auc;
  mj["auc_aleatoric"] = ca.auc;
  mj["auc_epistemic"] = ce.auc;
  mj["auc_random"] = eps;
  mj["auc_optimum"] = opt;
  mj["ratio_combined"] = ratio(cc.auc);
  mj["ratio_aleatoric"] = ratio(ca.auc);
  mj["ratio_combined_if_calibrated"] = cal.ratio;
  mj["bad3_expected_if_calibrated"] = cal.eps;
  mj["bad3_at_sgbm_density_percent"] = 100.0 * at_sgbm;
  return std::to_string(cc.auc) + "," + std::to_string(ca.auc) + "," + std::to_string(ce.auc) +
         "," + std::to_string(eps) + "," + std::to_string(opt) + "," +
         std::to_string(ratio(cc.auc)) + "," + std::to_string(ratio(ca.auc)) + "," +
         std::to_string(cal.ratio) + "," + std::to_string(100.0 * at_sgbm);
}

// Calibration rows and reliability_*.png of one model; appends its calibration CSV columns to
// `ucsv` and returns the plot's file name.
std::string writeCalibration(Report& rep, const ModelRun& r, const std::string& kind,
                             const fs::path& out, nlohmann::json& mj, std::string& ucsv) {
  const auto& e = r.acc.absErrors();
  // Calibration of the published sigmas (which include the checkpoint's sigma_scale) and,
  // when that is not 1, of the raw network's (published / sigma_scale).
  const double c = r.model->meta().sigma_scale;
  const std::pair<const char*, const std::vector<float>*> sigmas[] = {
      {"combined", &r.acc.sigmaCombined()},
      {"aleatoric", &r.acc.sigmaAleatoric()},
      {"epistemic", &r.acc.sigmaEpistemic()}};
  mj["sigma_scale"] = c;
  ucsv += "," + std::to_string(c);
  std::vector<PlotSeries> rel;
  int ri = 0;
  for (const auto& [name, v] : sigmas) {
    const CalibrationStats published = calibrationStats(e, *v);
    mj["calibration"][name] = calibrationJson(published);
    mj["calibration_raw"][name] = calibrationJson(calibrationStats(e, *v, 1.0 / c));
    if (c != 1.0)
      rep.cal << calibrationRow("`" + r.label + "`", name, 1.0, calibrationStats(e, *v, 1.0 / c));
    rep.cal << calibrationRow("`" + r.label + "`", name, c, published);
    ucsv += "," + std::to_string(published.coverage1) + "," + std::to_string(published.coverage2) +
            "," + std::to_string(published.nll);
    const ReliabilityCurve rc = reliabilityCurve(e, *v);
    rel.push_back({std::string(name) + " sigma", rc.nominal, rc.observed, plotColor(ri++), false});
    if (c != 1.0 && std::string(name) == "combined") {
      const ReliabilityCurve raw = reliabilityCurve(e, *v, 1.0 / c);
      rel.push_back({"combined, raw (scale 1)", raw.nominal, raw.observed, plotColor(4), true});
    }
  }
  rel.push_back({"ideal", {0.05, 0.95}, {0.05, 0.95}, plotColor(7), true});
  const std::string rp = "reliability_" + r.label + ".png";
  writePng(out / rp, linePlot(rel, PlotAxes{"Reliability: " + r.label + " on " + kind,
                                            "nominal coverage of the central interval",
                                            "observed fraction of errors inside",
                                            false,
                                            {560, 380}}));
  return rp;
}

// Notes on a model whose epistemic or aleatoric sigma is 0 (its AUCs are random-order).
void addModelNotes(Report& rep, const ModelRun& r) {
  if (!r.model->options().isBayesian())
    rep.notes.push_back("`" + r.label +
                        "` is deterministic: its epistemic sigma is 0, so its epistemic-only "
                        "order is random (ties are broken randomly) and that AUC equals the "
                        "random one up to sampling noise.");
  if (!r.model->options().hasAleatoric())
    rep.notes.push_back("`" + r.label +
                        "` predicts no aleatoric variance: its aleatoric and combined sigma are "
                        "0 and those AUCs are random-order too.");
}

// sparsification_*.png (Fig. 4) and hist_*.png (Fig. 3) of one model; returns their file names.
std::pair<std::string, std::string> writeErrorPlots(const ModelRun& r, const ErrorStats& st,
                                                    const EvaluationOptions& c,
                                                    const fs::path& out) {
  const auto& e = r.acc.absErrors();
  // Fig. 4: MAE vs density for each sigma and the oracle.
  std::vector<PlotSeries> series;
  const std::pair<const char*, const std::vector<float>*> sig[] = {
      {"combined sigma", &r.acc.sigmaCombined()},
      {"aleatoric sigma", &r.acc.sigmaAleatoric()},
      {"epistemic sigma", &r.acc.sigmaEpistemic()}};
  int ci = 0;
  for (const auto& [name, v] : sig) {
    const auto sc = sparsify(e, *v, SparsifyMetric::kMae, c.steps, c.so.seed);
    series.push_back({name, sc.density, sc.value, plotColor(ci++), false});
  }
  const auto oc = oracleSparsify(e, SparsifyMetric::kMae, c.steps);
  series.push_back({"oracle (by true error)", oc.density, oc.value, plotColor(3), true});
  series.push_back({"random order", {0.0, 1.0}, {st.mae, st.mae}, plotColor(7), true});
  const std::string sp = "sparsification_" + r.label + ".png";
  writePng(out / sp, linePlot(series, PlotAxes{"Sparsification: " + r.label + " on " + c.kind,
                                               "density (fraction of pixels kept)",
                                               "MAE of kept pixels (px)",
                                               false,
                                               {560, 380}}));
  // Fig. 3: error vs combined sigma.
  const double ms_hi = std::max(0.5, percentile(r.acc.sigmaCombined(), 99.5));
  const double me_hi = std::max(2.0, percentile(e, 99.0));
  const std::string hp = "hist_" + r.label + ".png";
  writePng(out / hp, errorSigmaHistogram(e, r.acc.sigmaCombined(), ms_hi, me_hi,
                                         "Error vs combined sigma: " + r.label, 60, {520, 440}));
  return {sp, hp};
}

// One model's rows of the domain-shift table (the clean pass first) and their JSON.
void writeShiftRows(Report& rep, const ModelRun& r, const ErrorStats& st,
                    const std::vector<DomainShift>& shifts, nlohmann::json& mj) {
  for (size_t k = 0; k < shifts.size(); ++k) {
    if (k == 0) {
      // The clean pass is the reference row.
      mj["shifts"]["none"] = {{"mean_sigma_epistemic_px", st.mean_sigma_epistemic},
                              {"mean_sigma_aleatoric_px", st.mean_sigma_aleatoric},
                              {"bad3_percent", st.bad3},
                              {"mae_px", st.mae},
                              {"pixels", st.pixels}};
      rep.shift_md << "| `" << r.label << "` | none | " << f2(st.mean_sigma_epistemic, 4)
                   << " | 1.00 | " << f2(st.mean_sigma_aleatoric, 3) << " | 1.00 | " << f2(st.bad3)
                   << " | " << f2(st.mae) << " | " << st.pixels << " |\n";
    }
    const ErrorStats t = r.shift_acc[k].stats();
    auto ratio = [](double a, double b) { return b > 0 ? a / b : 0.0; };
    const double re = ratio(t.mean_sigma_epistemic, st.mean_sigma_epistemic);
    const double ra = ratio(t.mean_sigma_aleatoric, st.mean_sigma_aleatoric);
    mj["shifts"][shiftName(shifts[k])] = {{"mean_sigma_epistemic_px", t.mean_sigma_epistemic},
                                          {"mean_sigma_aleatoric_px", t.mean_sigma_aleatoric},
                                          {"epistemic_ratio_to_clean", re},
                                          {"aleatoric_ratio_to_clean", ra},
                                          {"bad3_percent", t.bad3},
                                          {"mae_px", t.mae},
                                          {"pixels", t.pixels}};
    rep.shift_md << "| `" << r.label << "` | " << shiftName(shifts[k]) << " | "
                 << f2(t.mean_sigma_epistemic, 4) << " | " << f2(re) << " | "
                 << f2(t.mean_sigma_aleatoric, 3) << " | " << f2(ra) << " | " << f2(t.bad3) << " | "
                 << f2(t.mae) << " | " << t.pixels << " |\n";
  }
}

// Everything about one model: its Table 1 row, uncertainty quality, plots, shifts, CSV and JSON.
void writeModel(Report& rep, const ModelRun& r, const EvaluationOptions& c, const ErrorStats& sv,
                const fs::path& out) {
  const ErrorStats st = r.acc.stats();
  const double ms = r.pairs > 0 ? r.ms_sum / r.pairs : 0.0;
  rep.md << mdRow("`" + r.label + "`", st, ms, true);
  nlohmann::json mj = statsJson(st, ms);
  mj["spec"] = r.spec;
  mj["variant"] = variantName(r.model->options().variant);
  mj["training_steps"] = r.model->meta().steps;
  mj["hints"] = hintSourceName(r.model->hintSource());
  mj["random_weights"] = r.model->meta().random_weights;
  std::string ucsv = kNoUncertaintyCsv;
  if (st.pixels > 0) {
    ucsv = writeSparsificationAuc(rep, r, st, c, sv, mj);
    const std::string rp = writeCalibration(rep, r, c.kind, out, mj, ucsv);
    addModelNotes(rep, r);
    const auto [sp, hp] = writeErrorPlots(r, st, c, out);
    mj["plots"] = {sp, hp, rp};
  }
  writeShiftRows(rep, r, st, c.shifts, mj);
  mj["grid"] = {{"disparity", gridJson(r.grid_d)},
                {"sigma_aleatoric", gridJson(r.grid_a)},
                {"sigma_epistemic", gridJson(r.grid_e)}};
  mj["mean_network_scale"] = r.pairs > 0 ? r.scale_sum / r.pairs : 1.0;
  rep.grid << "| `" << r.label << "` | " << gridText(r.grid_d) << " | " << gridText(r.grid_a)
           << " | " << gridText(r.grid_e) << " |\n";
  rep.csv << csvRow(r.label, "dense", st, ms, ucsv,
                    gridCsv(r.grid_d) + "," + gridCsv(r.grid_a) + "," + gridCsv(r.grid_e));
  rep.j["models"][r.label] = mj;
}

// The --fidelity section: per model, propagation and each MC T against MC with the largest T.
void writeFidelity(Report& rep, const std::vector<ModelRun>& runs, const EvaluationOptions& c,
                   size_t n) {
  const std::vector<int>& fid_t = c.fid_t;
  rep.md << "\n## Fidelity: propagation vs Monte-Carlo (epistemic sigma)\n\n"
         << "Each MC row has its own seed. Pearson: pixel-wise correlation (pooled over the "
            "evaluated pixels of all pairs) of the row's epistemic sigma with the MC row of the "
            "largest T. AUC: sparsification of the >3 px rate (as above) by the epistemic and by "
            "the combined sigma; ratios to MC T="
         << fid_t.front() << ".\n\n"
         << "| model | mode | ms/pair | Pearson epistemic sigma vs MC T=" << fid_t.back()
         << " | AUC epistemic | AUC combined | AUC epistemic / MC T=" << fid_t.front()
         << " | AUC combined / MC T=" << fid_t.front() << " |\n|---|---|---|---|---|---|---|---|\n";
  for (const auto& r : runs) {
    if (r.fidelity.empty() || n == 0) continue;
    std::vector<double> ae, ac;
    for (const auto& f : r.fidelity) {
      const auto& e = f.acc.absErrors();
      ae.push_back(
          e.empty()
              ? 0.0
              : sparsify(e, f.acc.sigmaEpistemic(), SparsifyMetric::kBad3, c.steps, c.so.seed).auc);
      ac.push_back(
          e.empty()
              ? 0.0
              : sparsify(e, f.acc.sigmaCombined(), SparsifyMetric::kBad3, c.steps, c.so.seed).auc);
    }
    for (size_t k = 0; k < r.fidelity.size(); ++k) {
      const auto& f = r.fidelity[k];
      auto rel = [](double x, double ref) { return ref > 0 ? x / ref : 0.0; };
      rep.md << "| `" << r.label << "` | " << f.name << " | " << f2(f.ms_sum / n, 0) << " | "
             << f2(f.pearson(), 3) << " | " << f2(ae[k], 4) << " | " << f2(ac[k], 4) << " | "
             << f2(rel(ae[k], ae[1]), 3) << " | " << f2(rel(ac[k], ac[1]), 3) << " |\n";
      rep.j["models"][r.label]["fidelity"].push_back({{"mode", f.name},
                                                      {"ms_per_pair", f.ms_sum / n},
                                                      {"pearson_epistemic_sigma", f.pearson()},
                                                      {"auc_epistemic", ae[k]},
                                                      {"auc_combined", ac[k]}});
    }
  }
}

// Fig. 5: std of repeated estimates of the first pair against T, per stochastic model.
void writeConvergence(Report& rep, const std::vector<ConvergenceCurve>& curves,
                      const EvaluationOptions& c, const PassTotals& p, const fs::path& out) {
  rep.md << "\n## Convergence (std of " << c.conv_repeats << " repeated estimates of `"
         << p.conv_sample.name << "` against T, mean over evaluated pixels)\n\n"
         << "| model | T | std of disparity px | std of combined sigma px |\n|---|---|---|---|\n";
  for (const auto& curve : curves) {
    PlotSeries sd_series{"std of disparity", {}, {}, plotColor(0), false};
    PlotSeries ss_series{"std of combined sigma", {}, {}, plotColor(1), false};
    for (const ConvergencePoint& pt : curve.points) {
      sd_series.x.push_back(pt.samples), sd_series.y.push_back(pt.std_disparity_px);
      ss_series.x.push_back(pt.samples), ss_series.y.push_back(pt.std_sigma_px);
      rep.md << "| `" << curve.label << "` | " << pt.samples << " | " << f2(pt.std_disparity_px, 4)
             << " | " << f2(pt.std_sigma_px, 4) << " |\n";
      rep.j["models"][curve.label]["convergence"].push_back(
          {{"samples", pt.samples},
           {"std_disparity_px", pt.std_disparity_px},
           {"std_sigma_px", pt.std_sigma_px}});
    }
    const std::string cp = "convergence_" + curve.label + ".png";
    writePng(out / cp,
             linePlot({sd_series, ss_series},
                      PlotAxes{"Convergence: " + curve.label + " on " + p.conv_sample.name,
                               "T (Monte-Carlo samples, log scale)",
                               "std over repeats (px)",
                               true,
                               {560, 380}}));
  }
}

// The SGBM rows of Table 1 and table.csv (as OpenCV runs it, then left-padded like the hints).
void writeSgbmRows(Report& rep, const PassTotals& p) {
  const ErrorStats sd = p.sgbm_dense.stats(), sv = p.sgbm_valid.stats();
  const double ms = p.sgbm_ms / p.n;
  rep.md << mdRow("SGBM (dense, invalid filled from the left)", sd, ms, false)
         << mdRow("SGBM (valid only, density " + f2(100.0 * sv.density(), 1) + "%)", sv, ms, false);
  rep.csv << csvRow("SGBM", "dense_filled", sd, ms, kNoUncertaintyCsv, gridCsv(p.sgbm_grid) + ",,")
          << csvRow("SGBM", "valid_only", sv, ms, kNoUncertaintyCsv, ",,");
  rep.j["sgbm"]["grid_disparity"] = gridJson(p.sgbm_grid);
  const ErrorStats pd = p.padded_dense.stats(), pv = p.padded_valid.stats();
  rep.md << mdRow("(context) SGBM left-padded like the hints (dense, filled from the left)", pd, ms,
                  false)
         << mdRow("(context) SGBM left-padded (valid only, density " + f2(100.0 * pv.density(), 1) +
                      "%)",
                  pv, ms, false);
  rep.csv << csvRow("SGBM_padded", "dense_filled", pd, ms, kNoUncertaintyCsv, ",,")
          << csvRow("SGBM_padded", "valid_only", pv, ms, kNoUncertaintyCsv, ",,");
  rep.j["sgbm_padded"] = {{"dense", statsJson(pd, ms)}, {"valid_only", statsJson(pv, ms)}};
}

// The density note, the uncertainty, calibration and shift sections, the grid table and the
// notes on the models.
void writeMiddleSections(Report& rep, const PassTotals& p) {
  rep.md << "\nDensity: share of the evaluated pixels with a disparity (the network is dense). "
            "SGBM is OpenCV's as stereo_image_proc runs it: no disparity in the leftmost "
            "numDisparities columns. The guided models' hints pad both views on the left by that "
            "many replicated columns first; the left-padded SGBM rows show what that padding gives "
            "SGBM itself (its ms/pair is not timed separately).\n"
         << rep.unc.str() << rep.cal.str() << rep.shift_md.str();
  rep.md << "\n## Grid (a regular dot pattern of the network's strided stages)\n\n"
         << "Per output map (at the pair's size): the power of the map minus its Gaussian blur "
            "(sigma 4 px) at the periods of 2, 4 and 8 network px (px of the map / the pair's "
            "network scale) along x and y, over the median power of the neighbouring "
            "frequencies, the largest of the six, mean over pairs (~1: no grid; SGBM's at the "
            "pair's own scale).\n\n"
         << "| method | disparity | aleatoric sigma | epistemic sigma |\n|---|---|---|---|\n"
         << rep.grid.str() << "| SGBM (dense) | " << gridText(p.sgbm_grid) << " | - | - |\n";
  for (const auto& note : rep.notes) rep.md << "\n" << note << "\n";
}
}  // namespace

EvaluationReport makeReport(const EvaluationOptions& c, const EvaluationResults& r,
                            const fs::path& out) {
  const PassTotals& p = r.totals;
  const ErrorStats sd = p.sgbm_dense.stats(), sv = p.sgbm_valid.stats();
  const std::string mask_text = maskText(p.masked_pairs, p.n);
  Report rep;
  rep.j = summaryJson(c, p, r.max_disparity, r.sgbm, mask_text, sd, sv);
  rep.csv << kCsvHeader;
  writePreface(rep, c, r.runs, p, r.max_disparity, r.sgbm, mask_text);
  writeSectionHeaders(rep, c, sv.density());
  for (const auto& run : r.runs) writeModel(rep, run, c, sv, out);
  writeSgbmRows(rep, p);
  writeMiddleSections(rep, p);
  if (c.fidelity) writeFidelity(rep, r.runs, c, p.n);
  // Fig. 5: std of repeated estimates against T.
  if (c.convergence && p.n > 0) writeConvergence(rep, r.convergence, c, p, out);
  rep.md << "\n## Plots\n\n";
  for (const auto& run : r.runs)
    if (rep.j["models"][run.label].contains("plots"))
      for (const auto& pf : rep.j["models"][run.label]["plots"])
        rep.md << "![](" << pf.get<std::string>() << ")\n";
  for (const auto& pf : p.panel_files) rep.md << "![](" << pf << ")\n";
  return {rep.md.str(), rep.csv.str(), rep.j.dump(2) + "\n"};
}

void writeReport(const EvaluationReport& report, const fs::path& out) {
  std::ofstream((out / "table.md").string()) << report.table_md;
  std::ofstream((out / "table.csv").string()) << report.table_csv;
  std::ofstream((out / "summary.json").string()) << report.summary_json;
}

std::string summaryLine(const EvaluationOptions& c, const EvaluationResults& r) {
  const ErrorStats sd = r.totals.sgbm_dense.stats(), sv = r.totals.sgbm_valid.stats();
  std::ostringstream o;
  o << "evaluate: " << c.kind << ", " << r.totals.n << " pairs, SGBM dense >3 px " << f2(sd.bad3)
    << "%, valid-only " << f2(sv.bad3) << "% at " << f2(100 * sv.density(), 1) << "% density";
  for (const auto& run : r.runs)
    o << "; " << run.label << " >3 px " << f2(run.acc.stats().bad3) << "%";
  o << " -> " << c.out_dir;
  return o.str();
}

}  // namespace bayes_stereo::core
