#include "bayes_stereo/lab/synthetic_generator.hpp"

#include <algorithm>
#include <cctype>
#include <cmath>
#include <filesystem>
#include <limits>
#include <map>
#include <mutex>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <random>
#include <sstream>

#include "bayes_stereo/runtime/error.hpp"
#include "synthetic_textures.hpp"
#include "to_text.hpp"

namespace bayes_stereo::core {

namespace fs = std::filesystem;

// ---------------------------------------------------------------------------------------------
// Splits
// ---------------------------------------------------------------------------------------------

std::uint64_t splitSeed(Split split, std::uint64_t index) {
  if (index >= kSplitSeedRange)
    throw ConfigError("splitSeed: index " + std::to_string(index) + " of split '" +
                      splitName(split) + "' must be < " + std::to_string(kSplitSeedRange));
  switch (split) {
    case Split::kTrain:
      return index;
    case Split::kVal:
      return kSplitSeedRange + index;
    case Split::kTest:
      return 2 * kSplitSeedRange + index;
  }
  throw ConfigError("splitSeed: invalid split value " + std::to_string(static_cast<int>(split)));
}

std::string splitName(Split split) {
  switch (split) {
    case Split::kTrain:
      return "train";
    case Split::kVal:
      return "val";
    case Split::kTest:
      return "test";
  }
  return "unknown";
}

Split parseSplit(const std::string& name) {
  if (name == "train") return Split::kTrain;
  if (name == "val") return Split::kVal;
  if (name == "test") return Split::kTest;
  throw ConfigError("unknown split '" + name + "' (expected train, val or test)");
}

// ---------------------------------------------------------------------------------------------
// Options
// ---------------------------------------------------------------------------------------------

namespace {

template <typename T>
void require(bool ok, const std::string& field, T value, const std::string& why) {
  if (!ok) throw ConfigError("SyntheticOptions." + field + " = " + toText(value) + ": " + why);
}

void requireProbability(float p, const std::string& field) {
  require(p >= 0.0f && p <= 1.0f, field, p, "must be in [0, 1]");
}

}  // namespace

void SyntheticOptions::validate() const {
  require(width >= 16 && width <= 8192, "width", width, "must be in [16, 8192]");
  require(height >= 16 && height <= 8192, "height", height, "must be in [16, 8192]");
  require(max_disparity >= 1.0f && max_disparity <= static_cast<float>(width), "max_disparity",
          max_disparity, "must be in [1, width]");
  require(min_objects >= 0 && min_objects <= 256, "min_objects", min_objects,
          "must be in [0, 256]");
  require(max_objects >= min_objects && max_objects <= 256, "max_objects", max_objects,
          "must be in [min_objects, 256]");
  require(min_object_size > 0.0f && min_object_size <= 2.0f, "min_object_size", min_object_size,
          "must be in (0, 2]");
  require(max_object_size >= min_object_size && max_object_size <= 2.0f, "max_object_size",
          max_object_size, "must be in [min_object_size, 2]");
  requireProbability(slanted_probability, "slanted_probability");
  require(max_slant >= 0.0f && max_slant < 0.9f, "max_slant", max_slant, "must be in [0, 0.9)");
  requireProbability(textureless_probability, "textureless_probability");
  requireProbability(camouflage_probability, "camouflage_probability");
  requireProbability(natural_texture_probability, "natural_texture_probability");
  require(brightness >= 0.0f && brightness <= 1.0f, "brightness", brightness, "must be in [0, 1]");
  require(contrast >= 0.0f && contrast < 1.0f, "contrast", contrast, "must be in [0, 1)");
  require(gamma >= 0.0f && gamma <= 4.0f, "gamma", gamma, "must be in [0, 4]");
  require(noise_sigma >= 0.0f && noise_sigma <= 64.0f, "noise_sigma", noise_sigma,
          "must be in [0, 64] grey levels");
  require(stereo_difference >= 0.0f && stereo_difference <= 0.5f, "stereo_difference",
          stereo_difference, "must be in [0, 0.5]");
}

// ---------------------------------------------------------------------------------------------
// Natural textures
// ---------------------------------------------------------------------------------------------

namespace {

constexpr int kMinTextureSide = 64;    // px: smaller photos are icons, not textures
constexpr int kMaxTextureSide = 1024;  // px: larger photos are downscaled once at load

struct TextureSet {
  std::vector<std::string> files;
  std::vector<cv::Mat> images;  // CV_8UC3
};

std::string lower(std::string s) {
  for (char& c : s) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return s;
}

std::shared_ptr<const TextureSet> loadTextureSet(const std::string& dir) {
  auto set = std::make_shared<TextureSet>();
  std::error_code ec;
  if (!fs::is_directory(dir, ec)) return set;
  std::vector<fs::path> paths;
  for (const auto& e : fs::directory_iterator(dir, ec)) {
    if (!e.is_regular_file(ec)) continue;
    const std::string ext = lower(e.path().extension().string());
    const std::string name = lower(e.path().filename().string());
    if (ext != ".jpg" && ext != ".jpeg" && ext != ".png") continue;
    if (name.find("aloe") != std::string::npos) continue;  // Middlebury evaluation data
    paths.push_back(e.path());
  }
  std::sort(paths.begin(), paths.end());
  // Decoding dominates (~1 s for OpenCV's samples): spread it over the cores; the result is kept
  // in path order, so it does not depend on the scheduling.
  std::vector<cv::Mat> images(paths.size());
  cv::parallel_for_(cv::Range(0, static_cast<int>(paths.size())), [&](const cv::Range& r) {
    for (int i = r.start; i < r.end; ++i) {
      cv::Mat img = cv::imread(paths[static_cast<size_t>(i)].string(), cv::IMREAD_COLOR);
      if (img.empty() || img.cols < kMinTextureSide || img.rows < kMinTextureSide) continue;
      const int side = std::max(img.cols, img.rows);
      if (side > kMaxTextureSide) {
        const double k = static_cast<double>(kMaxTextureSide) / side;
        cv::resize(img, img, cv::Size(), k, k, cv::INTER_AREA);
      }
      images[static_cast<size_t>(i)] = img;
    }
  });
  for (size_t i = 0; i < paths.size(); ++i) {
    if (images[i].empty()) continue;
    set->files.push_back(paths[i].string());
    set->images.push_back(images[i]);
  }
  return set;
}

// Decoding ~90 photos takes a while: do it once per process and folder.
std::shared_ptr<const TextureSet> textureSet(const std::string& dir) {
  static std::mutex mutex;
  static std::map<std::string, std::shared_ptr<const TextureSet>> cache;
  std::lock_guard<std::mutex> lock(mutex);
  auto it = cache.find(dir);
  if (it != cache.end()) return it->second;
  auto set = loadTextureSet(dir);
  cache.emplace(dir, set);
  return set;
}

}  // namespace

std::vector<std::string> naturalTextureFiles(const std::string& dir) {
  return textureSet(dir)->files;
}

// ---------------------------------------------------------------------------------------------
// Scene generation
// ---------------------------------------------------------------------------------------------

namespace {

using synthetic::chance;
using synthetic::logUniform;
using synthetic::makeTexture;
using synthetic::randomColour;
using synthetic::Rng;
using synthetic::splitmix64;
using synthetic::uniform;
using synthetic::uniformInt;

// A plane whose disparity over `box` (plus the half pixel the renderer samples beyond it) stays
// in [dmin, dmax].
DisparityPlane makePlane(Rng& rng, const cv::Rect& box, double dmin, double dmax, bool slanted,
                         double max_slant) {
  DisparityPlane p;
  dmax = std::max(dmax, dmin);
  if (!slanted || max_slant <= 0.0 || dmax - dmin < 1e-3) {
    p.c = uniform(rng, dmin, dmax);
    return p;
  }
  p.a = uniform(rng, -max_slant, max_slant);
  p.b = uniform(rng, -max_slant, max_slant);
  const double hw = 0.5 * box.width + 0.5, hh = 0.5 * box.height + 0.5;
  double r = std::abs(p.a) * hw + std::abs(p.b) * hh;
  const double span = dmax - dmin;
  if (2.0 * r > span) {
    const double k = 0.999 * span / (2.0 * r);
    p.a *= k;
    p.b *= k;
    r *= k;
  }
  const double cx = box.x + 0.5 * (box.width - 1), cy = box.y + 0.5 * (box.height - 1);
  const double dc = uniform(rng, dmin + r, dmax - r);
  p.c = dc - p.a * cx - p.b * cy;
  return p;
}

double planeMax(const DisparityPlane& p, const cv::Rect& box) {
  const double x0 = box.x, x1 = box.x + box.width - 1, y0 = box.y, y1 = box.y + box.height - 1;
  return std::max({p.at(x0, y0), p.at(x1, y0), p.at(x0, y1), p.at(x1, y1)});
}
// Outline of a random shape around (cx, cy) with extent ~r (px), in 1/16 px fixed point.
constexpr int kShift = 4;
std::vector<std::vector<cv::Point>> shapeOutline(Rng& rng, double cx, double cy, double r,
                                                 int& type) {
  std::vector<cv::Point2d> pts;
  std::vector<std::vector<cv::Point2d>> holes;
  type = uniformInt(rng, 0, 4);
  const double rot = uniform(rng, 0.0, 2.0 * CV_PI);
  const double aspect = type == 4 ? logUniform(rng, 3.0, 10.0) : logUniform(rng, 1.0, 2.5);
  auto place = [&](double px, double py) {  // stretch x by aspect, rotate, translate
    px *= std::sqrt(aspect);
    py /= std::sqrt(aspect);
    return cv::Point2d(cx + px * std::cos(rot) - py * std::sin(rot),
                       cy + px * std::sin(rot) + py * std::cos(rot));
  };
  const int n = 48;
  switch (type) {
    case 0:    // ellipse
    case 1: {  // ring (ellipse with an elliptic hole)
      for (int i = 0; i < n; ++i) {
        const double t = 2.0 * CV_PI * i / n;
        pts.push_back(place(r * std::cos(t), r * std::sin(t)));
      }
      if (type == 1) {
        const double k = uniform(rng, 0.3, 0.7);
        std::vector<cv::Point2d> hole;
        for (int i = 0; i < n; ++i) {
          const double t = 2.0 * CV_PI * i / n;
          hole.push_back(place(k * r * std::cos(t), k * r * std::sin(t)));
        }
        holes.push_back(hole);
      }
      break;
    }
    case 2: {  // star-shaped polygon
      const int k = uniformInt(rng, 3, 10);
      std::vector<double> angles(static_cast<size_t>(k));
      for (double& a : angles) a = uniform(rng, 0.0, 2.0 * CV_PI);
      std::sort(angles.begin(), angles.end());
      for (double a : angles) {
        const double rr = r * uniform(rng, 0.35, 1.0);
        pts.push_back(place(rr * std::cos(a), rr * std::sin(a)));
      }
      break;
    }
    case 3: {  // blob: radius with a few random harmonics
      double amp[4], ph[4];
      for (int j = 0; j < 4; ++j) {
        amp[j] = uniform(rng, 0.0, 0.25);
        ph[j] = uniform(rng, 0.0, 2.0 * CV_PI);
      }
      for (int i = 0; i < n; ++i) {
        const double t = 2.0 * CV_PI * i / n;
        double rr = 1.0;
        for (int j = 0; j < 4; ++j) rr += amp[j] * std::cos((j + 2) * t + ph[j]);
        pts.push_back(place(r * rr * std::cos(t), r * rr * std::sin(t)));
      }
      break;
    }
    default: {  // bar: thin rotated rectangle
      const double corners[4][2] = {{-r, -r}, {r, -r}, {r, r}, {-r, r}};
      for (const auto& c : corners) pts.push_back(place(c[0], c[1] * 0.5));
      break;
    }
  }
  auto fixed = [](const std::vector<cv::Point2d>& v) {
    std::vector<cv::Point> out;
    for (const auto& p : v)
      out.emplace_back(static_cast<int>(std::lround(p.x * (1 << kShift))),
                       static_cast<int>(std::lround(p.y * (1 << kShift))));
    return out;
  };
  std::vector<std::vector<cv::Point>> out{fixed(pts)};
  for (const auto& h : holes) out.push_back(fixed(h));
  return out;
}

}  // namespace

SyntheticGenerator::SyntheticGenerator(SyntheticOptions options) : options_(std::move(options)) {
  options_.validate();
  if (options_.natural_textures) {
    auto set = textureSet(options_.natural_texture_dir);
    if (!set->images.empty())
      textures_ = std::shared_ptr<const std::vector<cv::Mat>>(set, &set->images);
  }
}

std::vector<SceneLayer> SyntheticGenerator::scene(std::uint64_t seed) const {
  const SyntheticOptions& o = options_;
  Rng rng(splitmix64(seed));
  const int W = o.width, H = o.height;
  const double D = o.max_disparity;
  const double cap = D * (1.0 - 1e-4);  // disparities stay strictly below D, also as float
  // The right camera sees left x in [x_r, x_r + d]: the scene extends D px past the left image.
  const int Wc = W + static_cast<int>(std::ceil(D)) + 2;
  const std::vector<cv::Mat>* photos = textures_ ? textures_.get() : nullptr;
  std::vector<SceneLayer> layers;
  // Camouflage draws from its own stream too, so that scenes stay the same bit for bit at
  // camouflage_probability 0 (chance(_, 0) is never true).
  Rng camo(splitmix64(seed ^ 0xC4A0F1A6EULL));
  const bool camouflage = chance(camo, o.camouflage_probability);
  const cv::Vec3d camo_colour = camouflage ? randomColour(camo) : cv::Vec3d();
  auto flatColour = [&]() -> const cv::Vec3d* {
    return camouflage && chance(camo, kCamouflageFlatShare) ? &camo_colour : nullptr;
  };

  // Background: far and covering everything either camera sees.
  SceneLayer bg;
  bg.box = cv::Rect(0, 0, Wc, H);
  bg.mask = cv::Mat(H, Wc, CV_8UC1, cv::Scalar(255));
  {
    const double lo = uniform(rng, 0.0, 0.1 * D);
    const double hi = std::min(cap, lo + uniform(rng, 0.02, 0.25) * D);
    bg.plane = makePlane(rng, bg.box, lo, hi, chance(rng, o.slanted_probability), o.max_slant);
  }
  // Textures draw from their own streams, so the geometry of a seed does not depend on the
  // texture options (photos or not, how many random numbers a texture takes).
  Rng bg_tex(splitmix64(rng()));
  bg.texture = makeTexture(bg_tex, bg.box.size(), o, photos, flatColour());
  const double bg_max = planeMax(bg.plane, bg.box);
  layers.push_back(std::move(bg));

  // Flying objects, each on its own plane in front of the background.
  const int n = uniformInt(rng, o.min_objects, o.max_objects);
  const double side = std::min(W, H);
  const cv::Rect canvas(-2, -2, Wc + 4, H + 4);
  for (int i = 0; i < n; ++i) {
    const double r = 0.5 * side * logUniform(rng, o.min_object_size, o.max_object_size);
    const double cx = uniform(rng, -0.1 * W, 1.1 * W), cy = uniform(rng, -0.1 * H, 1.1 * H);
    int type;
    const auto outline = shapeOutline(rng, cx, cy, r, type);
    const cv::Rect fixed_box = cv::boundingRect(outline[0]);
    const double k = 1.0 / (1 << kShift);
    const int bx0 = static_cast<int>(std::floor(fixed_box.x * k)) - 2;
    const int by0 = static_cast<int>(std::floor(fixed_box.y * k)) - 2;
    const int bx1 = static_cast<int>(std::ceil((fixed_box.x + fixed_box.width) * k)) + 2;
    const int by1 = static_cast<int>(std::ceil((fixed_box.y + fixed_box.height) * k)) + 2;
    const cv::Rect box = cv::Rect(bx0, by0, bx1 - bx0, by1 - by0) & canvas;
    const bool slanted = chance(rng, o.slanted_probability);
    const double dmin = std::min(bg_max + 0.5, 0.5 * (bg_max + cap));
    SceneLayer l;
    l.plane = makePlane(rng, box.area() > 0 ? box : cv::Rect(0, 0, 1, 1), dmin, cap, slanted,
                        o.max_slant);
    if (box.area() <= 0) continue;
    l.box = box;
    l.mask = cv::Mat::zeros(box.size(), CV_8UC1);
    std::vector<std::vector<cv::Point>> local = outline;
    const cv::Point off(box.x * (1 << kShift), box.y * (1 << kShift));
    for (auto& poly : local)
      for (auto& p : poly) p -= off;
    cv::fillPoly(l.mask, std::vector<std::vector<cv::Point>>{local[0]}, cv::Scalar(255), cv::LINE_8,
                 kShift);
    for (size_t h = 1; h < local.size(); ++h)
      cv::fillPoly(l.mask, std::vector<std::vector<cv::Point>>{local[h]}, cv::Scalar(0), cv::LINE_8,
                   kShift);
    Rng tex(splitmix64(rng()));
    l.texture = makeTexture(tex, box.size(), o, photos, flatColour());
    if (cv::countNonZero(l.mask) == 0) continue;
    layers.push_back(std::move(l));
  }
  return layers;
}

StereoSample SyntheticGenerator::generate(std::uint64_t seed) const {
  StereoSample s = renderScene(scene(seed), cv::Size(options_.width, options_.height));
  if (!options_.photometric_augmentation) return s;

  // Own stream, so that scene(seed) stays the scene of generate(seed).
  Rng rng(splitmix64(seed ^ 0x5DEECE66DULL) + 1);
  const SyntheticOptions& o = options_;
  const double contrast = uniform(rng, 1.0 - o.contrast, 1.0 + o.contrast);
  const double brightness = uniform(rng, -o.brightness, o.brightness) * 255.0;
  const double lg = std::log1p(o.gamma);
  const double gamma = std::exp(uniform(rng, -lg, lg));
  for (cv::Mat* view : {&s.left, &s.right}) {
    cv::Mat lut(1, 256, CV_8UC3);
    for (int c = 0; c < 3; ++c) {
      const double gain = 1.0 + uniform(rng, -o.stereo_difference, o.stereo_difference);
      const double offset = uniform(rng, -o.stereo_difference, o.stereo_difference) * 128.0;
      for (int i = 0; i < 256; ++i) {
        double v = ((contrast * (i - 128.0) + 128.0 + brightness) * gain + offset) / 255.0;
        v = 255.0 * std::pow(std::clamp(v, 0.0, 1.0), gamma);
        lut.at<cv::Vec3b>(0, i)[c] = cv::saturate_cast<uchar>(v);
      }
    }
    cv::LUT(*view, lut, *view);
    const double sigma = uniform(rng, 0.0, o.noise_sigma);
    if (sigma > 0.0) {
      cv::Mat noise(view->size(), CV_16SC3);
      cv::RNG cv_rng(rng());
      cv_rng.fill(noise, cv::RNG::NORMAL, 0.0, sigma);
      cv::Mat wide;
      view->convertTo(wide, CV_16SC3);
      wide += noise;
      wide.convertTo(*view, CV_8UC3);
    }
  }
  return s;
}

}  // namespace bayes_stereo::core
