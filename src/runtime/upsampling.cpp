#include "bayes_stereo/runtime/upsampling.hpp"

#include <immintrin.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <opencv2/imgproc.hpp>
#include <vector>

#include "bayes_stereo/runtime/cpu_features.hpp"
#include "bayes_stereo/runtime/error.hpp"

namespace bayes_stereo::core {

std::string upsampleMethodName(UpsampleMethod method) {
  return method == UpsampleMethod::kJointBilateral ? "joint_bilateral" : "bilinear";
}

UpsampleMethod parseUpsampleMethod(const std::string& name) {
  if (name == "bilinear") return UpsampleMethod::kBilinear;
  if (name == "joint_bilateral") return UpsampleMethod::kJointBilateral;
  throw ConfigError("upsampling = '" + name + "': expected bilinear or joint_bilateral");
}

void JointBilateralOptions::validate() const {
  if (!(std::isfinite(sigma_space) && sigma_space > 0.0 && sigma_space <= 16.0))
    throw ConfigError("JointBilateralOptions.sigma_space = " + std::to_string(sigma_space) +
                      ": must be in (0, 16] px");
  if (!(std::isfinite(sigma_colour) && sigma_colour > 0.0 && sigma_colour <= 1000.0))
    throw ConfigError("JointBilateralOptions.sigma_colour = " + std::to_string(sigma_colour) +
                      ": must be in (0, 1000] grey levels");
}

namespace {

void checkMaps(const DisparityMaps& m) {
  const cv::Size s = m.disparity.size();
  for (const cv::Mat* p : {&m.disparity, &m.aleatoric_variance, &m.epistemic_variance})
    if (p->type() != CV_32FC1 || p->size() != s || p->empty())
      throw InputError("upsampleMixture: expected three non-empty CV_32FC1 maps of one size");
}

// The coarse indices an output coordinate mixes along one axis, with their weights (0 for an
// unused slot): output i's centre lies at coarse position (i + 0.5) r - 0.5.
struct Taps {
  int index[4] = {0, 0, 0, 0};
  double weight[4] = {0, 0, 0, 0};
};

// Linear interpolation (OpenCV's INTER_LINEAR: clamped at the borders), 2 taps.
std::vector<Taps> linearTaps(int n, int nc, double r) {
  std::vector<Taps> t(static_cast<size_t>(n));
  for (int i = 0; i < n; ++i) {
    const double u = (i + 0.5) * r - 0.5;
    int i0 = static_cast<int>(std::floor(u));
    double f = u - i0;
    if (i0 < 0) i0 = 0, f = 0.0;
    if (i0 >= nc - 1) i0 = nc - 1, f = 0.0;
    t[i].index[0] = i0;
    t[i].index[1] = std::min(i0 + 1, nc - 1);
    t[i].weight[0] = 1.0 - f;
    t[i].weight[1] = f;
  }
  return t;
}

// The 4 coarse neighbours around u with a spatial Gaussian of `sigma` coarse px (clamped
// indices, distances of the unclamped positions).
std::vector<Taps> gaussianTaps(int n, int nc, double r, double sigma) {
  std::vector<Taps> t(static_cast<size_t>(n));
  for (int i = 0; i < n; ++i) {
    const double u = (i + 0.5) * r - 0.5;
    const int first = static_cast<int>(std::floor(u)) - 1;
    for (int k = 0; k < 4; ++k) {
      const double dist = (u - (first + k)) / sigma;
      t[i].index[k] = std::clamp(first + k, 0, nc - 1);
      t[i].weight[k] = std::exp(-0.5 * dist * dist);
    }
  }
  return t;
}

// minmod of the two one-sided differences of `d` along x or y: the slope of a plane, 0 at an
// extremum and the flatter side's at an edge (a step's slope is not extrapolated across); at
// the first and last pixel, the one difference there is.
cv::Mat minmodSlope(const cv::Mat& d, bool along_x) {
  cv::Mat s(d.size(), CV_32FC1);
  for (int y = 0; y < d.rows; ++y)
    for (int x = 0; x < d.cols; ++x) {
      const int x0 = along_x ? std::max(x - 1, 0) : x,
                x1 = along_x ? std::min(x + 1, d.cols - 1) : x;
      const int y0 = along_x ? y : std::max(y - 1, 0),
                y1 = along_x ? y : std::min(y + 1, d.rows - 1);
      const float c = d.at<float>(y, x), a = c - d.at<float>(y0, x0), b = d.at<float>(y1, x1) - c;
      const int i = along_x ? x : y, last = along_x ? d.cols - 1 : d.rows - 1;
      if (i == 0 || i == last)
        s.at<float>(y, x) = i == 0 ? b : a;  // a border pixel: its one difference
      else
        s.at<float>(y, x) = a * b <= 0.0f ? 0.0f : (std::abs(a) < std::abs(b) ? a : b);
    }
  return s;
}

// mix()'s columns for the AVX-512 loop, one array per tap i of 4: the coarse x, its spatial
// weight and its offset (x + 0.5) rx - 0.5 - qx, as the scalar loop computes them.
struct MixColumns {
  std::vector<std::int32_t> index[4];
  std::vector<double> weight[4], offset[4];
};

// GCC 12 warns (-Wmaybe-uninitialized) inside its own AVX-512 headers, whose intrinsics start
// from _mm512_undefined_*: a false positive, silenced for these two functions only.
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
__attribute__((target("avx512f"))) inline __m512d widen(__m256 v) { return _mm512_cvtps_pd(v); }

// One output row of mix()'s joint bilateral case (range weights and slopes), 8 pixels at a time
// in AVX-512 doubles, [x0, x1) with x1 - x0 a multiple of 8: the scalar loop's operations in its
// order (mul and add, never fused; a zero spatial weight skipped as a masked add), so the same
// bits. `gf` is the output row's guide as int32 ([width, ch]), `gc` the coarse guide as int32.
__attribute__((target("avx512f"))) void mixRow512(const DisparityMaps& c, const MixColumns& cols,
                                                  const std::vector<Taps>& ty, int y, double ry,
                                                  const std::int32_t* gf, const cv::Mat& gc, int ch,
                                                  const std::vector<double>& range,
                                                  const cv::Mat& sx, const cv::Mat& sy,
                                                  double factor, float* od, float* oa, float* oe,
                                                  int x0, int x1) {
  const __m512d zero = _mm512_setzero_pd(), f = _mm512_set1_pd(factor);
  const __m256i lanes = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7), vch = _mm256_set1_epi32(ch);
  for (int x = x0; x < x1; x += 8) {
    __m512d sw = zero, sd = zero, sd2 = zero, sa = zero, se = zero;
    __m256i g[3];
    const __m256i gx = _mm256_mullo_epi32(_mm256_add_epi32(_mm256_set1_epi32(x), lanes), vch);
    for (int k = 0; k < ch; ++k) g[k] = _mm256_i32gather_epi32(gf + k, gx, 4);
    for (int j = 0; j < 4; ++j) {
      const double wy_s = ty[y].weight[j];
      if (wy_s == 0.0) continue;
      const int qy = ty[y].index[j];
      const std::int32_t* gq = gc.ptr<std::int32_t>(qy);
      const float* d = c.disparity.ptr<float>(qy);
      const float* a = c.aleatoric_variance.ptr<float>(qy);
      const float* e = c.epistemic_variance.ptr<float>(qy);
      const float* slx = sx.ptr<float>(qy);
      const float* sly = sy.ptr<float>(qy);
      const __m512d wy = _mm512_set1_pd(wy_s), dy = _mm512_set1_pd((y + 0.5) * ry - 0.5 - qy);
      for (int i = 0; i < 4; ++i) {
        const __m256i q = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(&cols.index[i][x]));
        __m512d w = _mm512_mul_pd(wy, _mm512_loadu_pd(&cols.weight[i][x]));
        const __mmask8 live = _mm512_cmp_pd_mask(w, zero, _CMP_NEQ_UQ);
        const __m256i qc = _mm256_mullo_epi32(q, vch);
        __m256i l1 = _mm256_setzero_si256();
        for (int k = 0; k < ch; ++k)
          l1 = _mm256_add_epi32(
              l1, _mm256_abs_epi32(_mm256_sub_epi32(g[k], _mm256_i32gather_epi32(gq + k, qc, 4))));
        w = _mm512_mul_pd(w, _mm512_i32gather_pd(l1, range.data(), 8));
        // (d + slx dx) + sly dy, as the scalar expression associates.
        const __m512d dq =
            _mm512_add_pd(_mm512_add_pd(widen(_mm256_i32gather_ps(d, q, 4)),
                                        _mm512_mul_pd(widen(_mm256_i32gather_ps(slx, q, 4)),
                                                      _mm512_loadu_pd(&cols.offset[i][x]))),
                          _mm512_mul_pd(widen(_mm256_i32gather_ps(sly, q, 4)), dy));
        const __m512d wd = _mm512_mul_pd(w, dq);
        sw = _mm512_mask_add_pd(sw, live, sw, w);
        sd = _mm512_mask_add_pd(sd, live, sd, wd);
        sd2 = _mm512_mask_add_pd(sd2, live, sd2, _mm512_mul_pd(wd, dq));
        sa =
            _mm512_mask_add_pd(sa, live, sa, _mm512_mul_pd(w, widen(_mm256_i32gather_ps(a, q, 4))));
        se =
            _mm512_mask_add_pd(se, live, se, _mm512_mul_pd(w, widen(_mm256_i32gather_ps(e, q, 4))));
      }
    }
    const __m512d md = _mm512_div_pd(sd, sw);
    // std::max(0.0, v) is (0 < v) ? v : 0, as max_pd(v, 0) (a NaN gives 0 in both).
    const __m512d spread =
        _mm512_max_pd(_mm512_sub_pd(_mm512_div_pd(sd2, sw), _mm512_mul_pd(md, md)), zero);
    const __m512d av = _mm512_add_pd(_mm512_div_pd(sa, sw), spread);
    _mm256_storeu_ps(od + x, _mm512_cvtpd_ps(_mm512_mul_pd(md, f)));
    _mm256_storeu_ps(oa + x, _mm512_cvtpd_ps(_mm512_mul_pd(_mm512_mul_pd(av, f), f)));
    _mm256_storeu_ps(oe + x,
                     _mm512_cvtpd_ps(_mm512_mul_pd(_mm512_mul_pd(_mm512_div_pd(se, sw), f), f)));
  }
}
#pragma GCC diagnostic pop

