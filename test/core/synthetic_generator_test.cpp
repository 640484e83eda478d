#include "bayes_stereo/lab/synthetic_generator.hpp"

#include <gtest/gtest.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <functional>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "bayes_stereo/lab/dataset.hpp"
#include "bayes_stereo/runtime/error.hpp"
#include "test_support.hpp"

namespace bayes_stereo::core {
namespace {

namespace fs = std::filesystem;

// A folder of three smooth random "photos", made once per process (decoding OpenCV's ~90 sample
// photos takes over a second; only
// SyntheticNaturalTextures.UsesPhotosAndOpenCvSamplesNeverIncludeAloe pays).
std::string photoDir() {
  struct Dir {
    fs::path path =
        fs::temp_directory_path() / ("bayes_stereo_photos_" + std::to_string(::getpid()));
    Dir() {
      fs::create_directories(path);
      for (int i = 0; i < 3; ++i) {
        cv::Mat small(12, 16, CV_8UC3), photo;
        cv::RNG(100 + i).fill(small, cv::RNG::UNIFORM, 0, 256);
        cv::resize(small, photo, cv::Size(240, 180), 0, 0, cv::INTER_CUBIC);
        cv::imwrite((path / ("photo" + std::to_string(i) + ".png")).string(), photo);
      }
    }
    ~Dir() { fs::remove_all(path); }
  };
  static const Dir dir;
  return dir.path.string();
}

// Small, photometrically clean scenes: what the geometric checks need.
SyntheticOptions cleanOptions(int width = 160, int height = 120, float max_disparity = 48.0f) {
  SyntheticOptions o;
  o.width = width;
  o.height = height;
  o.max_disparity = max_disparity;
  o.photometric_augmentation = false;
  o.natural_texture_dir = photoDir();
  return o;
}

using test::sameBytes;

fs::path tempDir(const std::string& tag) {
  const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
  fs::path p = fs::temp_directory_path() /
               ("bayes_stereo_" + tag + "_" + info->name() + "_" + std::to_string(::getpid()));
  fs::remove_all(p);
  fs::create_directories(p);
  return p;
}

// ---------------------------------------------------------------------------------------------
// Options and splits
// ---------------------------------------------------------------------------------------------

TEST(SyntheticOptions, DefaultsAreValid) { EXPECT_NO_THROW(SyntheticOptions{}.validate()); }

TEST(SyntheticOptions, ValidateNamesFieldAndValue) {
  const std::vector<std::pair<std::function<void(SyntheticOptions&)>, std::string>> cases = {
      {[](SyntheticOptions& o) { o.width = 0; }, "width = 0"},
      {[](SyntheticOptions& o) { o.height = -3; }, "height = -3"},
      {[](SyntheticOptions& o) { o.max_disparity = 0.5f; }, "max_disparity = 0.5"},
      {[](SyntheticOptions& o) { o.max_disparity = 400.0f; }, "max_disparity = 400"},
      {[](SyntheticOptions& o) { o.max_objects = o.min_objects = 4, o.max_objects = 3; },
       "max_objects = 3"},
      {[](SyntheticOptions& o) { o.max_slant = 0.95f; }, "max_slant = 0.95"},
      {[](SyntheticOptions& o) { o.slanted_probability = 1.5f; }, "slanted_probability = 1.5"},
      {[](SyntheticOptions& o) { o.textureless_probability = -0.1f; },
       "textureless_probability = -0.1"},
      {[](SyntheticOptions& o) { o.camouflage_probability = 1.25f; },
       "camouflage_probability = 1.25"},
      {[](SyntheticOptions& o) { o.contrast = 1.0f; }, "contrast = 1"},
      {[](SyntheticOptions& o) { o.noise_sigma = -1.0f; }, "noise_sigma = -1"},
      {[](SyntheticOptions& o) { o.max_object_size = 0.01f; }, "max_object_size = 0.01"},
  };
  for (const auto& [mutate, expected] : cases) {
    SyntheticOptions o;
    mutate(o);
    try {
      o.validate();
      ADD_FAILURE() << "no ConfigError for " << expected;
    } catch (const ConfigError& e) {
      EXPECT_NE(std::string(e.what()).find(expected), std::string::npos) << e.what();
    }
    EXPECT_THROW(SyntheticGenerator{o}, ConfigError) << expected;
  }
}

TEST(SyntheticSplits, SeedRangesAreDisjoint) {
  EXPECT_EQ(splitSeed(Split::kTrain, 0), 0u);
  EXPECT_EQ(splitSeed(Split::kTrain, 999'999'999), 999'999'999u);
  EXPECT_EQ(splitSeed(Split::kVal, 0), 1'000'000'000u);
  EXPECT_EQ(splitSeed(Split::kTest, 7), 2'000'000'007u);
  EXPECT_THROW(splitSeed(Split::kTrain, 1'000'000'000), ConfigError);
  EXPECT_THROW(splitSeed(Split::kVal, ~0ULL), ConfigError);
  for (Split s : {Split::kTrain, Split::kVal, Split::kTest}) EXPECT_EQ(parseSplit(splitName(s)), s);
  EXPECT_THROW(parseSplit("training"), ConfigError);
}

// ---------------------------------------------------------------------------------------------
// Renderer on hand-made scenes
// ---------------------------------------------------------------------------------------------

// Background texture whose blue channel is 2x + 10 at left x (exactly linear, so linear
// sampling reproduces it exactly anywhere).
SceneLayer rampBackground(int width, int height, double disparity) {
  SceneLayer bg;
  bg.box = cv::Rect(0, 0, width, height);
  bg.mask = cv::Mat(height, width, CV_8UC1, cv::Scalar(255));
  bg.texture = cv::Mat(height, width, CV_8UC3, cv::Scalar(0, 0, 0));
  for (int y = 0; y < height; ++y)
    for (int x = 0; x < width; ++x) bg.texture.at<cv::Vec3b>(y, x) = cv::Vec3b(2 * x + 10, 7, 7);
  bg.plane.c = disparity;
  return bg;
}

TEST(SyntheticRender, FrontoParallelSquareMatchesHandComputedViews) {
  // 48x16 image; background d = 2 over x_left in [0, 60); a 10x8 square at x 20..29, y 4..11,
  // d = 10, colour (200, 100, 50).
  std::vector<SceneLayer> layers{rampBackground(60, 16, 2.0)};
  SceneLayer sq;
  sq.box = cv::Rect(20, 4, 10, 8);
  sq.mask = cv::Mat(8, 10, CV_8UC1, cv::Scalar(255));
  sq.texture = cv::Mat(8, 10, CV_8UC3, cv::Scalar(200, 100, 50));
  sq.plane.c = 10.0;
  layers.push_back(sq);
  const StereoSample s = renderScene(layers, cv::Size(48, 16));

  ASSERT_EQ(s.left.type(), CV_8UC3);
  ASSERT_EQ(s.disparity.type(), CV_32FC1);
  ASSERT_EQ(s.occlusion.type(), CV_8UC1);
  for (int y = 0; y < 16; ++y) {
    const bool square_row = y >= 4 && y < 12;
    for (int x = 0; x < 48; ++x) {
      const bool in_square = square_row && x >= 20 && x < 30;
      EXPECT_FLOAT_EQ(s.disparity.at<float>(y, x), in_square ? 10.0f : 2.0f);
      EXPECT_EQ(s.left.at<cv::Vec3b>(y, x)[0], in_square ? 200 : 2 * x + 10);
      // Right: the square shifts left by 10 (x_r 10..19); the background by 2 (x_left = x_r+2).
      const bool square_right = square_row && x >= 10 && x < 20;
      EXPECT_EQ(s.right.at<cv::Vec3b>(y, x)[0], square_right ? 200 : 2 * (x + 2) + 10)
          << y << "," << x;
      // Occluded: x - d < 0 (x = 0, 1), and the 10 - 2 = 8 background pixels x = 12..19 left
      // of the square, whose right position x - 2 = 10..17 the square covers.
      const bool occluded = x < 2 || (square_row && x >= 12 && x < 20);
      EXPECT_EQ(s.occlusion.at<uchar>(y, x), occluded ? 255 : 0) << y << "," << x;
    }
  }
}

TEST(SyntheticRender, SlantedPlaneIsSampledOnThePlane) {
  // Plane d = 0.2 x + 0.1 y + 3 over the whole 40x10 image; texture blue = 4 (x - 0) + 20 is
  // linear, so the right view at x_r must be 4 x_l + 20 with x_l = (x_r + 0.1 y + 3) / 0.8.
  SceneLayer l;
  l.box = cv::Rect(0, 0, 64, 10);
  l.mask = cv::Mat(10, 64, CV_8UC1, cv::Scalar(255));
  l.texture = cv::Mat(10, 64, CV_8UC3, cv::Scalar(0, 0, 0));
  for (int y = 0; y < 10; ++y)
    for (int x = 0; x < 58; ++x) l.texture.at<cv::Vec3b>(y, x)[0] = static_cast<uchar>(4 * x + 20);
  l.plane = {0.2, 0.1, 3.0};
  const StereoSample s = renderScene({l}, cv::Size(40, 10));
  for (int y = 0; y < 10; ++y) {
    for (int x = 0; x < 40; ++x) {
      const double d = 0.2 * x + 0.1 * y + 3.0;
      EXPECT_NEAR(s.disparity.at<float>(y, x), d, 1e-5);
      const double xl = (x + 0.1 * y + 3.0) / 0.8;
      EXPECT_NEAR(s.right.at<cv::Vec3b>(y, x)[0], 4.0 * xl + 20.0, 0.5 + 1e-9) << y << "," << x;
      EXPECT_EQ(s.occlusion.at<uchar>(y, x), x - d < 0 ? 255 : 0);
    }
  }
}

TEST(SyntheticRender, RejectsMalformedLayers) {
  SceneLayer l = rampBackground(20, 10, 1.0);
  l.mask = cv::Mat(9, 20, CV_8UC1, cv::Scalar(255));
  EXPECT_THROW(renderScene({l}, cv::Size(16, 10)), InputError);
  l = rampBackground(20, 10, 1.0);
  l.plane.a = 1.0;
  EXPECT_THROW(renderScene({l}, cv::Size(16, 10)), InputError);
  l = rampBackground(20, 10, 1.0);
  EXPECT_THROW(renderScene({l}, cv::Size(0, 10)), InputError);
}

// ---------------------------------------------------------------------------------------------
// Generated scenes
// ---------------------------------------------------------------------------------------------

// Pixels within `r` px (Chebyshev) of a GT discontinuity (|step| > 1 px to a 4-neighbour) or of
// an edge of the occlusion mask.
cv::Mat nearBoundaries(const StereoSample& s, int r) {
  const int W = s.disparity.cols, H = s.disparity.rows;
  cv::Mat edge = cv::Mat::zeros(H, W, CV_8UC1);
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x) {
      const float d = s.disparity.at<float>(y, x);
      const uchar o = s.occlusion.at<uchar>(y, x);
      bool e = false;
      if (x + 1 < W)
        e = e || std::abs(s.disparity.at<float>(y, x + 1) - d) > 1.0f ||
            s.occlusion.at<uchar>(y, x + 1) != o;
      if (y + 1 < H)
        e = e || std::abs(s.disparity.at<float>(y + 1, x) - d) > 1.0f ||
            s.occlusion.at<uchar>(y + 1, x) != o;
      if (e) edge.at<uchar>(y, x) = 255;
    }
  cv::dilate(edge, edge, cv::getStructuringElement(cv::MORPH_RECT, cv::Size(2 * r + 2, 2 * r + 2)));
  return edge;
}

// Mean |left - right sampled linearly at x - d + offset| (grey levels per channel) over the pixels
// that are visible, not `excluded`, and whose x - d + offset lies inside the right image.
double warpError(const StereoSample& s, const cv::Mat& excluded, double offset, long* count) {
  const int W = s.left.cols, H = s.left.rows;
  double sum = 0.0;
  long n = 0;
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x) {
      if (s.occlusion.at<uchar>(y, x) || excluded.at<uchar>(y, x)) continue;
      const double xr = x - s.disparity.at<float>(y, x) + offset;
      if (xr < 0.0 || xr > W - 1) continue;
      const int x0 = static_cast<int>(std::floor(xr));
      const int x1 = std::min(x0 + 1, W - 1);
      const double f = xr - x0;
      for (int c = 0; c < 3; ++c) {
        const double warped =
            (1.0 - f) * s.right.at<cv::Vec3b>(y, x0)[c] + f * s.right.at<cv::Vec3b>(y, x1)[c];
        sum += std::abs(warped - s.left.at<cv::Vec3b>(y, x)[c]);
        ++n;
      }
    }
  if (count) *count = n / 3;
  return n ? sum / n : 0.0;
}

TEST(SyntheticGenerator, RightViewWarpedWithGroundTruthMatchesLeft) {
  // Without augmentation the right view sampled linearly at x - d must reproduce the left view
  // on visible pixels. Excluded: pixels within 2 px of a GT discontinuity or occlusion-mask edge
  // (the two right pixels around x - d may belong to different surfaces there). What remains
  // differs only by re-interpolating the texture (both views sample the same piecewise-linear
  // texture exactly) and by rounding to 8 bits. Tolerances: pooled over 8 seeds the mean |diff|
  // is < 1.5 grey levels and < 0.5x the error of the same warp half a pixel off (GT is the best
  // alignment by far); every single seed stays < 8 levels (high-contrast edges re-interpolate
  // worst).
  const SyntheticGenerator gen(cleanOptions());
  double at_gt = 0.0, off_minus = 0.0, off_plus = 0.0;
  for (std::uint64_t seed = 0; seed < 8; ++seed) {
    const StereoSample s = gen.generate(seed);
    const cv::Mat boundary = nearBoundaries(s, 2);
    long n = 0;
    const double e = warpError(s, boundary, 0.0, &n);
    ASSERT_GT(n, s.left.total() / 4) << "seed " << seed << ": too few pixels tested";
    EXPECT_LT(e, 8.0) << "seed " << seed;
    at_gt += e;
    off_minus += warpError(s, boundary, -0.5, nullptr);
    off_plus += warpError(s, boundary, 0.5, nullptr);
  }
  EXPECT_LT(at_gt / 8, 1.5);
  EXPECT_LT(at_gt, 0.5 * std::min(off_minus, off_plus));
}

// The right view's disparity by forward splatting, an independent renderer: every mask pixel of
// every layer covers left x in [x - 0.5, x + 0.5], which lands on right x_r in
// [(x - 0.5)(1 - a) - (b y + c), (x + 0.5)(1 - a) - (b y + c)]; the nearest surface wins in bins
// of 1/kBins px.
constexpr int kBins = 16;
cv::Mat splatRightDisparity(const std::vector<SceneLayer>& layers, int W, int H) {
  cv::Mat z(H, W * kBins, CV_64FC1, cv::Scalar(-1e9));
  for (const SceneLayer& l : layers) {
    const double s1 = 1.0 - l.plane.a;
    for (int v = 0; v < l.box.height; ++v) {
      const int y = l.box.y + v;
      if (y < 0 || y >= H) continue;
      const double q = l.plane.b * y + l.plane.c;
      for (int u = 0; u < l.box.width; ++u) {
        if (!l.mask.at<uchar>(v, u)) continue;
        const int x = l.box.x + u;
        const double lo = (x - 0.5) * s1 - q, hi = (x + 0.5) * s1 - q;
        // bin j is centred on x_r = (j + 0.5) / kBins - 0.5
        const int j0 = std::max(0, static_cast<int>(std::ceil((lo + 0.5) * kBins - 0.5)));
        const int j1 =
            std::min(W * kBins - 1, static_cast<int>(std::floor((hi + 0.5) * kBins - 0.5)));
        for (int j = j0; j <= j1; ++j) {
          const double xr = (j + 0.5) / kBins - 0.5;
          const double d = (xr + q) / s1 - xr;
          double& cell = z.at<double>(y, j);
          cell = std::max(cell, d);
        }
      }
    }
  }
  return z;
}

TEST(SyntheticGenerator, OcclusionMaskMatchesIndependentChecks) {
  // Check 1, forward splatting (splatRightDisparity() on the scene description): left pixel x is
  // occluded when x - d is outside [0, W - 1] or a surface nearer by > 0.01 px is splatted at
  // x - d. Agreement must be exact except where x - d falls within a bin (1/16 px) of a surface
  // edge: at most 0.1% of the pixels.
  // Check 2, from the left GT alone, with p(x) = x - d(x) the right position (row-wise):
  //  * surely occluded: p < 0, or a left pixel x' nearer by > 0.3 px projects within 0.39 px of
  //    p(x) (a left pixel's surface covers +-0.5 (1 - slope) px around its projection and
  //    |slope| <= max_slant = 0.2, so it hides p(x)). The mask must contain all of them.
  //  * possibly occluded: p < 0, or some x' > x has p(x') <= p(x) + 0.6 (whatever hides p(x),
  //    or hides that in the left view, is seen at such an x'). Only checkable where no occluder
  //    can lie beyond the left image's right edge (p + max_disparity < W - 1); the mask may mark
  //    other pixels only where two planes meet within 0.1 px: at most 0.1% of the pixels.
  const SyntheticOptions o = cleanOptions();
  const SyntheticGenerator gen(o);
  const int W = o.width, H = o.height;
  for (std::uint64_t seed = 0; seed < 8; ++seed) {
    const StereoSample s = gen.generate(seed);
    const cv::Mat splat = splatRightDisparity(gen.scene(seed), W, H);
    long splat_mismatch = 0, missed = 0, unexplained = 0, marked = 0;
    for (int y = 0; y < H; ++y) {
      const float* d = s.disparity.ptr<float>(y);
      std::vector<double> p(static_cast<size_t>(W)), min_right(static_cast<size_t>(W + 1), 1e9);
      for (int x = 0; x < W; ++x) p[x] = x - static_cast<double>(d[x]);
      for (int x = W - 1; x >= 0; --x) min_right[x] = std::min(min_right[x + 1], p[x]);
      for (int x = 0; x < W; ++x) {
        const uchar v = s.occlusion.at<uchar>(y, x);
        ASSERT_TRUE(v == 0 || v == 255);
        const bool m = v == 255;
        marked += m;
        bool splat_occluded = p[x] < 0.0 || p[x] > W - 1;
        if (!splat_occluded) {
          const int j = std::min(W * kBins - 1, static_cast<int>((p[x] + 0.5) * kBins));
          splat_occluded = splat.at<double>(y, j) > d[x] + 0.01;
        }
        splat_mismatch += splat_occluded != m;

        bool sure = p[x] < 0.0;
        for (int x2 = x + 1; x2 < W && !sure; ++x2)
          sure = d[x2] > d[x] + 0.3f && std::abs(p[x2] - p[x]) <= 0.39;
        missed += sure && !m;
        const bool checkable = p[x] + o.max_disparity < W - 1;
        const bool possible = p[x] < 0.0 || min_right[x + 1] <= p[x] + 0.6;
        unexplained += checkable && m && !possible;
      }
    }
    EXPECT_LE(splat_mismatch, W * H / 1000) << "seed " << seed;
    EXPECT_EQ(missed, 0) << "seed " << seed;
    EXPECT_LE(unexplained, W * H / 1000) << "seed " << seed;
    EXPECT_GT(marked, W * H / 100) << "seed " << seed;
    EXPECT_LT(marked, W * H / 2) << "seed " << seed;
  }
}

TEST(SyntheticGenerator, SameSeedSameBytesOtherSeedsDiffer) {
  SyntheticOptions o = cleanOptions();
  o.photometric_augmentation = true;  // the augmentation must be deterministic too
  const SyntheticGenerator a(o), b(o);
  const StereoSample s1 = a.generate(42), s2 = b.generate(42), s3 = a.generate(43);
  EXPECT_TRUE(sameBytes(s1.left, s2.left));
  EXPECT_TRUE(sameBytes(s1.right, s2.right));
  EXPECT_TRUE(sameBytes(s1.disparity, s2.disparity));
  EXPECT_TRUE(sameBytes(s1.occlusion, s2.occlusion));
  EXPECT_FALSE(sameBytes(s1.left, s3.left));
  EXPECT_FALSE(sameBytes(s1.disparity, s3.disparity));
  // Neighbouring split seeds give unrelated scenes.
  EXPECT_FALSE(sameBytes(a.generate(splitSeed(Split::kVal, 42)).disparity, s1.disparity));
}

TEST(SyntheticGenerator, AugmentationChangesPhotometryOnly) {
  SyntheticOptions o = cleanOptions();
  const StereoSample plain = SyntheticGenerator(o).generate(5);
  o.photometric_augmentation = true;
  const StereoSample aug = SyntheticGenerator(o).generate(5);
  EXPECT_TRUE(sameBytes(plain.disparity, aug.disparity));
  EXPECT_TRUE(sameBytes(plain.occlusion, aug.occlusion));
  EXPECT_GT(cv::norm(plain.left, aug.left, cv::NORM_L1), 0.0);
  EXPECT_GT(cv::norm(plain.right, aug.right, cv::NORM_L1), 0.0);
}

TEST(SyntheticGenerator, DisparityDenseAndInsideRange) {
  for (const SyntheticOptions& o : {cleanOptions(160, 120, 48.0f), cleanOptions(64, 48, 12.0f),
                                    cleanOptions(256, 128, 96.0f)}) {
    const SyntheticGenerator gen(o);
    for (std::uint64_t seed : {0, 1, 2}) {
      const StereoSample s = gen.generate(seed);
      ASSERT_EQ(s.left.size(), cv::Size(o.width, o.height));
      ASSERT_EQ(s.right.size(), s.left.size());
      ASSERT_EQ(s.left.type(), CV_8UC3);
      ASSERT_EQ(s.right.type(), CV_8UC3);
      ASSERT_EQ(s.disparity.type(), CV_32FC1);
      ASSERT_EQ(s.occlusion.type(), CV_8UC1);
      ASSERT_TRUE(cv::checkRange(s.disparity));  // finite everywhere: dense
      double lo, hi;
      cv::minMaxLoc(s.disparity, &lo, &hi);
      EXPECT_GE(lo, 0.0);
      EXPECT_LT(hi, o.max_disparity);
      EXPECT_GT(hi - lo, 0.1 * o.max_disparity);  // objects stand out of the background
    }
  }
}

TEST(SyntheticGenerator, SlantedAndFrontoParallelPlanesOccur) {
  // From the GT: a fronto-parallel interior pixel has d equal to all 4 neighbours; a slanted
  // one has a constant non-zero step (same surface) left and right.
  const SyntheticGenerator gen(cleanOptions());
  long fronto = 0, slanted = 0, total = 0;
  int fronto_layers = 0, slanted_layers = 0;
  for (std::uint64_t seed : {0, 1, 2, 3, 4}) {
    const StereoSample s = gen.generate(seed);
    const cv::Mat& d = s.disparity;
    for (int y = 1; y + 1 < d.rows; ++y)
      for (int x = 1; x + 1 < d.cols; ++x) {
        const float c = d.at<float>(y, x), l = d.at<float>(y, x - 1), r = d.at<float>(y, x + 1);
        const float u = d.at<float>(y - 1, x), b = d.at<float>(y + 1, x);
        fronto += c == l && c == r && c == u && c == b;
        slanted += std::abs(r - c) > 1e-3f && std::abs(r - c) < 0.5f &&
                   std::abs((r - c) - (c - l)) < 1e-3f;
        ++total;
      }
    for (const SceneLayer& l : gen.scene(seed))
      (l.plane.frontoParallel() ? fronto_layers : slanted_layers)++;
  }
  EXPECT_GT(fronto, total / 20);
  EXPECT_GT(slanted, total / 20);
  EXPECT_GT(fronto_layers, 3);
  EXPECT_GT(slanted_layers, 3);
}

TEST(SyntheticGenerator, TexturelessAndTexturedRegionsExist) {
  // Local grey std over 7x7 windows: < 0.75 levels = texture-less, > 12 = strongly textured.
  const SyntheticGenerator gen(cleanOptions());
  long flat = 0, textured = 0, total = 0;
  for (std::uint64_t seed = 0; seed < 10; ++seed) {
    const StereoSample s = gen.generate(seed);
    cv::Mat g, mean, sq;
    cv::cvtColor(s.left, g, cv::COLOR_BGR2GRAY);
    g.convertTo(g, CV_64F);
    cv::blur(g, mean, cv::Size(7, 7));
    cv::blur(g.mul(g), sq, cv::Size(7, 7));
    for (int y = 3; y + 3 < g.rows; ++y)
      for (int x = 3; x + 3 < g.cols; ++x) {
        const double m = mean.at<double>(y, x);
        const double sd = std::sqrt(std::max(0.0, sq.at<double>(y, x) - m * m));
        flat += sd < 0.75;
        textured += sd > 12.0;
        ++total;
      }
  }
  EXPECT_GT(flat, total / 50);      // > 2% texture-less
  EXPECT_GT(textured, total / 10);  // > 10% strongly textured
}

// Per-channel mean and the largest per-channel std of a layer's texture (its whole box).
std::pair<cv::Scalar, double> textureStats(const SceneLayer& l) {
  cv::Scalar mean, sd;
  cv::meanStdDev(l.texture, mean, sd);
  return {mean, std::max({sd[0], sd[1], sd[2]})};
}

TEST(SyntheticGenerator, CamouflageScenesShareOneFlatColourAndKeepTheGeometry) {
  SyntheticOptions plain = cleanOptions();
  plain.textureless_probability = 0.0f;  // only camouflage makes flat layers here
  SyntheticOptions camo = plain;
  camo.camouflage_probability = 1.0f;
  const SyntheticGenerator gp(plain), gc(camo);
  long flat_plain = 0, flat_camo = 0, layers = 0;
  std::vector<cv::Scalar> scene_colours;
  for (std::uint64_t seed = 0; seed < 20; ++seed) {
    const auto lp = gp.scene(seed), lc = gc.scene(seed);
    ASSERT_EQ(lp.size(), lc.size()) << seed;
    std::vector<cv::Scalar> flats;
    for (size_t i = 0; i < lc.size(); ++i) {
      // Same geometry: camouflage draws from its own stream.
      EXPECT_EQ(lp[i].box, lc[i].box);
      EXPECT_TRUE(sameBytes(lp[i].mask, lc[i].mask));
      EXPECT_EQ(lp[i].plane.c, lc[i].plane.c);
      const auto [mean, sd] = textureStats(lc[i]);
      if (sd < 1.0) flats.push_back(mean);
      flat_plain += textureStats(lp[i]).second < 1.0;
    }
    flat_camo += static_cast<long>(flats.size());
    layers += static_cast<long>(lc.size());
    for (const cv::Scalar& m : flats)  // one colour per scene (the fine noise averages out)
      for (int c = 0; c < 3; ++c) EXPECT_NEAR(m[c], flats[0][c], 1.5) << "seed " << seed;
    if (!flats.empty()) scene_colours.push_back(flats[0]);
  }
  // About kCamouflageFlatShare of the layers are flat; without camouflage none are.
  EXPECT_GT(flat_camo, 0.35 * layers);
  EXPECT_LT(flat_camo, 0.65 * layers);
  EXPECT_LT(flat_plain, 0.05 * layers);
  // The colour changes from scene to scene.
  ASSERT_GE(scene_colours.size(), 10u);
  EXPECT_GT(
      cv::norm(scene_colours[0] - scene_colours[1]) + cv::norm(scene_colours[1] - scene_colours[2]),
      10.0);
}

TEST(SyntheticNaturalTextures, SkipsEvaluationDataAndTinyImages) {
  const fs::path dir = tempDir("textures");
  const cv::Mat photo(80, 100, CV_8UC3, cv::Scalar(10, 20, 30));
  for (const char* name : {"aloeL.jpg", "AloeGT.png", "my_aloe_copy.png", "keep.png", "keep2.jpg"})
    ASSERT_TRUE(cv::imwrite((dir / name).string(), photo));
  ASSERT_TRUE(cv::imwrite((dir / "tiny.png").string(), cv::Mat(32, 200, CV_8UC3, cv::Scalar(1))));
  fs::create_directories(dir / "sub");
  ASSERT_TRUE(cv::imwrite((dir / "sub" / "nested.png").string(), photo));
  const std::vector<std::string> files = naturalTextureFiles(dir.string());
  ASSERT_EQ(files.size(), 2u);
  EXPECT_EQ(fs::path(files[0]).filename(), "keep.png");
  EXPECT_EQ(fs::path(files[1]).filename(), "keep2.jpg");
  SyntheticOptions o = cleanOptions();
  o.natural_texture_dir = dir.string();
  EXPECT_EQ(SyntheticGenerator(o).naturalTextureCount(), 2u);
  o.natural_textures = false;
  EXPECT_EQ(SyntheticGenerator(o).naturalTextureCount(), 0u);
  o.natural_textures = true;
  o.natural_texture_dir = (dir / "missing").string();
  EXPECT_EQ(SyntheticGenerator(o).naturalTextureCount(), 0u);  // procedural only
  fs::remove_all(dir);
}

TEST(SyntheticNaturalTextures, GeneratorUsesThePhotoFolder) {
  EXPECT_EQ(SyntheticGenerator(cleanOptions()).naturalTextureCount(), 3u);
  SyntheticOptions o = cleanOptions();
  o.natural_texture_probability = 1.0f;
  o.textureless_probability = 0.0f;
  o.natural_textures = false;
  const StereoSample procedural = SyntheticGenerator(o).generate(3);
  o.natural_textures = true;
  const StereoSample photos = SyntheticGenerator(o).generate(3);
  EXPECT_TRUE(sameBytes(procedural.disparity, photos.disparity));  // same geometry
  EXPECT_FALSE(sameBytes(procedural.left, photos.left));           // other textures
}

// ---------------------------------------------------------------------------------------------
// make_synthetic
// ---------------------------------------------------------------------------------------------

int runTool(const std::string& args) {
  const std::string cmd =
      std::string(BAYES_STEREO_TOOL_DIR) + "/make_synthetic " + args + " >/dev/null 2>&1";
  const int status = std::system(cmd.c_str());
  return WIFEXITED(status) ? WEXITSTATUS(status) : -1;
}

TEST(SyntheticTool, WritesTheRequestedSamplesInTheSyntheticLayout) {
  ASSERT_TRUE(fs::exists(std::string(BAYES_STEREO_TOOL_DIR) + "/make_synthetic"))
      << "make_synthetic is not built";
  const fs::path dir = tempDir("tool");
  // Each run loads LibTorch with the core library (~1 s): one run, checking that the flags map
  // to the options and seeds (--first 3 --split val: samples 3 and 4 of the val range).
  ASSERT_EQ(runTool("--out " + dir.string() +
                    " --count 2 --first 3 --split val --width 64 --height 48 --max-disparity 16"
                    " --no-natural-textures"),
            0);
  const auto ds = openDataset("synthetic", dir.string());
  ASSERT_EQ(ds->size(), 2u);
  EXPECT_EQ(ds->name(0), "000003");
  EXPECT_EQ(ds->name(1), "000004");
  SyntheticOptions o;
  o.width = 64;
  o.height = 48;
  o.max_disparity = 16.0f;
  o.natural_textures = false;
  const StereoSample expected = SyntheticGenerator(o).generate(splitSeed(Split::kVal, 4));
  const DatasetSample got = ds->load(1);
  EXPECT_TRUE(sameBytes(got.left, expected.left));
  EXPECT_TRUE(sameBytes(got.right, expected.right));
  EXPECT_TRUE(sameBytes(got.disparity, expected.disparity));
  fs::remove_all(dir);
}

}  // namespace
}  // namespace bayes_stereo::core
