// make_synthetic: writes FlyingThings-style synthetic stereo samples in the layout that
// openDataset("synthetic", DIR) reads (NNNNNN/left.png, right.png, disparity.pfm, occlusion.png).

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <iostream>
#include <string>

#include "bayes_stereo/lab/cli_args.hpp"
#include "bayes_stereo/lab/dataset.hpp"
#include "bayes_stereo/lab/synthetic_generator.hpp"
#include "bayes_stereo/runtime/error.hpp"
#include "bayes_stereo/runtime/timing.hpp"

namespace core = bayes_stereo::core;

namespace {

constexpr const char* kUsage =
    "usage: make_synthetic --out DIR --count N [--split train|val|test] [--first K]\n"
    "                      [--width W --height H --max-disparity D]\n"
    "                      [--textureless P] [--camouflage P]\n"
    "                      [--no-augmentation] [--no-natural-textures] [--benchmark]\n"
    "Writes samples K..K+N-1 of the split as DIR/NNNNNN/{left.png,right.png,disparity.pfm,\n"
    "occlusion.png} (NNNNNN = sample index; seed = splitSeed(split, index)).\n"
    "--benchmark generates without writing and prints the time per sample.\n";

void usage() { std::cout << kUsage; }

struct Settings {
  core::SyntheticOptions options;
  std::string out;
  long long count = 0, first = 0;
  core::Split split = core::Split::kTrain;
  bool benchmark = false;
};

// Every flag is read and checked here, before any work: ConfigError names the flag.
Settings readSettings(int argc, char** argv) {
  Settings s;
  core::SyntheticOptions& options = s.options;
  const core::CliArgs a(argc, argv,
                        {"--out", "--count", "--first", "--split", "--width", "--height",
                         "--max-disparity", "--textureless", "--camouflage"},
                        {"--no-augmentation", "--no-natural-textures", "--benchmark"});
  s.benchmark = a.has("--benchmark");
  options.photometric_augmentation = !a.has("--no-augmentation");
  options.natural_textures = !a.has("--no-natural-textures");
  if (!s.benchmark) s.out = a.str("--out");
  if (!a.has("--count")) throw core::ConfigError("missing required flag --count");
  s.count = a.integer("--count", 0, 1, 100'000'000);
  s.first = a.integer("--first", 0, 0, static_cast<long long>(core::kSplitSeedRange) - 1);
  s.split = core::parseSplit(a.str("--split", "train"));
  // The generator's own ranges are checked by options.validate(), which names the option.
  options.width = static_cast<int>(a.integer("--width", options.width, 1, 1 << 20));
  options.height = static_cast<int>(a.integer("--height", options.height, 1, 1 << 20));
  // Float flags are clamped into float's range (NaN stays NaN); validate() then rejects a bad
  // value by name.
  auto realAsFloat = [&](const char* flag, float fallback) {
    return static_cast<float>(std::clamp(a.real(flag, fallback), -1e30, 1e30));
  };
  options.max_disparity = realAsFloat("--max-disparity", options.max_disparity);
  options.textureless_probability = realAsFloat("--textureless", options.textureless_probability);
  options.camouflage_probability = realAsFloat("--camouflage", options.camouflage_probability);
  if (s.first + s.count > static_cast<long long>(core::kSplitSeedRange))
    throw core::ConfigError("--first + --count must not exceed " +
                            std::to_string(core::kSplitSeedRange));
  options.validate();
  // An unwritable --out is found before the work, not after it.
  if (!s.benchmark) core::ensureWritableDir("--out", s.out);
  return s;
}

int run(const Settings& s) {
  const core::SyntheticOptions& options = s.options;
  const long long count = s.count;
  const core::SyntheticGenerator generator(options);
  double generate_ms = 0.0;
  for (long long n = 0; n < count; ++n) {
    const auto index = static_cast<std::uint64_t>(s.first + n);
    const auto t0 = std::chrono::steady_clock::now();
    const core::StereoSample sample = generator.generate(core::splitSeed(s.split, index));
    generate_ms += core::msSince(t0);
    if (s.benchmark) continue;
    char name[32];
    std::snprintf(name, sizeof(name), "%06llu", static_cast<unsigned long long>(index));
    core::writeSyntheticSample(s.out + "/" + name, sample);
  }
  std::cout << (s.benchmark ? "generated " : "wrote ") << count << " " << core::splitName(s.split)
            << " samples " << options.width << "x" << options.height << " ("
            << generator.naturalTextureCount() << " photos), " << generate_ms / count
            << " ms/sample to generate\n";
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  // -h as well as --help (runToolMain answers --help).
  if (std::find(argv + 1, argv + argc, std::string("-h")) != argv + argc) {
    usage();
    return 0;
  }
  return core::runToolMain(
      "make_synthetic", argc, argv, usage, [&]() -> int { return run(readSettings(argc, argv)); },
      "lower --width and --height");
}
