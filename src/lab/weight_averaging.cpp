#include "bayes_stereo/lab/weight_averaging.hpp"

#include <algorithm>
#include <filesystem>
#include <map>

#include "bayes_stereo/runtime/error.hpp"

namespace bayes_stereo::core {

namespace {
/// Every parameter and buffer of `net` by name (the names loadCheckpoint checks records by).
std::map<std::string, torch::Tensor> namedTensors(GcNet& net) {
  std::map<std::string, torch::Tensor> out;
  for (const auto& p : net->named_parameters(true)) out[p.key()] = p.value();
  for (const auto& b : net->named_buffers(true)) out[b.key()] = b.value();
  return out;
}
}  // namespace

LoadedNetwork averageCheckpoints(const std::vector<std::string>& paths) {
  if (paths.empty()) throw ConfigError("averageCheckpoints: no checkpoint given");
  LoadedNetwork first = loadCheckpoint(paths.front());
  auto out = namedTensors(first.net);  // the result: first.net's own tensors
  torch::NoGradGuard no_grad;
  // Accumulate in double, so that averaging many snapshots loses no precision.
  std::map<std::string, torch::Tensor> acc;
  for (auto& [name, t] : out)
    if (t.is_floating_point()) acc[name] = t.to(torch::kFloat64).clone();
  CheckpointMeta meta = first.meta;
  long long steps = first.meta.steps;
  std::string files = std::filesystem::path(paths.front()).filename().string();
  for (std::size_t i = 1; i < paths.size(); ++i) {
    LoadedNetwork next = loadCheckpoint(paths[i], first.options);
    auto tensors = namedTensors(next.net);
    for (auto& [name, t] : tensors) {
      if (acc.count(name))
        acc[name] += t.to(torch::kFloat64);
      else
        out.at(name).copy_(t);  // integer buffers: the last checkpoint's
    }
    meta = next.meta;
    steps = std::max(steps, next.meta.steps);
    files += ", " + std::filesystem::path(paths[i]).filename().string();
  }
  const double n = static_cast<double>(paths.size());
  for (auto& [name, a] : acc) out.at(name).copy_((a / n).to(out.at(name).scalar_type()));
  meta.steps = steps;
  meta.sigma_scale = 1.0;
  meta.training +=
      "; weights averaged (SWA) over " + std::to_string(paths.size()) + " checkpoints: " + files;
  first.meta = meta;
  first.net->eval();
  return first;
}

}  // namespace bayes_stereo::core
