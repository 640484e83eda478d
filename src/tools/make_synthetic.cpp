// make_synthetic: writes FlyingThings-style synthetic stereo samples in the layout that
// openDataset("synthetic", DIR) reads (NNNNNN/left.png, right.png, disparity.pfm, occlusion.png).

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <iostream>
#include <iterator>
#include <string>

#include "bayes_stereo/core/dataset.hpp"
#include "bayes_stereo/core/error.hpp"
#include "bayes_stereo/core/synthetic_generator.hpp"

namespace core = bayes_stereo::core;

namespace {

constexpr const char* kUsage =
    "usage: make_synthetic --out DIR --count N [--split train|val|test] [--first K]\n"
    "                      [--width W --height H --max-disparity D]\n"
    "                      [--no-augmentation] [--no-natural-textures] [--benchmark]\n"
    "Writes samples K..K+N-1 of the split as DIR/NNNNNN/{left.png,right.png,disparity.pfm,\n"
    "occlusion.png} (NNNNNN = sample index; seed = splitSeed(split, index)).\n"
    "--benchmark generates without writing and prints the time per sample.\n";

struct UsageError {
  std::string message;
};

long long parseInt(const std::string& flag, const std::string& value, long long lo, long long hi) {
  size_t used = 0;
  long long v = 0;
  try {
    v = std::stoll(value, &used);
  } catch (const std::exception&) {
    used = 0;
  }
  if (used != value.size() || value.empty() || v < lo || v > hi)
    throw UsageError{flag + " expects an integer in [" + std::to_string(lo) + ", " +
                     std::to_string(hi) + "], got '" + value + "'"};
  return v;
}

float parseFloat(const std::string& flag, const std::string& value) {
  size_t used = 0;
  float v = 0.0f;
  try {
    v = std::stof(value, &used);
  } catch (const std::exception&) {
    used = 0;
  }
  if (used != value.size() || value.empty())
    throw UsageError{flag + " expects a number, got '" + value + "'"};
  return v;
}

}  // namespace

int main(int argc, char** argv) {
  core::SyntheticOptions options;
  std::string out;
  long long count = -1, first = 0;
  core::Split split = core::Split::kTrain;
  bool benchmark = false;
  try {
    for (int i = 1; i < argc; ++i) {
      const std::string flag = argv[i];
      if (flag == "--help" || flag == "-h") {
        std::cout << kUsage;
        return 0;
      }
      if (flag == "--no-augmentation") {
        options.photometric_augmentation = false;
        continue;
      }
      if (flag == "--no-natural-textures") {
        options.natural_textures = false;
        continue;
      }
      if (flag == "--benchmark") {
        benchmark = true;
        continue;
      }
      static const char* const kValued[] = {"--out",   "--count",  "--first",        "--split",
                                            "--width", "--height", "--max-disparity"};
      if (std::find(std::begin(kValued), std::end(kValued), flag) == std::end(kValued))
        throw UsageError{(flag.rfind("--", 0) == 0 ? "unknown flag '" : "unexpected argument '") +
                         flag + "'"};
      if (i + 1 >= argc) throw UsageError{flag + " needs a value"};
      const std::string value = argv[++i];
      if (flag == "--out") {
        out = value;
      } else if (flag == "--count") {
        count = parseInt(flag, value, 1, 100'000'000);
      } else if (flag == "--first") {
        first = parseInt(flag, value, 0, static_cast<long long>(core::kSplitSeedRange) - 1);
      } else if (flag == "--split") {
        split = core::parseSplit(value);
      } else if (flag == "--width") {
        options.width = static_cast<int>(parseInt(flag, value, 1, 1 << 20));
      } else if (flag == "--height") {
        options.height = static_cast<int>(parseInt(flag, value, 1, 1 << 20));
      } else {
        options.max_disparity = parseFloat(flag, value);  // --max-disparity
      }
    }
    if (out.empty() && !benchmark) throw UsageError{"--out DIR is required"};
    if (count < 0) throw UsageError{"--count N is required"};
    if (first + count > static_cast<long long>(core::kSplitSeedRange))
      throw UsageError{"--first + --count must not exceed " +
                       std::to_string(core::kSplitSeedRange)};
    options.validate();
  } catch (const UsageError& e) {
    std::cerr << "make_synthetic: " << e.message << " (see --help)\n";
    return 2;
  } catch (const core::ConfigError& e) {
    std::cerr << "make_synthetic: " << e.what() << "\n";
    return 2;
  }

  try {
    const core::SyntheticGenerator generator(options);
    double generate_ms = 0.0;
    for (long long n = 0; n < count; ++n) {
      const auto index = static_cast<std::uint64_t>(first + n);
      const auto t0 = std::chrono::steady_clock::now();
      const core::StereoSample sample = generator.generate(core::splitSeed(split, index));
      generate_ms +=
          std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
      if (benchmark) continue;
      char name[32];
      std::snprintf(name, sizeof(name), "%06llu", static_cast<unsigned long long>(index));
      core::writeSyntheticSample(out + "/" + name, sample);
    }
    std::cout << (benchmark ? "generated " : "wrote ") << count << " " << core::splitName(split)
              << " samples " << options.width << "x" << options.height << " ("
              << generator.naturalTextureCount() << " photos), " << generate_ms / count
              << " ms/sample to generate\n";
  } catch (const core::Error& e) {
    std::cerr << "make_synthetic: " << e.what() << "\n";
    return 1;
  }
  return 0;
}