// The mixture of `c` with separable spatial taps and, when `range` is non-empty, a range weight
// range[L1 difference of guide_full at the output pixel and guide_coarse at the neighbour].
// With slopes (`sx`, `sy` non-empty, coarse px per coarse px), each neighbour's disparity is
// extrapolated to the pixel along its slope: a plane is reproduced whatever the weights.
DisparityMaps mix(const DisparityMaps& c, cv::Size full, double factor, const std::vector<Taps>& tx,
                  const std::vector<Taps>& ty, const cv::Mat& gf, const cv::Mat& gc,
                  const std::vector<double>& range, double rx = 0.0, double ry = 0.0,
                  const cv::Mat& sx = cv::Mat(), const cv::Mat& sy = cv::Mat()) {
  DisparityMaps out;
  out.disparity.create(full, CV_32FC1);
  out.aleatoric_variance.create(full, CV_32FC1);
  out.epistemic_variance.create(full, CV_32FC1);
  const int ch = range.empty() ? 0 : gf.channels();
  // The joint bilateral case in AVX-512 where the CPU has it (the same bits); the rest scalar.
  const bool wide = ch > 0 && !sx.empty() && avx512Active() && full.width >= 8;
  MixColumns cols;
  cv::Mat gc32;
  if (wide) {
    for (int i = 0; i < 4; ++i) {
      cols.index[i].resize(full.width);
      cols.weight[i].resize(full.width);
      cols.offset[i].resize(full.width);
      for (int x = 0; x < full.width; ++x) {
        const int qx = tx[x].index[i];
        cols.index[i][x] = qx;
        cols.weight[i][x] = tx[x].weight[i];
        cols.offset[i][x] = (x + 0.5) * rx - 0.5 - qx;
      }
    }
    gc.convertTo(gc32, CV_32S);
  }
  cv::parallel_for_(cv::Range(0, full.height), [&](const cv::Range& rows) {
    std::vector<std::int32_t> row32(wide ? static_cast<size_t>(full.width * ch) : 0);
    for (int y = rows.start; y < rows.end; ++y) {
      const std::uint8_t* g = ch ? gf.ptr<std::uint8_t>(y) : nullptr;
      float* od = out.disparity.ptr<float>(y);
      float* oa = out.aleatoric_variance.ptr<float>(y);
      float* oe = out.epistemic_variance.ptr<float>(y);
      int x = 0;
      if (wide) {
        std::copy(g, g + full.width * ch, row32.begin());
        x = full.width / 8 * 8;
        mixRow512(c, cols, ty, y, ry, row32.data(), gc32, ch, range, sx, sy, factor, od, oa, oe, 0,
                  x);
      }
      for (; x < full.width; ++x) {
        double sw = 0, sd = 0, sd2 = 0, sa = 0, se = 0;
        for (int j = 0; j < 4; ++j) {
          const double wy = ty[y].weight[j];
          if (wy == 0.0) continue;
          const int qy = ty[y].index[j];
          const std::uint8_t* gq = ch ? gc.ptr<std::uint8_t>(qy) : nullptr;
          const float* d = c.disparity.ptr<float>(qy);
          const float* a = c.aleatoric_variance.ptr<float>(qy);
          const float* e = c.epistemic_variance.ptr<float>(qy);
          const float* slx = sx.empty() ? nullptr : sx.ptr<float>(qy);
          const float* sly = sy.empty() ? nullptr : sy.ptr<float>(qy);
          const double dy = (y + 0.5) * ry - 0.5 - qy;
          for (int i = 0; i < 4; ++i) {
            double w = wy * tx[x].weight[i];
            if (w == 0.0) continue;
            const int qx = tx[x].index[i];
            if (ch) {
              int l1 = 0;
              for (int k = 0; k < ch; ++k) l1 += std::abs(g[x * ch + k] - gq[qx * ch + k]);
              w *= range[l1];
            }
            const double dq =
                slx ? d[qx] + slx[qx] * ((x + 0.5) * rx - 0.5 - qx) + sly[qx] * dy : d[qx];
            sw += w, sd += w * dq, sd2 += w * dq * dq, sa += w * a[qx], se += w * e[qx];
          }
        }
        const double md = sd / sw, spread = std::max(0.0, sd2 / sw - md * md);
        od[x] = static_cast<float>(md * factor);
        oa[x] = static_cast<float>((sa / sw + spread) * factor * factor);
        oe[x] = static_cast<float>(se / sw * factor * factor);
      }
    }
  });
  return out;
}

}  // namespace

