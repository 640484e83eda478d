#pragma once

#include <cstdint>
#include <memory>
#include <opencv2/core.hpp>
#include <string>
#include <vector>

#include "bayes_stereo/lab/scene_renderer.hpp"

namespace bayes_stereo::core {

/// \brief Disjoint seed ranges of the synthetic data: train, validation and test never share a
/// scene.
enum class Split { kTrain, kVal, kTest };

/// Number of seeds in each split's range (train = [0, n), val = [n, 2n), test = [2n, 3n)).
constexpr std::uint64_t kSplitSeedRange = 1'000'000'000ULL;

/// \brief The generator seed of sample `index` of `split`: train = index, val = 1e9 + index,
/// test = 2e9 + index. Throws ConfigError when index >= kSplitSeedRange.
std::uint64_t splitSeed(Split split, std::uint64_t index);
/// \brief "train", "val" or "test".
std::string splitName(Split split);
/// \brief Inverse of splitName(); throws ConfigError naming the unknown string.
Split parseSplit(const std::string& name);

/// \brief Knobs of the FlyingThings-style synthetic scenes. Plain data; validate() before use.
struct SyntheticOptions {
  int width = 320;              ///< image width (px)
  int height = 240;             ///< image height (px)
  float max_disparity = 96.0f;  ///< every disparity lies in [0, max_disparity) (px, full res)
  int min_objects = 8;          ///< flying objects per scene, drawn uniformly in [min, max]
  int max_objects = 20;
  float min_object_size = 0.08f;     ///< smallest object extent, fraction of min(width, height)
  float max_object_size = 0.6f;      ///< largest object extent, fraction of min(width, height)
  float slanted_probability = 0.5f;  ///< chance that a plane is slanted (else fronto-parallel)
  float max_slant = 0.2f;            ///< max |dd/dx| and |dd/dy| of a slanted plane (px/px), < 0.9
  float textureless_probability = 0.15f;  ///< chance that a layer is a flat, texture-less colour
  /// Chance that a scene is a "camouflage" scene: there every layer, the background included, is
  /// flat with probability kCamouflageFlatShare (else drawn as usual), and all those flat layers
  /// share one colour, so where two of them meet no edge shows (a white object before a white
  /// wall): nothing there can be matched. 0 leaves every scene as before, bit for bit.
  float camouflage_probability = 0.0f;
  bool natural_textures = true;  ///< use photos from natural_texture_dir (when it has any)
  /// Folder of *.jpg / *.png photos (not recursive). Files whose name contains "aloe" (the
  /// Middlebury evaluation pair shipped with OpenCV) and images under 64 px a side are skipped.
  std::string natural_texture_dir = "/usr/share/doc/opencv-doc/examples/data";
  float natural_texture_probability = 0.4f;  ///< chance that a textured layer uses a photo

  bool photometric_augmentation = true;  ///< apply the jitter below after rendering
  float brightness = 0.1f;   ///< additive shift in [-b, b] x 255 grey levels, both views
  float contrast = 0.2f;     ///< contrast factor in [1 - c, 1 + c], both views
  float gamma = 0.25f;       ///< gamma in [1 / (1 + g), 1 + g] (log-uniform), both views
  float noise_sigma = 3.0f;  ///< Gaussian noise std drawn in [0, s] grey levels, per view
  /// Left/right difference: each view gets its own extra gain in [1 - s, 1 + s] per channel and
  /// offset in [-s, s] x 128 grey levels on top of the common jitter.
  float stereo_difference = 0.04f;

  /// Throws ConfigError naming the field and the value when anything is out of range.
  void validate() const;
};

/// \brief In a camouflage scene, the chance that a layer is flat in the scene's shared colour.
constexpr double kCamouflageFlatShare = 0.5;

/// \brief The photos SyntheticOptions would use from `dir`: *.jpg, *.jpeg and *.png files
/// directly in it, skipping names containing "aloe" (any case; evaluation data) and images under
/// 64 px a side, sorted by name. Empty when the folder does not exist.
std::vector<std::string> naturalTextureFiles(const std::string& dir);

/// \brief FlyingThings-style random scenes: a slanted or fronto-parallel background plane and
/// many flying objects (polygons, ellipses, rings, blobs, bars), each on its own plane, with
/// procedural or photo textures, plus photometric augmentation.
///
/// Thread safety: generate() and scene() are const and may run concurrently; each call owns its
/// std::mt19937_64 seeded from `seed` (no global RNG), so a seed always gives the same bytes.
/// The photos are loaded once per process and folder and shared read-only.
class SyntheticGenerator {
 public:
  /// Validates `options` (ConfigError) and loads the photos when natural_textures is set.
  explicit SyntheticGenerator(SyntheticOptions options);

  /// The sample of `seed`: renderScene(scene(seed)) followed by the photometric augmentation.
  StereoSample generate(std::uint64_t seed) const;
  /// The layered scene of `seed` (first layer = background, covering the whole right view).
  std::vector<SceneLayer> scene(std::uint64_t seed) const;

  const SyntheticOptions& options() const { return options_; }
  /// Number of photos in use (0 without natural textures).
  size_t naturalTextureCount() const { return textures_ ? textures_->size() : 0; }

 private:
  SyntheticOptions options_;
  std::shared_ptr<const std::vector<cv::Mat>> textures_;  ///< CV_8UC3 photos, shared, immutable
};

}  // namespace bayes_stereo::core
