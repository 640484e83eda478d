// calibrate: fits the post-hoc sigma scale of a checkpoint on the synthetic val split (never on
// evaluation data) and writes a copy of the checkpoint with it in the metadata. The
// model then multiplies every published variance by sigma_scale^2.
#include <cstdio>
#include <fstream>
#include <iostream>
#include <nlohmann/json.hpp>
#include <sstream>

#include "bayes_stereo/lab/cli_args.hpp"
#include "bayes_stereo/lab/metrics.hpp"
#include "bayes_stereo/lab/synthetic_generator.hpp"
#include "bayes_stereo/runtime/checkpoint.hpp"
#include "bayes_stereo/runtime/error.hpp"
#include "bayes_stereo/runtime/estimator.hpp"
#include "bayes_stereo/runtime/stereo_model.hpp"
#include "bayes_stereo/runtime/uncertainty.hpp"

using namespace bayes_stereo::core;

namespace {
void usage() {
  std::cout
      << "calibrate --model M --out OUT.pt [--target sigma|propagation|none] [--count 50]\n"
         "          [--samples 8] [--objective coverage|nll] [--width 320] [--height 240]\n"
         "          [--seed 0] [--workers W] [--threads-per-worker N] [--report FILE.json]\n"
         "  Runs M on the first --count pairs of the synthetic val split (make_synthetic --split "
         "val,\n"
         "  no photometric augmentation, as training validates), fits one factor c on the "
         "combined\n"
         "  sigma under a Laplace predictive distribution (coverage: the mean |observed - "
         "nominal|\n"
         "  coverage of the 5%..95% central intervals is smallest; nll: maximum likelihood), and\n"
         "  writes M with sigma_scale = c to OUT.pt (OUT may be M). M: a checkpoint or\n"
         "  random:<variant>:<preset>. Any sigma_scale already in M is ignored (refitted).\n"
         "  --target propagation: instead fits the propagation mode's variance scale at M's level\n"
         "  correlation (docs/propagation.md): MC's epistemic variance (--samples, default 64)\n"
         "  summed over every pixel of the val pairs, over the propagation's with scale 1; writes\n"
         "  M with propagation_variance_scale set (sigma_scale unchanged).\n"
         "  [--upsampling bilinear|joint_bilateral] [--softargmin-window K] [--max-input-pixels "
         "N]\n"
         "  [--jbu-sigma-colour C] [--jbu-sigma-space S]: fit the outputs as the node publishes\n"
         "  them with these settings; --softargmin-window is stored in OUT.pt.\n"
         "  --target none: fits nothing, writes M with the --softargmin-window given.\n";
}

// The val split as calibrate reads it: no photometric augmentation, disparities inside the
// model's range.
SyntheticOptions valOptions(const CliArgs& a, const ModelOptions& model) {
  SyntheticOptions syn;
  syn.width = static_cast<int>(a.integer("--width", syn.width));
  syn.height = static_cast<int>(a.integer("--height", syn.height));
  syn.max_disparity = static_cast<float>(model.max_disparity) * 0.95f;
  syn.photometric_augmentation = false;
  return syn;
}

// --target propagation: K = sum of MC's epistemic variance / sum of the propagation's at K = 1,
// over every pixel of the val pairs (scripts/fit_propagation.sh's pooled ratio), stored in a copy.
int fitPropagationScale(const CliArgs& a, const std::string& spec, const std::string& out_path,
                        const SamplerOptions& so, long long count, LoadedNetwork& loaded,
                        const std::shared_ptr<StereoModel>& model) {
  model->setPropagationVarianceScale(1.0);  // fit the raw pass
  const SyntheticOptions syn = valOptions(a, model->options());
  const SyntheticGenerator gen(syn);
  SamplerOptions sp = so;
  sp.uncertainty_mode = UncertaintyMode::kPropagation;
  StereoEstimator mc(model, so), prop(model, sp);
  double sum_mc = 0.0, sum_prop = 0.0;
  for (long long i = 0; i < count; ++i) {
    const StereoSample s = gen.generate(splitSeed(Split::kVal, static_cast<std::uint64_t>(i)));
    sum_mc += cv::sum(mc.estimate(s.left, s.right).epistemic_variance)[0];
    sum_prop += cv::sum(prop.estimate(s.left, s.right).epistemic_variance)[0];
    if ((i + 1) % 10 == 0 || i + 1 == count)
      std::cerr << "calibrate: " << (i + 1) << "/" << count << "\n";
  }
  if (!(sum_prop > 0.0 && sum_mc > 0.0))
    throw ModelError("calibrate: the epistemic variance is 0 on the val pairs (MC sum " +
                     std::to_string(sum_mc) + ", propagation sum " + std::to_string(sum_prop) +
                     "): no scale to fit");
  const double k = sum_mc / sum_prop;
  CheckpointMeta meta = loaded.meta;
  meta.propagation_variance_scale = k;
  checkPropagationSettings(meta);  // a ratio past the bound is refused, not stored
  std::ostringstream note;
  note << "; propagation_variance_scale " << k << " fitted by calibrate (" << count
       << " synthetic val pairs " << syn.width << "x" << syn.height << ", MC T " << so.num_samples
       << ", level correlation " << meta.propagation_level_correlation << ")";
  meta.training += note.str();
  saveCheckpoint(out_path, loaded.net, meta);
  nlohmann::json j;
  j["model"] = spec;
  j["out"] = out_path;
  j["target"] = "propagation";
  j["pairs"] = count;
  j["samples"] = so.num_samples;
  j["propagation_level_correlation"] = meta.propagation_level_correlation;
  j["propagation_variance_scale"] = k;
  j["epistemic_variance_sum_mc"] = sum_mc;
  j["epistemic_variance_sum_propagation"] = sum_prop;
  if (a.has("--report")) std::ofstream(a.str("--report")) << j.dump(2) << "\n";
  std::printf(
      "calibrate: propagation_variance_scale %.4f at level correlation %g on %lld val pairs "
      "(MC T=%d) -> %s\n",
      k, meta.propagation_level_correlation, count, so.num_samples, out_path.c_str());
  return 0;
}

CalibrationObjective readObjective(const std::string& name) {
  if (name == "coverage") return CalibrationObjective::kCoverage;
  if (name == "nll") return CalibrationObjective::kNll;
  throw ConfigError("--objective must be coverage or nll, got '" + name + "'");
}

// --target none: a copy of the checkpoint with the --softargmin-window given.
int writeWindowOnly(const std::string& out_path, LoadedNetwork& loaded) {
  loaded.meta.training +=
      "; softargmin_window " + std::to_string(loaded.meta.softargmin_window) + " set by calibrate";
  saveCheckpoint(out_path, loaded.net, loaded.meta);
  std::printf("calibrate: nothing fitted; softargmin_window %d -> %s\n",
              loaded.meta.softargmin_window, out_path.c_str());
  return 0;
}

// --target sigma: the model's errors and combined sigma on the first `count` val pairs (the
// pixels that are visible in both views and inside the model's range).
ErrorAccumulator valErrors(const SyntheticOptions& syn, const SamplerOptions& so, long long count,
                           const std::shared_ptr<StereoModel>& model) {
  const SyntheticGenerator gen(syn);
  StereoEstimator est(model, so);
  ErrorAccumulator acc;
  for (long long i = 0; i < count; ++i) {
    const StereoSample s = gen.generate(splitSeed(Split::kVal, static_cast<std::uint64_t>(i)));
    const cv::Mat mask = (s.occlusion == 0) & (s.disparity < syn.max_disparity);
    const StereoEstimate e = est.estimate(s.left, s.right);
    acc.add(e.disparity, s.disparity, mask, cv::Mat(), e.aleatoric_variance, e.epistemic_variance);
    if ((i + 1) % 10 == 0 || i + 1 == count)
      std::cerr << "calibrate: " << (i + 1) << "/" << count << "\n";
  }
  return acc;
}

// --target sigma: fits sigma_scale on the val pairs and stores it in a copy of the checkpoint.
int fitSigmaScaleOnVal(const CliArgs& a, const std::string& spec, const std::string& out_path,
                       const SamplerOptions& so, long long count, const std::string& objective_name,
                       CalibrationObjective objective, LoadedNetwork& loaded,
                       const std::shared_ptr<StereoModel>& model) {
  model->setSigmaScale(1.0);  // fit the raw network
  if (!model->options().hasAleatoric() && !model->options().isBayesian())
    throw ConfigError("model '" + spec + "' (" + variantName(model->options().variant) +
                      ") predicts no variance: nothing to calibrate");

  const SyntheticOptions syn = valOptions(a, model->options());
  const ErrorAccumulator acc = valErrors(syn, so, count, model);
  const auto& err = acc.absErrors();
  if (err.empty()) throw InputError("calibrate: no evaluated pixel in the val pairs");
  const double c = fitSigmaScale(err, acc.sigmaCombined(), objective);
  const CalibrationStats before = calibrationStats(err, acc.sigmaCombined());
  const CalibrationStats after = calibrationStats(err, acc.sigmaCombined(), c);

  loaded.meta.sigma_scale = c;
  std::ostringstream note;
  note << "; sigma_scale " << c << " fitted by calibrate (objective " << objective_name << ", "
       << count << " synthetic val pairs " << syn.width << "x" << syn.height << ", T "
       << so.num_samples << ")";
  loaded.meta.training += note.str();
  saveCheckpoint(out_path, loaded.net, loaded.meta);

  nlohmann::json j;
  j["model"] = spec;
  j["out"] = out_path;
  j["objective"] = objective_name;
  j["pairs"] = count;
  j["pixels"] = static_cast<long long>(err.size());
  j["samples"] = so.num_samples;
  j["sigma_scale"] = c;
  j["predictive_distribution"] = "laplace (variance sigma^2, scale sigma / sqrt 2)";
  j["combined_before"] = calibrationJson(before);
  j["combined_after"] = calibrationJson(after);
  if (a.has("--report")) std::ofstream(a.str("--report")) << j.dump(2) << "\n";
  std::printf(
      "calibrate: sigma_scale %.4f (%s) on %lld val pairs; combined +-1 sigma %.1f%% -> %.1f%% "
      "(nominal %.1f%%), +-2 sigma %.1f%% -> %.1f%% (nominal %.1f%%), NLL %.3f -> %.3f -> %s\n",
      c, objective_name.c_str(), count, 100 * before.coverage1, 100 * after.coverage1,
      100 * before.nominal1, 100 * before.coverage2, 100 * after.coverage2, 100 * before.nominal2,
      before.nll, after.nll, out_path.c_str());
  return 0;
}
}  // namespace