DisparityMaps upsampleMixture(const DisparityMaps& coarse, cv::Size full, double factor,
                              UpsampleMethod method, const cv::Mat& guide_full,
                              const cv::Mat& guide_coarse, const JointBilateralOptions& jbu,
                              cv::Point2d coarse_per_output) {
  checkMaps(coarse);
  if (full.width < 1 || full.height < 1 || !(std::isfinite(factor) && factor > 0.0))
    throw InputError("upsampleMixture: bad output size or factor");
  const cv::Size cs = coarse.disparity.size();
  double rx = coarse_per_output.x, ry = coarse_per_output.y;
  if (rx == 0.0 && ry == 0.0)
    rx = static_cast<double>(cs.width) / full.width,
    ry = static_cast<double>(cs.height) / full.height;
  if (!(std::isfinite(rx) && rx > 0.0 && std::isfinite(ry) && ry > 0.0))
    throw InputError("upsampleMixture: bad coarse-per-output ratio");
  if (method == UpsampleMethod::kBilinear)
    return mix(coarse, full, factor, linearTaps(full.width, cs.width, rx),
               linearTaps(full.height, cs.height, ry), cv::Mat(), cv::Mat(), {});
  jbu.validate();
  cv::Mat gf = guide_full, gc = guide_coarse;
  if (gf.type() == CV_8UC4 && gc.type() == CV_8UC4) {  // BGRA: the alpha is no colour
    cv::cvtColor(gf, gf, cv::COLOR_BGRA2BGR);
    cv::cvtColor(gc, gc, cv::COLOR_BGRA2BGR);
  }
  const int ch = gf.channels();
  if (gf.depth() != CV_8U || gc.type() != gf.type() || (ch != 1 && ch != 3) || gf.size() != full ||
      gc.size() != cs)
    throw InputError(
        "upsampleMixture: joint_bilateral needs 8-bit guides (1, 3 or 4 channels, one type) of "
        "the output and the coarse size");
  // Range weights by L1 colour difference, floored so a pixel unlike all its neighbours keeps
  // the spatial weights.
  std::vector<double> range(static_cast<size_t>(255 * ch + 1));
  for (size_t i = 0; i < range.size(); ++i) {
    const double z = static_cast<double>(i) / jbu.sigma_colour;
    range[i] = std::max(std::exp(-0.5 * z * z), 1e-6);
  }
  return mix(coarse, full, factor, gaussianTaps(full.width, cs.width, rx, jbu.sigma_space),
             gaussianTaps(full.height, cs.height, ry, jbu.sigma_space), gf, gc, range, rx, ry,
             minmodSlope(coarse.disparity, true), minmodSlope(coarse.disparity, false));
}

