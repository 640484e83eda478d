#include "bayes_stereo/lab/scene_renderer.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <sstream>
#include <string>

#include "bayes_stereo/runtime/error.hpp"
#include "to_text.hpp"

namespace bayes_stereo::core {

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
    throw InputError("renderScene: invalid image size " + toText(W) + "x" + toText(H));
  for (size_t k = 0; k < layers.size(); ++k) {
    const SceneLayer& l = layers[k];
    const std::string who = "renderScene: layer " + std::to_string(k);
    if (l.box.width <= 0 || l.box.height <= 0) throw InputError(who + ": empty box");
    if (l.mask.type() != CV_8UC1 || l.mask.size() != l.box.size())
      throw InputError(who + ": mask must be CV_8UC1 of the box size " + toText(l.box.size()) +
                       ", got " + cv::typeToString(l.mask.type()) + " " + toText(l.mask.size()));
    if (l.texture.type() != CV_8UC3 || l.texture.size() != l.box.size())
      throw InputError(who + ": texture must be CV_8UC3 of the box size " + toText(l.box.size()) +
                       ", got " + cv::typeToString(l.texture.type()) + " " +
                       toText(l.texture.size()));
    if (!(l.plane.a < 1.0) || !std::isfinite(l.plane.a) || !std::isfinite(l.plane.b) ||
        !std::isfinite(l.plane.c))
      throw InputError(who + ": plane (a = " + toText(l.plane.a) + ", b = " + toText(l.plane.b) +
                       ", c = " + toText(l.plane.c) + ") must be finite with a < 1");
  }
}

// The left view into s.left: the nearest covering layer at each pixel centre. zl: its
// disparity (the z-buffer), idl: its index (-1: none).
void renderLeftView(const std::vector<SceneLayer>& layers, StereoSample& s, cv::Mat& zl,
                    cv::Mat& idl) {
  const int W = s.left.cols, H = s.left.rows;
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
}

// The right view into s.right: each right pixel inverse-mapped onto each layer's plane, the
// nearest covering one kept (zr: the right z-buffer).
void renderRightView(const std::vector<SceneLayer>& layers, StereoSample& s, cv::Mat& zr) {
  const int W = s.right.cols, H = s.right.rows;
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
}

// The ground truth from the left view's z-buffer (zl, idl): s.disparity, and s.occlusion where
// another, nearer layer is in front of the seen surface at its right position (or x - d < 0).
void groundTruth(const std::vector<SceneLayer>& layers, const cv::Mat& zl, const cv::Mat& idl,
                 StereoSample& s) {
  const int W = s.disparity.cols, H = s.disparity.rows;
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
  renderLeftView(layers, s, zl, idl);
  renderRightView(layers, s, zr);
  groundTruth(layers, zl, idl, s);
  return s;
}

}  // namespace bayes_stereo::core
