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
std::string str(T v) {
  std::ostringstream s;
  s << v;
  return s.str();
}

template <typename T>
void require(bool ok, const std::string& field, T value, const std::string& why) {
  if (!ok) throw ConfigError("SyntheticOptions." + field + " = " + str(value) + ": " + why);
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
// Renderer
// ---------------------------------------------------------------------------------------------

namespace {

// A nearer layer must beat the seen one by this much (px) to occlude it; only matters where two
// planes intersect.
constexpr double kOcclusionTolerance = 0.01;

// Linear coverage of a binary mask row at fractional column u (>= 0.5 = inside). Matches the
// right-view renderer exactly, which is what makes the occlusion mask consistent with it.
inline bool covered(const uchar* mrow, int w, double u, int& i0, double& f) {
  const double fl = std::floor(u);
  i0 = static_cast<int>(fl);
  f = u - fl;
  const double m0 = (i0 >= 0 && i0 < w && mrow[i0]) ? 1.0 : 0.0;
  const double m1 = (i0 + 1 >= 0 && i0 + 1 < w && mrow[i0 + 1]) ? 1.0 : 0.0;
  return (1.0 - f) * m0 + f * m1 >= 0.5;
}

// Right-view footprint of a layer on row y: x_r = x_l (1 - a) - (b y + c) for x_l in the box
// widened by the half pixel the linear coverage reaches.
inline void rightRange(const SceneLayer& l, int y, double& lo, double& hi) {
  const double s = 1.0 - l.plane.a;
  const double q = l.plane.b * y + l.plane.c;
  lo = (l.box.x - 0.5) * s - q;
  hi = (l.box.x + l.box.width - 0.5) * s - q;
}

// Throws InputError naming the layer whose box, mask, texture or plane cannot be rendered.
void checkLayers(const std::vector<SceneLayer>& layers, int W, int H) {
  if (W <= 0 || H <= 0)
    throw InputError("renderScene: invalid image size " + str(W) + "x" + str(H));
  for (size_t k = 0; k < layers.size(); ++k) {
    const SceneLayer& l = layers[k];
    const std::string who = "renderScene: layer " + std::to_string(k);
    if (l.box.width <= 0 || l.box.height <= 0) throw InputError(who + ": empty box");
    if (l.mask.type() != CV_8UC1 || l.mask.size() != l.box.size())
      throw InputError(who + ": mask must be CV_8UC1 of the box size " + str(l.box.size()) +
                       ", got " + cv::typeToString(l.mask.type()) + " " + str(l.mask.size()));
    if (l.texture.type() != CV_8UC3 || l.texture.size() != l.box.size())
      throw InputError(who + ": texture must be CV_8UC3 of the box size " + str(l.box.size()) +
                       ", got " + cv::typeToString(l.texture.type()) + " " + str(l.texture.size()));
    if (!(l.plane.a < 1.0) || !std::isfinite(l.plane.a) || !std::isfinite(l.plane.b) ||
        !std::isfinite(l.plane.c))
      throw InputError(who + ": plane (a = " + str(l.plane.a) + ", b = " + str(l.plane.b) +
                       ", c = " + str(l.plane.c) + ") must be finite with a < 1");
  }
}

}  // namespace

StereoSample renderScene(const std::vector<SceneLayer>& layers, cv::Size size) {
  const int W = size.width, H = size.height;
  checkLayers(layers, W, H);

  const double kNone = -std::numeric_limits<double>::infinity();
  StereoSample s;
  s.left = cv::Mat::zeros(H, W, CV_8UC3);
  s.right = cv::Mat::zeros(H, W, CV_8UC3);
  s.disparity = cv::Mat::zeros(H, W, CV_32FC1);
  s.occlusion = cv::Mat::zeros(H, W, CV_8UC1);
  cv::Mat zl(H, W, CV_64FC1, cv::Scalar(kNone));  // left z-buffer: disparity of the seen layer
  cv::Mat idl(H, W, CV_32SC1, cv::Scalar(-1));    // left: index of the seen layer
  cv::Mat zr(H, W, CV_64FC1, cv::Scalar(kNone));  // right z-buffer

  // Left view: the nearest covering layer at each pixel centre.
  for (size_t k = 0; k < layers.size(); ++k) {
    const SceneLayer& l = layers[k];
    const int x0 = std::max(0, l.box.x), x1 = std::min(W, l.box.x + l.box.width);
    const int y0 = std::max(0, l.box.y), y1 = std::min(H, l.box.y + l.box.height);
    for (int y = y0; y < y1; ++y) {
      const uchar* m = l.mask.ptr<uchar>(y - l.box.y);
      const cv::Vec3b* t = l.texture.ptr<cv::Vec3b>(y - l.box.y);
      double* z = zl.ptr<double>(y);
      int* id = idl.ptr<int>(y);
      cv::Vec3b* out = s.left.ptr<cv::Vec3b>(y);
      for (int x = x0; x < x1; ++x) {
        const int u = x - l.box.x;
        if (!m[u]) continue;
        const double d = l.plane.at(x, y);
        if (d > z[x]) {
          z[x] = d;
          id[x] = static_cast<int>(k);
          out[x] = t[u];
        }
      }
    }
  }

  // Right view: inverse-map each right pixel onto each layer's plane.
  for (const SceneLayer& l : layers) {
    const double s1 = 1.0 - l.plane.a;
    const int w = l.box.width;
    const int y0 = std::max(0, l.box.y), y1 = std::min(H, l.box.y + l.box.height);
    for (int y = y0; y < y1; ++y) {
      const uchar* m = l.mask.ptr<uchar>(y - l.box.y);
      const cv::Vec3b* t = l.texture.ptr<cv::Vec3b>(y - l.box.y);
      double* z = zr.ptr<double>(y);
      cv::Vec3b* out = s.right.ptr<cv::Vec3b>(y);
      double lo, hi;
      rightRange(l, y, lo, hi);
      const int xr0 = std::max(0, static_cast<int>(std::ceil(lo)));
      const int xr1 = std::min(W - 1, static_cast<int>(std::floor(hi)));
      const double q = l.plane.b * y + l.plane.c;
      for (int xr = xr0; xr <= xr1; ++xr) {
        const double xl = (xr + q) / s1;
        const double d = xl - xr;
        if (d <= z[xr]) continue;
        int i0;
        double f;
        if (!covered(m, w, xl - l.box.x, i0, f)) continue;
        const cv::Vec3b& t0 = t[std::clamp(i0, 0, w - 1)];
        const cv::Vec3b& t1 = t[std::clamp(i0 + 1, 0, w - 1)];
        for (int c = 0; c < 3; ++c)
          out[xr][c] = cv::saturate_cast<uchar>((1.0 - f) * t0[c] + f * t1[c]);
        z[xr] = d;
      }
    }
  }

  // Occlusion: is another, nearer layer in front of the seen surface at its right position?
  struct RowLayer {
    const SceneLayer* layer;
    double lo, hi;
  };
  std::vector<RowLayer> row_layers;
  for (int y = 0; y < H; ++y) {
    row_layers.clear();
    for (const SceneLayer& l : layers) {
      if (y < l.box.y || y >= l.box.y + l.box.height) continue;
      RowLayer r{&l, 0.0, 0.0};
      rightRange(l, y, r.lo, r.hi);
      row_layers.push_back(r);
    }
    const double* z = zl.ptr<double>(y);
    const int* id = idl.ptr<int>(y);
    float* disp = s.disparity.ptr<float>(y);
    uchar* occ = s.occlusion.ptr<uchar>(y);
    for (int x = 0; x < W; ++x) {
      const SceneLayer* seen = id[x] >= 0 ? &layers[static_cast<size_t>(id[x])] : nullptr;
      const double d = seen ? z[x] : 0.0;
      disp[x] = static_cast<float>(d);
      const double xr = x - d;
      if (xr < 0.0 || xr > W - 1) {
        occ[x] = 255;
        continue;
      }
      for (const RowLayer& r : row_layers) {
        if (r.layer == seen || xr < r.lo || xr > r.hi) continue;
        const DisparityPlane& p = r.layer->plane;
        const double xl = (xr + p.b * y + p.c) / (1.0 - p.a);
        if (xl - xr <= d + kOcclusionTolerance) continue;
        int i0;
        double f;
        if (covered(r.layer->mask.ptr<uchar>(y - r.layer->box.y), r.layer->box.width,
                    xl - r.layer->box.x, i0, f)) {
          occ[x] = 255;
          break;
        }
      }
    }
  }
  return s;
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

using Rng = std::mt19937_64;

// Decorrelates neighbouring seeds before they seed the Mersenne twister.
std::uint64_t splitmix64(std::uint64_t x) {
  x += 0x9E3779B97F4A7C15ULL;
  x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ULL;
  x = (x ^ (x >> 27)) * 0x94D049BB133111EBULL;
  return x ^ (x >> 31);
}

// Own distributions: the std:: ones are implementation-defined, these give the same scenes with
// every standard library.
double uniform(Rng& rng, double lo, double hi) {
  return lo + (hi - lo) * static_cast<double>(rng() >> 11) * 0x1.0p-53;
}
int uniformInt(Rng& rng, int lo, int hi) {  // [lo, hi]
  return lo + static_cast<int>(rng() % static_cast<std::uint64_t>(hi - lo + 1));
}
double logUniform(Rng& rng, double lo, double hi) {
  return std::exp(uniform(rng, std::log(lo), std::log(hi)));
}
bool chance(Rng& rng, double p) { return uniform(rng, 0.0, 1.0) < p; }

cv::Vec3d randomColour(Rng& rng) {
  return {uniform(rng, 10, 245), uniform(rng, 10, 245), uniform(rng, 10, 245)};
}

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

// Maps t in [0, 1] (CV_32FC1) linearly between two colours.
cv::Mat blend(const cv::Mat& t, const cv::Vec3d& c0, const cv::Vec3d& c1) {
  cv::Mat out(t.size(), CV_8UC3);
  for (int y = 0; y < t.rows; ++y) {
    const float* tr = t.ptr<float>(y);
    cv::Vec3b* o = out.ptr<cv::Vec3b>(y);
    for (int x = 0; x < t.cols; ++x)
      for (int c = 0; c < 3; ++c)
        o[x][c] = cv::saturate_cast<uchar>(c0[c] + (c1[c] - c0[c]) * tr[x]);
  }
  return out;
}

void normalise01(cv::Mat& t) {
  double lo, hi;
  cv::minMaxLoc(t, &lo, &hi);
  if (hi - lo < 1e-9) {
    t.setTo(0.5);
    return;
  }
  t = (t - lo) / (hi - lo);
}

// Multi-scale value noise, one channel, normalised to [0, 1].
cv::Mat valueNoise(Rng& rng, cv::Size size) {
  cv::Mat acc = cv::Mat::zeros(size, CV_32FC1);
  const double finest = uniform(rng, 4.0, 10.0);  // px per lattice cell at the finest octave
  const double beta = uniform(rng, 0.3, 1.2);     // coarse octaves weigh cell^beta
  const int longest = std::max(size.width, size.height);
  cv::Mat up;
  for (double cell = finest; cell <= std::max(finest, 0.5 * longest); cell *= 2.0) {
    const int gw = static_cast<int>(std::ceil(size.width / cell)) + 2;
    const int gh = static_cast<int>(std::ceil(size.height / cell)) + 2;
    cv::Mat grid(gh, gw, CV_32FC1);
    for (int i = 0; i < gh; ++i)
      for (int j = 0; j < gw; ++j) grid.at<float>(i, j) = static_cast<float>(uniform(rng, -1, 1));
    cv::resize(grid, up, cv::Size(static_cast<int>(gw * cell), static_cast<int>(gh * cell)), 0, 0,
               cv::INTER_CUBIC);
    const int ox = uniformInt(rng, 0, up.cols - size.width);
    const int oy = uniformInt(rng, 0, up.rows - size.height);
    cv::scaleAdd(up(cv::Rect(ox, oy, size.width, size.height)), std::pow(cell, beta), acc, acc);
  }
  normalise01(acc);
  return acc;
}

// t = 0.5 + 0.5 tanh(k f) / tanh(k): sharp (large k) to soft (small k) transitions of f in [-1,1].
cv::Mat periodic(Rng& rng, cv::Size size, bool checks) {
  const double period = logUniform(rng, checks ? 8.0 : 6.0, 48.0);  // px
  const double theta = uniform(rng, 0.0, CV_PI);
  const double phase = uniform(rng, 0.0, 2.0 * CV_PI);
  const double k = logUniform(rng, 0.5, 8.0);
  const double ct = std::cos(theta), st = std::sin(theta), w = 2.0 * CV_PI / period;
  const double norm = 0.5 / std::tanh(k);
  cv::Mat t(size, CV_32FC1);
  for (int y = 0; y < size.height; ++y) {
    float* row = t.ptr<float>(y);
    for (int x = 0; x < size.width; ++x) {
      const double u = x * ct + y * st, v = -x * st + y * ct;
      const double f =
          checks ? std::sin(0.5 * w * u + phase) * std::sin(0.5 * w * v) : std::sin(w * u + phase);
      row[x] = static_cast<float>(0.5 + norm * std::tanh(k * f));
    }
  }
  return t;
}

cv::Mat linearGradient(Rng& rng, cv::Size size) {
  const double theta = uniform(rng, 0.0, 2.0 * CV_PI);
  const double ct = std::cos(theta), st = std::sin(theta);
  cv::Mat t(size, CV_32FC1);
  for (int y = 0; y < size.height; ++y) {
    float* row = t.ptr<float>(y);
    for (int x = 0; x < size.width; ++x) row[x] = static_cast<float>(x * ct + y * st);
  }
  normalise01(t);
  return t;
}

// Adds uniform noise of +-amp grey levels (keeps flat regions from being perfectly constant).
void addFineNoise(Rng& rng, cv::Mat& img, double amp) {
  if (amp <= 0.0) return;
  for (int y = 0; y < img.rows; ++y) {
    cv::Vec3b* row = img.ptr<cv::Vec3b>(y);
    for (int x = 0; x < img.cols; ++x)
      for (int c = 0; c < 3; ++c)
        row[x][c] = cv::saturate_cast<uchar>(row[x][c] + uniform(rng, -amp, amp));
  }
}

cv::Mat naturalCrop(Rng& rng, const cv::Mat& img, cv::Size size) {
  const double scale = logUniform(rng, 1.0, 3.0);  // output px per photo px: upsample
  const int cw = std::clamp(static_cast<int>(std::lround(size.width / scale)), 4, img.cols);
  const int ch = std::clamp(static_cast<int>(std::lround(size.height / scale)), 4, img.rows);
  const int x0 = uniformInt(rng, 0, img.cols - cw), y0 = uniformInt(rng, 0, img.rows - ch);
  cv::Mat out;
  const bool shrink = cw > size.width && ch > size.height;
  cv::resize(img(cv::Rect(x0, y0, cw, ch)), out, size, 0, 0,
             shrink ? cv::INTER_AREA : cv::INTER_LINEAR);
  const int flip = uniformInt(rng, -1, 2);  // -1 both, 0 vertical, 1 horizontal, 2 none
  if (flip != 2) cv::flip(out, out, flip);
  return out;
}

cv::Mat flatTexture(Rng& rng, cv::Size size, const cv::Vec3d& colour) {
  cv::Mat flat(size, CV_8UC3, cv::Scalar(colour));
  addFineNoise(rng, flat, uniform(rng, 0.0, 0.7));
  return flat;
}

// flat_colour: a flat texture of that colour (a camouflage layer) instead of a random texture.
cv::Mat makeTextureUnfiltered(Rng& rng, cv::Size size, const SyntheticOptions& o,
                              const std::vector<cv::Mat>* photos, const cv::Vec3d* flat_colour) {
  if (flat_colour) return flatTexture(rng, size, *flat_colour);
  if (chance(rng, o.textureless_probability)) return flatTexture(rng, size, randomColour(rng));
  if (photos && !photos->empty() && chance(rng, o.natural_texture_probability)) {
    const auto& img =
        (*photos)[static_cast<size_t>(uniformInt(rng, 0, static_cast<int>(photos->size()) - 1))];
    return naturalCrop(rng, img, size);
  }
  const cv::Vec3d c0 = randomColour(rng), c1 = randomColour(rng);
  switch (uniformInt(rng, 0, 4)) {
    case 0:  // grey noise between two colours
      return blend(valueNoise(rng, size), c0, c1);
    case 1: {  // independent noise per channel
      std::vector<cv::Mat> ch(3);
      for (int c = 0; c < 3; ++c) {
        ch[c] = valueNoise(rng, size);
        const double lo = uniform(rng, 0, 128), hi = uniform(rng, 128, 255);
        ch[c].convertTo(ch[c], CV_8U, hi - lo, lo);
      }
      cv::Mat out;
      cv::merge(ch, out);
      return out;
    }
    case 2:
      return blend(periodic(rng, size, false), c0, c1);
    case 3:
      return blend(periodic(rng, size, true), c0, c1);
    default: {  // smooth gradient: weak texture
      cv::Mat g = blend(linearGradient(rng, size), c0, c1);
      addFineNoise(rng, g, uniform(rng, 0.0, 2.0));
      return g;
    }
  }
}

// Both views sample the texture as a piecewise-linear function: at pixel centres in the left view,
// at sub-pixel positions in the right. Energy near the Nyquist rate (pixel noise in photos, the
// finest stripes) would make the two views differ in sharpness depending on the sub-pixel phase,
// which a camera does not do; a slight blur band-limits every texture first.
constexpr double kTextureBlurSigma = 0.7;  // px

cv::Mat makeTexture(Rng& rng, cv::Size size, const SyntheticOptions& o,
                    const std::vector<cv::Mat>* photos, const cv::Vec3d* flat_colour) {
  cv::Mat t = makeTextureUnfiltered(rng, size, o, photos, flat_colour);
  cv::GaussianBlur(t, t, cv::Size(0, 0), kTextureBlurSigma, kTextureBlurSigma, cv::BORDER_REFLECT);
  return t;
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
