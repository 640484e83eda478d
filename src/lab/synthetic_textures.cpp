#include "synthetic_textures.hpp"

#include <algorithm>
#include <cmath>
#include <opencv2/imgproc.hpp>

namespace bayes_stereo::core::synthetic {

namespace {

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

}  // namespace

cv::Mat makeTexture(Rng& rng, cv::Size size, const SyntheticOptions& o,
                    const std::vector<cv::Mat>* photos, const cv::Vec3d* flat_colour) {
  cv::Mat t = makeTextureUnfiltered(rng, size, o, photos, flat_colour);
  cv::GaussianBlur(t, t, cv::Size(0, 0), kTextureBlurSigma, kTextureBlurSigma, cv::BORDER_REFLECT);
  return t;
}

}  // namespace bayes_stereo::core::synthetic
