#pragma once
// The synthetic generator's random streams and surface textures (internal to the lab library,
// not installed): synthetic_generator.cpp draws the scenes, synthetic_textures.cpp the textures,
// from the same streams.

#include <cmath>
#include <cstdint>
#include <opencv2/core.hpp>
#include <random>
#include <vector>

#include "bayes_stereo/lab/synthetic_generator.hpp"

namespace bayes_stereo::core::synthetic {

using Rng = std::mt19937_64;

// Decorrelates neighbouring seeds before they seed the Mersenne twister.
inline std::uint64_t splitmix64(std::uint64_t x) {
  x += 0x9E3779B97F4A7C15ULL;
  x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ULL;
  x = (x ^ (x >> 27)) * 0x94D049BB133111EBULL;
  return x ^ (x >> 31);
}

// Own distributions: the std:: ones are implementation-defined, these give the same scenes with
// every standard library.
inline double uniform(Rng& rng, double lo, double hi) {
  return lo + (hi - lo) * static_cast<double>(rng() >> 11) * 0x1.0p-53;
}
inline int uniformInt(Rng& rng, int lo, int hi) {  // [lo, hi]
  return lo + static_cast<int>(rng() % static_cast<std::uint64_t>(hi - lo + 1));
}
inline double logUniform(Rng& rng, double lo, double hi) {
  return std::exp(uniform(rng, std::log(lo), std::log(hi)));
}
inline bool chance(Rng& rng, double p) { return uniform(rng, 0.0, 1.0) < p; }

inline cv::Vec3d randomColour(Rng& rng) {
  return {uniform(rng, 10, 245), uniform(rng, 10, 245), uniform(rng, 10, 245)};
}

/// A layer's texture of `size` (CV_8UC3): flat in *flat_colour when given (a camouflage layer),
/// else flat, a crop of one of `photos` (may be null) or procedural, as the options' chances
/// draw it from rng; band-limited by a slight blur (both views sample it linearly).
cv::Mat makeTexture(Rng& rng, cv::Size size, const SyntheticOptions& o,
                    const std::vector<cv::Mat>* photos, const cv::Vec3d* flat_colour);

}  // namespace bayes_stereo::core::synthetic