int main(int argc, char** argv) {
  return runToolMain("calibrate", argc, argv, usage, [&]() -> int {
    CliArgs a(
        argc, argv,
        unite({"--model", "--out", "--target", "--count", "--samples", "--objective", "--width",
               "--height", "--seed", "--workers", "--threads-per-worker", "--report"},
              OutputFlags::names()),
        {});
    const std::string spec = a.str("--model"), out_path = a.str("--out");
    const long long count = a.integer("--count", 50);
    if (count < 1 || count > 100000)
      throw ConfigError("--count must be in [1, 100000], got " + std::to_string(count));
    const std::string target = a.str("--target", "sigma");
    if (target != "sigma" && target != "propagation" && target != "none")
      throw ConfigError("--target must be sigma, propagation or none, got '" + target + "'");
    const bool propagation = target == "propagation";
    const std::string objective_name = a.str("--objective", "coverage");
    const CalibrationObjective objective = readObjective(objective_name);
    SamplerOptions so = readSamplerFlags(a, propagation ? 64 : 8);
    const OutputFlags output = OutputFlags::read(a);
    output.applyTo(so);
    so.validate();

    LoadedNetwork loaded =
        spec.rfind("random:", 0) == 0 ? randomNetwork(spec) : loadCheckpoint(spec);
    auto model = StereoModel::load(spec);
    // The fit runs the outputs as they will be published; the window is stored with the fit.
    output.applyTo(*model);
    loaded.meta.softargmin_window = model->meta().softargmin_window;
    if (target == "none") return writeWindowOnly(out_path, loaded);
    if (propagation) {
      if (!model->stochastic())
        throw ConfigError("model '" + spec + "' (" + variantName(model->options().variant) +
                          ") has no weight posterior: no propagation to calibrate");
      return fitPropagationScale(a, spec, out_path, so, count, loaded, model);
    }
    return fitSigmaScaleOnVal(a, spec, out_path, so, count, objective_name, objective, loaded,
                              model);
  });
}
