// bench_core: times the core estimator alone (no ROS) on a synthetic pair, the reference that
// scripts/bench_ros.sh puts next to the node's throughput and latency.
//   bench_core --model SPEC --size 320x240 --samples 8 --workers 2 --threads 1 --frames 20
// Prints one line: "core: WxH T=.. W=.. ms/frame mean .. median .. min .. (N frames)".
#include <algorithm>
#include <iostream>
#include <numeric>
#include <string>
#include <vector>

#include "bayes_stereo/lab/cli_args.hpp"
#include "bayes_stereo/lab/synthetic_sequence.hpp"
#include "bayes_stereo/runtime/cpu_runtime.hpp"
#include "bayes_stereo/runtime/error.hpp"
#include "bayes_stereo/runtime/estimator.hpp"
#include "bayes_stereo/runtime/stereo_model.hpp"

namespace core = bayes_stereo::core;

namespace {
void usage() {
  std::cout
      << "usage: bench_core [--model random:probabilistic:fast] [--size 320x240] [--samples 8]\n"
         "                  [--workers 2] [--threads 1] [--frames 20] [--warmup 2]\n"
         "  Times the core estimator alone (no ROS) on a synthetic WxH pair: --warmup untimed\n"
         "  frames, then --frames timed ones, T = --samples, --workers x --threads per worker.\n"
         "  Prints one line: core: WxH model M T=.. W=.. ms/frame mean .. median .. min ..\n";
}

// Every flag is bounded before use (--frames 0 once indexed an empty vector).
int run(int argc, char** argv) {
  std::string model;
  int frames = 20, warmup = 2;
  core::SamplerOptions so;
  const core::CliArgs a(
      argc, argv,
      {"--model", "--size", "--samples", "--workers", "--threads", "--frames", "--warmup"}, {});
  model = a.str("--model", "random:probabilistic:fast");
  const cv::Size size = core::parseSize("--size", a.str("--size", "320x240"), 16, 4096);
  const int w = size.width, h = size.height;
  so.num_samples = static_cast<int>(a.integer("--samples", so.num_samples, 1, 1000));
  so.num_workers = static_cast<int>(a.integer("--workers", so.num_workers, 1, 64));
  so.threads_per_worker = static_cast<int>(a.integer("--threads", so.threads_per_worker, 1, 64));
  frames = static_cast<int>(a.integer("--frames", frames, 1, 100000));
  warmup = static_cast<int>(a.integer("--warmup", warmup, 0, 1000));
  core::configureCpuRuntime(/*single_arena=*/false);  // as bayes_stereo_node does
  auto m = bayes_stereo::core::StereoModel::load(model);
  bayes_stereo::core::StereoEstimator est(m, so);
  const core::SyntheticSequence seq(w, h);
  std::vector<core::SyntheticFrame> pairs;
  for (int i = 0; i < 4; ++i) pairs.push_back(seq.frame(i * 5));
  std::vector<double> ms;
  for (int i = 0; i < warmup + frames; ++i) {
    const auto& p = pairs[i % pairs.size()];
    const auto e = est.estimate(p.left, p.right);
    if (i >= warmup) ms.push_back(e.total_ms);
  }
  std::vector<double> sorted = ms;
  std::sort(sorted.begin(), sorted.end());
  const double mean = std::accumulate(ms.begin(), ms.end(), 0.0) / ms.size();
  std::cout << "core: " << w << "x" << h << " model " << model << " T=" << so.num_samples
            << " W=" << so.num_workers << "x" << so.threads_per_worker << " ms/frame mean " << mean
            << " median " << sorted[sorted.size() / 2] << " min " << sorted.front() << " ("
            << ms.size() << " frames) => " << 1000.0 / mean << " Hz\n";
  return 0;
}
}  // namespace

int main(int argc, char** argv) {
  return core::runToolMain(
      "bench_core", argc, argv, usage, [&] { return run(argc, argv); },
      "lower --size or --workers");
}
