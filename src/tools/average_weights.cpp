// average_weights: stochastic weight averaging of checkpoints of one run. Writes one
// checkpoint whose weights are the mean of the given ones (lab/weight_averaging.hpp).
#include <filesystem>
#include <iostream>
#include <string>
#include <vector>

#include "bayes_stereo/lab/cli_args.hpp"
#include "bayes_stereo/lab/weight_averaging.hpp"
#include "bayes_stereo/runtime/checkpoint.hpp"
#include "bayes_stereo/runtime/error.hpp"

using namespace bayes_stereo::core;

namespace {
constexpr const char* kUsage =
    "average_weights --model A.pt --model B.pt [--model ...] --out OUT.pt [--name NAME]\n"
    "  Writes OUT.pt with every parameter and buffer the mean of the models' (stochastic weight\n"
    "  averaging of snapshots of one run: same architecture, e.g. the snapshots of the last,\n"
    "  low-learning-rate phase). Integer buffers come from the last model; the metadata is the\n"
    "  last model's with the averaged files named; sigma_scale is reset to 1 (refit it with\n"
    "  calibrate). --name sets the model name (default: OUT's file stem).\n";
void usage() { std::cout << kUsage; }
}  // namespace

int main(int argc, char** argv) {
  return runToolMain("average_weights", argc, argv, usage, [&]() -> int {
    const CliArgs a(argc, argv, {"--model", "--out", "--name"}, {});
    const std::vector<std::string> models = a.all("--model");
    const std::string out = a.str("--out");
    if (models.size() < 2)
      throw ConfigError("give at least two --model checkpoints to average, got " +
                        std::to_string(models.size()));
    ensureWritableFile("--out", out);
    LoadedNetwork avg = averageCheckpoints(models);
    avg.meta.name = a.str("--name", std::filesystem::path(out).stem().string());
    saveCheckpoint(out, avg.net, avg.meta);
    std::cout << "average_weights: " << models.size() << " checkpoints -> " << out << " ("
              << avg.meta.steps << " steps)\n";
    return 0;
  });
}
