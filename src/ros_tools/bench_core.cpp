// bench_core: times the core estimator alone (no ROS) on a synthetic pair, the reference that
// scripts/bench_ros.sh puts next to the node's throughput and latency.
//   bench_core --model SPEC --size 320x240 --samples 8 --workers 2 --threads 1 --frames 20
// Prints one line: "core: WxH T=.. W=.. ms/frame mean .. median .. min .. (N frames)".
#include <algorithm>
#include <iostream>
#include <numeric>
#include <sstream>
#include <string>
#include <vector>

#include "bayes_stereo/core/estimator.hpp"
#include "bayes_stereo/core/stereo_model.hpp"
#include "synthetic_sequence.hpp"

int main(int argc, char** argv) {
  std::string model = "random:probabilistic:fast";
  int w = 320, h = 240, frames = 20, warmup = 2;
  bayes_stereo::core::SamplerOptions so;
  try {
    for (int i = 1; i < argc; ++i) {
      const std::string k = argv[i];
      if (i + 1 >= argc) throw std::runtime_error(k + " needs a value");
      const std::string v = argv[++i];
      if (k == "--model") {
        model = v;
      } else if (k == "--size") {
        char x;
        std::istringstream in(v);
        in >> w >> x >> h;
      } else if (k == "--samples") {
        so.num_samples = std::stoi(v);
      } else if (k == "--workers") {
        so.num_workers = std::stoi(v);
      } else if (k == "--threads") {
        so.threads_per_worker = std::stoi(v);
      } else if (k == "--frames") {
        frames = std::stoi(v);
      } else if (k == "--warmup") {
        warmup = std::stoi(v);
      } else {
        throw std::runtime_error("unknown argument " + k);
      }
    }
    auto m = bayes_stereo::core::StereoModel::load(model);
    bayes_stereo::core::StereoEstimator est(m, so);
    const bayes_stereo::SyntheticSequence seq(w, h);
    std::vector<bayes_stereo::SyntheticFrame> pairs;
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
              << " W=" << so.num_workers << "x" << so.threads_per_worker << " ms/frame mean "
              << mean << " median " << sorted[sorted.size() / 2] << " min " << sorted.front()
              << " (" << ms.size() << " frames) => " << 1000.0 / mean << " Hz\n";
  } catch (const std::exception& e) {
    std::cerr << "bench_core: error: " << e.what() << "\n";
    return 1;
  }
  return 0;
}