cv::Mat binomialLowPass(const cv::Mat& map) {
  if (map.type() != CV_32FC1)
    throw InputError("binomialLowPass: expected a CV_32FC1 map, got " +
                     cv::typeToString(map.type()));
  const cv::Mat k = (cv::Mat_<float>(1, 5) << 0.0625f, 0.25f, 0.375f, 0.25f, 0.0625f);
  cv::Mat out;
  cv::sepFilter2D(map, out, -1, k, k, cv::Point(-1, -1), 0.0, cv::BORDER_REPLICATE);
  return out;
}

cv::Mat coarseGuide(const cv::Mat& image, int k) {
  if (k <= 1) return image;
  cv::Mat padded;
  const int bottom = (k - image.rows % k) % k, right = (k - image.cols % k) % k;
  cv::copyMakeBorder(image, padded, 0, bottom, 0, right, cv::BORDER_REPLICATE);
  cv::Mat out;
  cv::resize(padded, out, cv::Size(padded.cols / k, padded.rows / k), 0, 0, cv::INTER_AREA);
  return out;
}

double budgetScale(int width, int height, double input_scale, long long max_input_pixels) {
  double scale = input_scale;
  const double pixels = static_cast<double>(width) * height;
  if (max_input_pixels > 0 && pixels * scale * scale > static_cast<double>(max_input_pixels))
    scale = std::sqrt(static_cast<double>(max_input_pixels) / pixels);
  return std::min(1.0, scale);
}

cv::Size scaledSize(cv::Size size, double scale) {
  if (scale == 1.0) return size;
  return {std::max(1, static_cast<int>(std::lround(size.width * scale))),
          std::max(1, static_cast<int>(std::lround(size.height * scale)))};
}

}  // namespace bayes_stereo::core
