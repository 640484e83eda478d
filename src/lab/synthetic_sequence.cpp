#include "bayes_stereo/lab/synthetic_sequence.hpp"

#include <algorithm>
#include <cmath>
#include <limits>

namespace bayes_stereo::core {

namespace {

std::uint64_t mix(std::uint64_t z) {
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
  return z ^ (z >> 31);
}

double lattice(std::uint64_t seed, long long i, long long j) {
  const std::uint64_t h = mix(seed ^ mix(static_cast<std::uint64_t>(i) * 0x9E3779B97F4A7C15ULL +
                                         static_cast<std::uint64_t>(j)));
  return (h >> 11) * (1.0 / 9007199254740992.0);  // [0, 1)
}

double valueNoise(std::uint64_t seed, double u, double v) {
  const double fu = std::floor(u), fv = std::floor(v);
  const long long i = static_cast<long long>(fu), j = static_cast<long long>(fv);
  double a = u - fu, b = v - fv;
  a = a * a * (3 - 2 * a);
  b = b * b * (3 - 2 * b);
  const double v00 = lattice(seed, i, j), v10 = lattice(seed, i + 1, j);
  const double v01 = lattice(seed, i, j + 1), v11 = lattice(seed, i + 1, j + 1);
  return (v00 * (1 - a) + v10 * a) * (1 - b) + (v01 * (1 - a) + v11 * a) * b;
}

}  // namespace

SyntheticSequence::SyntheticSequence(int width, int height, std::uint64_t seed, double speed)
    : width_(width), height_(height), seed_(seed), speed_(speed) {
  camera_.fx = 0.9 * width;
  camera_.cx = (width - 1) / 2.0;
  camera_.cy = (height - 1) / 2.0;
  camera_.baseline = 0.1;
  // Boxes spread along the path of the camera (x in [-2, 2 + 300 speed]) at 0.6 .. 4 m.
  const int n = 24;
  const double span = 4.0 + 300 * speed;
  for (int k = 0; k < n; ++k) {
    Box b;
    const double r0 = lattice(seed, k, 1), r1 = lattice(seed, k, 2), r2 = lattice(seed, k, 3);
    b.z = 0.6 + 3.4 * r0 * r0;
    const double w = (0.15 + 0.35 * r1) * b.z;
    const double cx = -2.0 + span * (k + 0.5 * lattice(seed, k, 4)) / n;
    b.x0 = cx - w / 2;
    b.x1 = cx + w / 2;
    b.y1 = ground_y_;  // standing on the ground
    b.y0 = ground_y_ - (0.3 + 1.2 * r2) * b.z / 2.0;
    b.colour = cv::Vec3d(0.4 + 0.6 * lattice(seed, k, 5), 0.4 + 0.6 * lattice(seed, k, 6),
                         0.4 + 0.6 * lattice(seed, k, 7));
    b.texture_seed = mix(seed + 1000 + k);
    boxes_.push_back(b);
  }
}

double SyntheticSequence::shade(std::uint64_t seed, double u, double v) const {
  // Three octaves of value noise, metres in; rich enough texture for matching at any depth here.
  double s = 0.0, amp = 0.5, f = 6.0;
  for (int o = 0; o < 3; ++o, amp *= 0.5, f *= 2.3) s += amp * valueNoise(seed + o, u * f, v * f);
  return std::clamp(0.15 + 0.85 * s / 0.875, 0.0, 1.0);
}

void SyntheticSequence::render(double cam_x, double cam_y, cv::Mat& image,
                               cv::Mat* disparity) const {
  image.create(height_, width_, CV_8UC3);
  if (disparity) disparity->create(height_, width_, CV_32FC1);
  const double fb = camera_.fx * camera_.baseline;
  for (int y = 0; y < height_; ++y) {
    const double ry = (y - camera_.cy) / camera_.fx;
    for (int x = 0; x < width_; ++x) {
      const double rx = (x - camera_.cx) / camera_.fx;
      double z = wall_z_;
      cv::Vec3d colour(0.55, 0.7, 0.9);
      std::uint64_t tex = mix(seed_ + 7);
      double tu = cam_x + rx * z, tv = cam_y + ry * z;
      // Ground plane y = ground_y_ (y down), textured in (x, z).
      if (ry > 1e-9) {
        const double zg = (ground_y_ - cam_y) / ry;
        if (zg < z) {
          z = zg;
          colour = cv::Vec3d(0.6, 0.8, 0.6);
          tex = mix(seed_ + 11);
          tu = cam_x + rx * z;
          tv = z;
        }
      }
      for (const Box& b : boxes_) {
        if (b.z >= z) continue;
        const double bx = cam_x + rx * b.z, by = cam_y + ry * b.z;
        if (bx < b.x0 || bx > b.x1 || by < b.y0 || by > b.y1) continue;
        z = b.z;
        colour = b.colour;
        tex = b.texture_seed;
        tu = bx;
        tv = by;
      }
      const double s = shade(tex, tu, tv) * 255.0;
      image.at<cv::Vec3b>(y, x) = cv::Vec3b(cv::saturate_cast<uchar>(s * colour[0]),
                                            cv::saturate_cast<uchar>(s * colour[1]),
                                            cv::saturate_cast<uchar>(s * colour[2]));
      if (disparity) disparity->at<float>(y, x) = static_cast<float>(fb / z);
    }
  }
}

SyntheticFrame SyntheticSequence::frame(int index) const {
  const double cam_x = speed_ * index;
  const double cam_y = 0.03 * std::sin(index * 0.2);
  SyntheticFrame f;
  render(cam_x, cam_y, f.left, &f.disparity);
  render(cam_x + camera_.baseline, cam_y, f.right, nullptr);
  return f;
}

}  // namespace bayes_stereo::core
