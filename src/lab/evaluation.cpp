#include "bayes_stereo/lab/evaluation.hpp"

#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstdio>
#include <iostream>

#include "bayes_stereo/lab/plots.hpp"
#include "bayes_stereo/runtime/error.hpp"
#include "bayes_stereo/runtime/memory_budget.hpp"
#include "bayes_stereo/runtime/upsampling.hpp"

namespace bayes_stereo::core {

namespace fs = std::filesystem;

namespace {
cv::Mat sqrtOf(const cv::Mat& v) {
  cv::Mat s;
  cv::sqrt(cv::max(v, 0.0), s);
  return s;
}

// The grid ratios of `map` into `acc` where it is large enough to measure.
void addGrid(GridAccumulator& acc, const cv::Mat& map, double scale = 1.0) {
  if (map.rows >= 32 && map.cols >= 32) acc.add(gridRatios(map, scale));
}

std::string fixed1(double v) {
  char buf[32];
  std::snprintf(buf, sizeof(buf), "%.1f", v);
  return buf;
}

void requireAtLeast(const char* field, double value, double lo) {
  if (!(value >= lo))
    throw ConfigError(std::string("EvaluationOptions.") + field + " = " + std::to_string(value) +
                      ": must be >= " + std::to_string(lo));
}
}  // namespace

void EvaluationOptions::validate() const {
  if (specs.empty()) throw ConfigError("EvaluationOptions.specs: no model (one or more)");
  so.validate();
  shift_opt.validate();
  inference.options.validate();
  requireAtLeast("limit", static_cast<double>(limit), 0);
  requireAtLeast("panels", static_cast<double>(panels), 0);
  requireAtLeast("steps", steps, 1);
  requireAtLeast("panel_width", panel_width, 1);
  requireAtLeast("conv_repeats", conv_repeats, 2);
  if (!(budget > 0.0 && std::isfinite(budget)))
    throw ConfigError("EvaluationOptions.budget = " + std::to_string(budget) +
                      ": must be a finite number of bytes > 0");
  if (fid_t.empty()) throw ConfigError("EvaluationOptions.fid_t: empty");
  for (size_t k = 0; k < fid_t.size(); ++k) {
    requireAtLeast("fid_t", fid_t[k], 2);
    if (k > 0 && fid_t[k] < fid_t[k - 1])
      throw ConfigError("EvaluationOptions.fid_t: not increasing at " + std::to_string(fid_t[k]));
  }
  if (conv_t.empty()) throw ConfigError("EvaluationOptions.conv_t: empty");
  for (int t : conv_t) requireAtLeast("conv_t", t, 1);
  for (DomainShift s : shifts)
    if (s == DomainShift::kNone)
      throw ConfigError("EvaluationOptions.shifts: none (the clean pass always runs)");
}

double FidelityRow::pearson() const {
  const double cov = sxy - sx * sy / n, vx = sxx - sx * sx / n, vy = syy - sy * sy / n;
  return vx > 0 && vy > 0 ? cov / std::sqrt(vx * vy) : 0.0;
}

double defaultInputScale(const std::string& kind) {
  return kind == "middlebury2001" || kind == "synthetic" ? 1.0 : 0.5;
}

std::string fileSafe(std::string s) {
  for (char& c : s)
    if (!std::isalnum(static_cast<unsigned char>(c)) && c != '-' && c != '_' && c != '.') c = '_';
  return s;
}

std::string modelLabel(const std::string& spec) {
  if (spec.rfind("random:", 0) == 0) return fileSafe(spec);
  const fs::path p(spec);
  std::string stem = p.stem().string();
  if (stem == "checkpoint" && p.has_parent_path()) stem = p.parent_path().filename().string();
  return fileSafe(stem);
}

cv::Mat evaluationMask(const DatasetSample& s, double max_disp) {
  cv::Mat mask = s.valid.clone();
  if (!s.nonoccluded.empty()) mask &= s.nonoccluded;
  mask &= (s.disparity > 0.0f) & (s.disparity < static_cast<float>(max_disp));
  return mask;
}

cv::Mat countedMask(const DatasetSample& s, double max_disp, PassTotals& p) {
  cv::Mat mask = s.valid.clone();
  if (!s.nonoccluded.empty()) {
    mask &= s.nonoccluded;
    ++p.masked_pairs;
  }
  p.gt_pixels += cv::countNonZero(mask);
  mask &= (s.disparity > 0.0f) & (s.disparity < static_cast<float>(max_disp));
  p.range_pixels += cv::countNonZero(mask);
  return mask;
}

void addFidelityRows(ModelRun& r, const SamplerOptions& so, const std::vector<int>& fid_t) {
  auto add_row = [&](const std::string& name, const SamplerOptions& fo) {
    FidelityRow row;
    row.name = name;
    row.estimator = std::make_unique<StereoEstimator>(r.model, fo);
    r.fidelity.push_back(std::move(row));
  };
  SamplerOptions fo = so;
  fo.uncertainty_mode = UncertaintyMode::kPropagation;
  add_row("propagation", fo);
  fo.uncertainty_mode = UncertaintyMode::kMonteCarlo;
  for (int t : fid_t) {
    fo.num_samples = t;
    fo.seed = so.seed + 1000 + static_cast<std::uint64_t>(t);  // independent of each other
    add_row("MC T=" + std::to_string(t), fo);
  }
}

std::vector<ModelRun> loadModels(const EvaluationOptions& o) {
  std::vector<ModelRun> runs;
  for (const auto& spec : o.specs) {
    ModelRun r;
    r.spec = spec;
    r.model = StereoModel::load(spec);
    r.model->setHintSource(o.hint_source);
    o.propagation.applyTo(*r.model);
    o.inference.applyTo(*r.model);
    o.output.applyTo(*r.model);
    r.label = modelLabel(spec);
    for (const auto& other : runs)
      if (other.label == r.label) r.label += "_" + std::to_string(runs.size());
    r.estimator = std::make_unique<StereoEstimator>(r.model, o.so);
    r.shift_acc.resize(o.shifts.size());
    if (o.fidelity && r.model->stochastic()) addFidelityRows(r, o.so, o.fid_t);
    runs.push_back(std::move(r));
  }
  return runs;
}

int minRange(const std::vector<ModelRun>& runs) {
  int min_range = 1 << 30;
  for (const auto& r : runs) min_range = std::min(min_range, r.model->options().max_disparity);
  return min_range;
}

SgbmOptions evaluationSgbm(int min_range, double input_scale) {
  SgbmOptions sgbm_opt;
  sgbm_opt.num_disparities = (min_range + 15) / 16 * 16;
  sgbm_opt.scale = input_scale;
  sgbm_opt.validate();
  return sgbm_opt;
}

void evaluateModel(ModelRun& r, const DatasetSample& s, const cv::Mat& mask, bool panel,
                   int panel_width, const fs::path& out, std::vector<std::string>& panel_files) {
  const StereoEstimate e = r.estimator->estimate(s.left, s.right);
  r.acc.add(e.disparity, s.disparity, mask, cv::Mat(), e.aleatoric_variance, e.epistemic_variance);
  addGrid(r.grid_d, e.disparity, e.scale);
  addGrid(r.grid_a, sqrtOf(e.aleatoric_variance), e.scale);
  if (r.model->stochastic()) addGrid(r.grid_e, sqrtOf(e.epistemic_variance), e.scale);
  r.ms_sum += e.total_ms;
  r.scale_sum += e.scale;
  r.samples_run = e.samples;
  ++r.pairs;
  if (panel) {
    cv::Mat err;
    cv::absdiff(e.disparity, s.disparity, err);
    const std::string file = "panel_" + r.label + "_" + fileSafe(s.name) + ".png";
    writePng(out / file,
             qualitativePanel(s.left, err, mask, sqrtOf(e.aleatoric_variance), sqrtOf(e.variance),
                              r.label + " on " + s.name, panel_width));
    panel_files.push_back(file);
  }
}

void evaluateFidelity(ModelRun& r, const DatasetSample& s, const cv::Mat& mask) {
  if (r.fidelity.empty()) return;
  std::vector<cv::Mat> sigma;
  for (auto& f : r.fidelity) {
    const StereoEstimate e = f.estimator->estimate(s.left, s.right);
    f.acc.add(e.disparity, s.disparity, mask, cv::Mat(), e.aleatoric_variance,
              e.epistemic_variance);
    f.ms_sum += e.total_ms;
    sigma.push_back(sqrtOf(e.epistemic_variance));
  }
  const cv::Mat& ref = sigma.back();  // MC with the largest T
  for (size_t k = 0; k < r.fidelity.size(); ++k) {
    auto& f = r.fidelity[k];
    for (int y = 0; y < mask.rows; ++y) {
      const auto* m = mask.ptr<std::uint8_t>(y);
      const auto* px = sigma[k].ptr<float>(y);
      const auto* py = ref.ptr<float>(y);
      for (int x = 0; x < mask.cols; ++x) {
        if (!m[x]) continue;
        const double a = px[x], b = py[x];
        f.n += 1, f.sx += a, f.sy += b, f.sxx += a * a, f.syy += b * b, f.sxy += a * b;
      }
    }
  }
}

void evaluateShifts(std::vector<ModelRun>& runs, const DatasetSample& s, size_t index,
                    const EvaluationOptions& o, double max_disp) {
  for (size_t k = 0; k < o.shifts.size(); ++k) {
    const DatasetSample t = applyShift(s, o.shifts[k], o.shift_opt, index);
    const cv::Mat tmask = evaluationMask(t, max_disp);
    for (auto& r : runs) {
      const StereoEstimate e = r.estimator->estimate(t.left, t.right);
      r.shift_acc[k].add(e.disparity, t.disparity, tmask, cv::Mat(), e.aleatoric_variance,
                         e.epistemic_variance);
    }
  }
}

PassTotals evaluatePairs(const Dataset& dataset, const EvaluationOptions& o, double max_disp,
                         const SgbmOptions& sgbm_opt, std::vector<ModelRun>& runs,
                         const fs::path& out) {
  PassTotals p;
  p.n = o.limit > 0 ? std::min<size_t>(dataset.size(), o.limit) : dataset.size();
  for (size_t i = 0; i < p.n; ++i) {
    DatasetSample s = dataset.load(i);
    const double scale =
        budgetScale(s.left.cols, s.left.rows, o.so.input_scale, o.so.max_input_pixels);
    for (const auto& r : runs)
      checkInputSize(r.model->options(), s.left.size(), scale, o.so.num_workers, o.budget,
                     "pair '" + s.name + "'");
    const cv::Mat mask = countedMask(s, max_disp, p);
    const SgbmResult sg = runSgbm(s.left, s.right, sgbm_opt);
    p.sgbm_ms += sg.ms;
    const cv::Mat sgbm_filled = fillFromLeft(sg.disparity, sg.valid);
    p.sgbm_dense.add(sgbm_filled, s.disparity, mask);
    addGrid(p.sgbm_grid, sgbm_filled);
    p.sgbm_valid.add(sg.disparity, s.disparity, mask, sg.valid);
    SgbmOptions padded_opt = sgbm_opt;
    padded_opt.pad_left = true;
    const SgbmResult pg = runSgbm(s.left, s.right, padded_opt);
    p.padded_dense.add(fillFromLeft(pg.disparity, pg.valid), s.disparity, mask);
    p.padded_valid.add(pg.disparity, s.disparity, mask, pg.valid);
    for (auto& r : runs)
      evaluateModel(r, s, mask, static_cast<long long>(i) < o.panels, o.panel_width, out,
                    p.panel_files);
    for (auto& r : runs) evaluateFidelity(r, s, mask);
    evaluateShifts(runs, s, i, o, max_disp);
    if (i == 0) p.conv_sample = s, p.conv_mask = mask;
    std::cerr << "evaluate: " << (i + 1) << "/" << p.n << " " << s.name << "\n";
  }
  return p;
}

void checkEvaluatedPixels(const EvaluationOptions& o, const PassTotals& p, double max_disp) {
  if (p.n > 0 && p.range_pixels == 0)
    throw InputError(o.kind + " '" + o.root + "': no ground-truth pixel to evaluate in " +
                     std::to_string(p.n) + " pair(s) (" + std::to_string(p.gt_pixels) +
                     " valid GT pixels, none finite and in (0, " + fixed1(max_disp) +
                     ") px): check the GT files and --max-disparity");
}

std::pair<double, double> repeatStd(const std::shared_ptr<StereoModel>& model, SamplerOptions so,
                                    int t, int repeats, const DatasetSample& s,
                                    const cv::Mat& mask) {
  so.num_samples = t;
  cv::Mat sum_d, sq_d, sum_s, sq_s;
  for (int r = 0; r < repeats; ++r) {
    so.seed = 1000003ULL * (r + 1) + static_cast<std::uint64_t>(t);
    StereoEstimator est(model, so);
    const StereoEstimate e = est.estimate(s.left, s.right);
    cv::Mat d, sg;
    e.disparity.convertTo(d, CV_64F);
    sqrtOf(e.variance).convertTo(sg, CV_64F);
    if (r == 0) {
      sum_d = d.clone(), sq_d = d.mul(d), sum_s = sg.clone(), sq_s = sg.mul(sg);
    } else {
      sum_d += d, sq_d += d.mul(d), sum_s += sg, sq_s += sg.mul(sg);
    }
  }
  auto meanStd = [&](const cv::Mat& sum, const cv::Mat& sq) {
    cv::Mat var = sq / repeats - (sum / repeats).mul(sum / repeats);
    var = cv::max(var * (repeats / std::max(1.0, repeats - 1.0)), 0.0);  // unbiased
    cv::Mat sd;
    cv::sqrt(var, sd);
    return cv::mean(sd, mask)[0];
  };
  return {meanStd(sum_d, sq_d), meanStd(sum_s, sq_s)};
}

std::vector<ConvergenceCurve> evaluateConvergence(const std::vector<ModelRun>& runs,
                                                  const EvaluationOptions& o, const PassTotals& p) {
  std::vector<ConvergenceCurve> curves;
  for (const auto& r : runs) {
    if (!r.model->stochastic()) continue;
    ConvergenceCurve curve{r.label, {}};
    for (int t : o.conv_t) {
      const auto [s_d, s_s] =
          repeatStd(r.model, o.so, t, o.conv_repeats, p.conv_sample, p.conv_mask);
      curve.points.push_back({t, s_d, s_s});
      std::cerr << "evaluate: convergence " << r.label << " T=" << t << "\n";
    }
    curves.push_back(std::move(curve));
  }
  return curves;
}

}  // namespace bayes_stereo::core
