#include "bayes_stereo/runtime/winograd_conv.hpp"

#include <immintrin.h>

#include <algorithm>
#include <cstring>
#include <vector>

#include "bayes_stereo/runtime/fast_ops.hpp"

namespace bayes_stereo::core {

// F(4,3) along x: 4 outputs of a 3-tap row from 6 inputs d = in[4t-1 .. 4t+4],
// y = A^T [(G g) . (B^T d)], with Lavin & Gray's matrices (interpolation points 0, +-1, +-2, inf):
//   B^T = [4 0 -5 0 1 0; 0 -4 -4 1 1 0; 0 4 -4 -1 1 0; 0 -2 -1 2 1 0; 0 2 -1 -2 1 0; 0 4 0 -5 0 1]
//   G   = [1/4 0 0; -1/6 -1/6 -1/6; -1/6 1/6 -1/6; 1/24 1/12 1/6; 1/24 -1/12 1/6; 0 0 1]
//   A^T = [1 1 1 1 1 0; 0 1 -1 2 -2 0; 0 1 1 4 4 0; 0 1 -1 8 -8 1]
// The 3x3 (or 3x3x3) kernel's other axes stay direct sums, so a kernel row (kz, ky) costs 6
// multiply-adds per 4 outputs and input channel, where the direct sum costs 12.
//
// Layouts. U, the transformed input, is made per task and never whole: a task takes a band of
// output rows [y0, y1) of one batch element and a range of depth planes, and keeps the KZ
// transformed input planes its current output plane reads (a ring: plane zp in slot zp % KZ),
// each [C][6][Sp]: per channel and component the band's rows y' = y0 .. y1+1 (y' = input row + 1,
// zero rows at y' = 0 and H+1, zero planes outside the depth) of nt = W/4 tiles each,
// flattened: p = (y' - y0) nt + t, then zeros to Sp. Output tile p = (y - y0) nt + t reads
// p + ky nt for kernel row ky; its 4 outputs are out[4 (y0 nt + p) + r] of the [H, W] plane, as
// W = 4 nt. The band (<= kChunk tiles) keeps the ring in L2 (the default's level 0:
// 3 x 8 x 6 x 376 floats, 216 KB), where a whole transformed input would go through memory.
// V, the transformed weights: [6][Co/4][C][KZ][3][4], 4 output channels innermost for
// broadcasting, one component's weights together.

namespace {
bool floatCpu(const torch::Tensor& t) {
  return t.scalar_type() == torch::kFloat && t.device().is_cpu();
}
}  // namespace

bool winogradShapeOk(const torch::Tensor& input, const torch::Tensor& weight, int64_t stride,
                     int64_t padding, int64_t dilation) {
  const int64_t nd = weight.dim();
  if ((nd != 4 && nd != 5) || input.dim() != nd || stride != 1 || padding != 1 || dilation != 1)
    return false;
  if (!floatCpu(input) || !floatCpu(weight)) return false;
  for (int64_t i = 2; i < nd; ++i)
    if (weight.size(i) != 3) return false;
  return weight.size(0) % 4 == 0 && weight.size(0) > 0 && weight.size(1) == input.size(1) &&
         input.size(nd - 1) % 4 == 0 && input.size(nd - 1) > 0 && input.size(nd - 2) > 0 &&
         input.numel() > 0;
}

bool winograd5x5Stride2ShapeOk(const torch::Tensor& input, const torch::Tensor& weight,
                               int64_t stride, int64_t padding, int64_t dilation) {
  if (weight.dim() != 4 || input.dim() != 4 || stride != 2 || padding != 2 || dilation != 1)
    return false;
  if (!floatCpu(input) || !floatCpu(weight)) return false;
  return weight.size(2) == 5 && weight.size(3) == 5 && weight.size(0) % 4 == 0 &&
         weight.size(0) > 0 && weight.size(1) == input.size(1) && input.size(2) % 2 == 0 &&
         input.size(3) % 8 == 0 && input.numel() > 0;
}

namespace {
constexpr int kAlpha = 6;   // transformed components per tile
constexpr int kTile = 4;    // outputs per tile
constexpr int kBlock = 16;  // tiles the accumulators hold per component (2 vectors)

// [tile k][i] for 8 tiles in four vectors (a[q] = tiles 2q, 2q+1) -> d[i] = component i of the
// 8 tiles, tile order 0..7.
__attribute__((target("avx2,fma"))) inline void transpose8x4(const __m256 a[4], __m256 d[4]) {
  const __m256 r0 = _mm256_permute2f128_ps(a[0], a[2], 0x20);  // tiles 0 | 4
  const __m256 r2 = _mm256_permute2f128_ps(a[1], a[3], 0x20);  // tiles 2 | 6
  const __m256 r1 = _mm256_permute2f128_ps(a[0], a[2], 0x31);  // tiles 1 | 5
  const __m256 r3 = _mm256_permute2f128_ps(a[1], a[3], 0x31);  // tiles 3 | 7
  const __m256 t0 = _mm256_unpacklo_ps(r0, r1), t1 = _mm256_unpackhi_ps(r0, r1);
  const __m256 t2 = _mm256_unpacklo_ps(r2, r3), t3 = _mm256_unpackhi_ps(r2, r3);
  d[0] = _mm256_shuffle_ps(t0, t2, 0x44);
  d[1] = _mm256_shuffle_ps(t0, t2, 0xEE);
  d[2] = _mm256_shuffle_ps(t1, t3, 0x44);
  d[3] = _mm256_shuffle_ps(t1, t3, 0xEE);
}

// The inverse: y[r] = output r of 8 tiles -> four vectors of 8 consecutive outputs
// (o[q] = tiles 2q, 2q+1).
__attribute__((target("avx2,fma"))) inline void transpose4x8(const __m256 y[4], __m256 o[4]) {
  const __m256 t0 = _mm256_unpacklo_ps(y[0], y[1]), t1 = _mm256_unpackhi_ps(y[0], y[1]);
  const __m256 t2 = _mm256_unpacklo_ps(y[2], y[3]), t3 = _mm256_unpackhi_ps(y[2], y[3]);
  const __m256 u0 = _mm256_shuffle_ps(t0, t2, 0x44);  // tiles 0 | 4
  const __m256 u1 = _mm256_shuffle_ps(t0, t2, 0xEE);  // tiles 1 | 5
  const __m256 u2 = _mm256_shuffle_ps(t1, t3, 0x44);  // tiles 2 | 6
  const __m256 u3 = _mm256_shuffle_ps(t1, t3, 0xEE);  // tiles 3 | 7
  o[0] = _mm256_permute2f128_ps(u0, u1, 0x20);
  o[1] = _mm256_permute2f128_ps(u2, u3, 0x20);
  o[2] = _mm256_permute2f128_ps(u0, u1, 0x31);
  o[3] = _mm256_permute2f128_ps(u2, u3, 0x31);
}

// One input row of W = 4 nt floats -> its 6 component rows u[j * pp + t], t < nt (and up to 7
// entries past nt, which the caller's later rows overwrite). `pad` is a scratch row of
// 4 nt + 40 floats.
__attribute__((target("avx2,fma"))) void transformRow(const float* row, int64_t nt, float* u,
                                                      int64_t pp, float* pad) {
  const int64_t w = kTile * nt;
  pad[0] = 0.0f;  // x = -1
  std::memcpy(pad + 1, row, sizeof(float) * static_cast<size_t>(w));
  std::fill(pad + 1 + w, pad + w + 40, 0.0f);
  const __m256 c2 = _mm256_set1_ps(2.0f), c4 = _mm256_set1_ps(4.0f), c5 = _mm256_set1_ps(5.0f);
  for (int64_t t = 0; t < nt; t += 8) {
    const float* s = pad + kTile * t;  // x = 4t - 1
    __m256 a[4], d[4], e[4];
    for (int q = 0; q < 4; ++q) a[q] = _mm256_loadu_ps(s + 8 * q);
    transpose8x4(a, d);  // d[i] = in[4t - 1 + i]
    for (int q = 0; q < 4; ++q) a[q] = _mm256_loadu_ps(s + 4 + 8 * q);
    transpose8x4(a, e);  // e[0] = in[4t + 3] (d4), e[1] = in[4t + 4] (d5)
    const __m256 d0 = d[0], d1 = d[1], d2 = d[2], d3 = d[3], d4 = e[0], d5 = e[1];
    const __m256 u0 = _mm256_add_ps(_mm256_fnmadd_ps(c5, d2, _mm256_mul_ps(c4, d0)), d4);
    const __m256 u1 = _mm256_fnmadd_ps(c4, _mm256_add_ps(d1, d2), _mm256_add_ps(d3, d4));
    const __m256 u2 = _mm256_fmadd_ps(c4, _mm256_sub_ps(d1, d2), _mm256_sub_ps(d4, d3));
    const __m256 u3 = _mm256_fmadd_ps(c2, _mm256_sub_ps(d3, d1), _mm256_sub_ps(d4, d2));
    const __m256 u4 = _mm256_fmadd_ps(c2, _mm256_sub_ps(d1, d3), _mm256_sub_ps(d4, d2));
    const __m256 u5 = _mm256_add_ps(_mm256_fnmadd_ps(c5, d3, _mm256_mul_ps(c4, d1)), d5);
    float* o = u + t;
    _mm256_storeu_ps(o, u0);
    _mm256_storeu_ps(o + pp, u1);
    _mm256_storeu_ps(o + 2 * pp, u2);
    _mm256_storeu_ps(o + 3 * pp, u3);
    _mm256_storeu_ps(o + 4 * pp, u4);
    _mm256_storeu_ps(o + 5 * pp, u5);
  }
}

// One channel's band of a U plane: padded rows y' in [y0, y1 + 2) of the input plane `src`
// ([h][4 nt]; null: a depth border, all zero) into u[j * sp + (y' - y0) nt + t], then zeros to
// sp. Rows go in order, so a row's stores past its nt tiles land in rows written after it.
void transformBand(const float* src, int64_t h, int64_t nt, int64_t y0, int64_t y1, float* u,
                   int64_t sp, float* pad) {
  const int64_t w = kTile * nt;
  for (int64_t yp = y0; yp < y1 + 2; ++yp) {
    float* row = u + (yp - y0) * nt;
    if (src == nullptr || yp == 0 || yp == h + 1) {
      for (int j = 0; j < kAlpha; ++j) std::fill(row + j * sp, row + j * sp + nt, 0.0f);
    } else {
      transformRow(src + (yp - 1) * w, nt, row, sp, pad);
    }
  }
  const int64_t used = (y1 - y0 + 2) * nt;
  for (int j = 0; j < kAlpha; ++j) std::fill(u + j * sp + used, u + (j + 1) * sp, 0.0f);
}

// The n tiles of one band of every output channel of one plane: planes[kz] the U ring slots it
// reads ([C][6][sp]), V as above, out at the band's first output of channel 0 (channel stride
// plane_out), m a scratch of Co * 6 * mcap floats (64-byte aligned, mcap >= n rounded up to 32).
// Component by component, the 16-tile blocks (32 with AVX-512F) run in order: the KZ C rows they
// read stream through L1 (a block re-reads most of the previous block's lines, ky nt apart), and
// every group of 4 output channels reads them while they are there. Tiles past n are computed from
// the band's zeros and not stored.
constexpr int64_t kChunk = 320;  // tiles of a band, at least one row

struct Epilogue {
  bool accumulate = false;       // add into the output's values
  const float* scale = nullptr;  // then scale[o] * y + shift[o], max(., 0) when relu
  const float* shift = nullptr;
  bool relu = false;
};

// The products of one band: m[((4 cb + a) * 6 + j) * mcap + t] = sum over ci, kz, ky of
// planes[kz][(ci * 6 + j) * sp + t + ky nt] * V[j][cb][ci][kz][ky][a], for the tiles t of the
// 16-tile blocks that cover n.
template <int KZ>
__attribute__((target("avx2,fma"))) void bandProducts(const float* const* planes, const float* v,
                                                      int64_t c, int64_t groups, int64_t sp,
                                                      int64_t nt, int64_t n, float* m,
                                                      int64_t mcap) {
  const int64_t blocks = (n + kBlock - 1) / kBlock;
  for (int j = 0; j < kAlpha; ++j) {
    for (int64_t blk = 0; blk < blocks; ++blk) {
      const int64_t q = blk * kBlock;
      for (int64_t cb = 0; cb < groups; ++cb) {
        __m256 acc[4][2];
        for (int a = 0; a < 4; ++a) acc[a][0] = acc[a][1] = _mm256_setzero_ps();
        for (int64_t ci = 0; ci < c; ++ci) {
          const int64_t off = (ci * kAlpha + j) * sp + q;
          const float* vb = v + ((j * groups + cb) * c + ci) * KZ * 3 * 4;
          _Pragma("GCC unroll 3") for (int kz = 0; kz < KZ; ++kz) {
            _Pragma("GCC unroll 3") for (int ky = 0; ky < 3; ++ky) {
              const float* up = planes[kz] + off + ky * nt;
              const float* vp = vb + (kz * 3 + ky) * 4;
              const __m256 x0 = _mm256_loadu_ps(up), x1 = _mm256_loadu_ps(up + 8);
              _Pragma("GCC unroll 4") for (int a = 0; a < 4; ++a) {
                const __m256 wv = _mm256_broadcast_ss(vp + a);
                acc[a][0] = _mm256_fmadd_ps(x0, wv, acc[a][0]);
                acc[a][1] = _mm256_fmadd_ps(x1, wv, acc[a][1]);
              }
            }
          }
        }
        for (int a = 0; a < 4; ++a) {
          float* mb = m + ((4 * cb + a) * kAlpha + j) * mcap + q;
          _mm256_store_ps(mb, acc[a][0]);
          _mm256_store_ps(mb + 8, acc[a][1]);
        }
      }
    }
  }
}

// bandProducts 32 tiles at a time in 16-float vectors (AVX-512F). Every product is the same
// fused multiply-add, in the same order per tile, as bandProducts': the same bits. Reads reach
// tile 31 of the last block (sp and mcap leave room for it).
template <int KZ>
__attribute__((target("avx512f,avx2,fma"))) void bandProducts512(const float* const* planes,
                                                                 const float* v, int64_t c,
                                                                 int64_t groups, int64_t sp,
                                                                 int64_t nt, int64_t n, float* m,
                                                                 int64_t mcap) {
  constexpr int64_t kWide = 2 * kBlock;
  const int64_t blocks = (n + kWide - 1) / kWide;
  for (int j = 0; j < kAlpha; ++j) {
    for (int64_t blk = 0; blk < blocks; ++blk) {
      const int64_t q = blk * kWide;
      for (int64_t cb = 0; cb < groups; ++cb) {
        __m512 acc[4][2];
        for (int a = 0; a < 4; ++a) acc[a][0] = acc[a][1] = _mm512_setzero_ps();
        for (int64_t ci = 0; ci < c; ++ci) {
          const int64_t off = (ci * kAlpha + j) * sp + q;
          const float* vb = v + ((j * groups + cb) * c + ci) * KZ * 3 * 4;
          _Pragma("GCC unroll 3") for (int kz = 0; kz < KZ; ++kz) {
            _Pragma("GCC unroll 3") for (int ky = 0; ky < 3; ++ky) {
              const float* up = planes[kz] + off + ky * nt;
              const float* vp = vb + (kz * 3 + ky) * 4;
              const __m512 x0 = _mm512_loadu_ps(up), x1 = _mm512_loadu_ps(up + 16);
              _Pragma("GCC unroll 4") for (int a = 0; a < 4; ++a) {
                const __m512 wv = _mm512_set1_ps(vp[a]);
                acc[a][0] = _mm512_fmadd_ps(x0, wv, acc[a][0]);
                acc[a][1] = _mm512_fmadd_ps(x1, wv, acc[a][1]);
              }
            }
          }
        }
        for (int a = 0; a < 4; ++a) {
          float* mb = m + ((4 * cb + a) * kAlpha + j) * mcap + q;
          _mm512_store_ps(mb, acc[a][0]);
          _mm512_store_ps(mb + 16, acc[a][1]);
        }
      }
    }
  }
}

template <int KZ>
__attribute__((target("avx2,fma"))) void winogradBand(const float* const* planes, const float* v,
                                                      float* out, int64_t c, int64_t groups,
                                                      int64_t sp, int64_t nt, int64_t n,
                                                      int64_t plane_out, float* m, int64_t mcap,
                                                      const Epilogue& ep) {
  if (avx512Active())
    bandProducts512<KZ>(planes, v, c, groups, sp, nt, n, m, mcap);
  else
    bandProducts<KZ>(planes, v, c, groups, sp, nt, n, m, mcap);
  const __m256 c2 = _mm256_set1_ps(2.0f), c4 = _mm256_set1_ps(4.0f), c8 = _mm256_set1_ps(8.0f);
  for (int64_t o = 0; o < 4 * groups; ++o) {
    const float* mo = m + o * kAlpha * mcap;  // component j at + j mcap
    float* dst = out + o * plane_out;
    const __m256 scale = _mm256_set1_ps(ep.scale ? ep.scale[o] : 1.0f);
    const __m256 shift = _mm256_set1_ps(ep.shift ? ep.shift[o] : 0.0f);
    const __m256 zero = _mm256_setzero_ps();
    for (int64_t t = 0; t < n; t += 8) {
      __m256 mj[kAlpha];
      for (int j = 0; j < kAlpha; ++j) mj[j] = _mm256_load_ps(mo + j * mcap + t);
      const __m256 s12 = _mm256_add_ps(mj[1], mj[2]), d12 = _mm256_sub_ps(mj[1], mj[2]);
      const __m256 s34 = _mm256_add_ps(mj[3], mj[4]), d34 = _mm256_sub_ps(mj[3], mj[4]);
      __m256 y[4], r[4];
      y[0] = _mm256_add_ps(_mm256_add_ps(mj[0], s12), s34);
      y[1] = _mm256_fmadd_ps(c2, d34, d12);
      y[2] = _mm256_fmadd_ps(c4, s34, s12);
      y[3] = _mm256_add_ps(_mm256_fmadd_ps(c8, d34, d12), mj[5]);
      transpose4x8(y, r);
      float* q = dst + kTile * t;
      const bool full = t + 8 <= n;
      const size_t bytes = sizeof(float) * static_cast<size_t>(kTile * (full ? 8 : n - t));
      alignas(32) float tmp[32];
      if (ep.accumulate) {
        // out + conv, as y.add_(conv) would add: IEEE addition commutes, the same bits
        if (!full) {
          std::fill(tmp, tmp + 32, 0.0f);  // the lanes past the row's end: never stored
          std::memcpy(tmp, q, bytes);
        }
        for (int i = 0; i < 4; ++i)
          r[i] =
              _mm256_add_ps(full ? _mm256_loadu_ps(q + 8 * i) : _mm256_load_ps(tmp + 8 * i), r[i]);
      }
      if (ep.scale) {
        // as affineReluPlane's a * x + b (contracted to one FMA) and std::max(., 0): max_ps
        // returns its second operand for a NaN, so a NaN stays NaN
        for (int i = 0; i < 4; ++i) {
          r[i] = _mm256_fmadd_ps(scale, r[i], shift);
          if (ep.relu) r[i] = _mm256_max_ps(zero, r[i]);
        }
      }
      if (full) {
        for (int i = 0; i < 4; ++i) _mm256_storeu_ps(q + 8 * i, r[i]);
      } else {
        for (int i = 0; i < 4; ++i) _mm256_store_ps(tmp + 8 * i, r[i]);
        std::memcpy(q, tmp, bytes);
      }
    }
  }
}

// The weights transformed along x: V[j][cb][ci][kz][ky][a] = sum_k G[j][k] w[4 cb +
// a][ci][kz][ky][k] (weight [Co, C, (3,) 3, 3], contiguous; kz_taps 3 in 3D, 1 in 2D).
std::vector<float> transformedWeights(const torch::Tensor& weight, int kz_taps) {
  const int64_t co = weight.size(0), c = weight.size(1), groups = co / 4;
  static constexpr float kG[kAlpha][3] = {{0.25f, 0.0f, 0.0f},
                                          {-1.0f / 6, -1.0f / 6, -1.0f / 6},
                                          {-1.0f / 6, 1.0f / 6, -1.0f / 6},
                                          {1.0f / 24, 1.0f / 12, 1.0f / 6},
                                          {1.0f / 24, -1.0f / 12, 1.0f / 6},
                                          {0.0f, 0.0f, 1.0f}};
  const auto wc = weight.contiguous();
  const float* wp = wc.data_ptr<float>();
  std::vector<float> v(static_cast<size_t>(co * c * kz_taps * 3 * kAlpha));
  for (int64_t o = 0; o < co; ++o)
    for (int64_t ci = 0; ci < c; ++ci)
      for (int kz = 0; kz < kz_taps; ++kz)
        for (int ky = 0; ky < 3; ++ky) {
          const float* g = wp + ((o * c + ci) * kz_taps + kz) * 9 + ky * 3;
          for (int j = 0; j < kAlpha; ++j)
            v[(((j * groups + o / 4) * c + ci) * kz_taps + kz) * 3 * 4 + ky * 4 + o % 4] =
                kG[j][0] * g[0] + kG[j][1] * g[1] + kG[j][2] * g[2];
        }
  return v;
}

// How conv3x3 cuts its work: the input's shape and the bands, parts and buffer sizes.
struct BandPlan {
  bool three_d;
  int kz_taps;
  int64_t b, c, d, h, w, co, nt, groups;
  int64_t rows, bands, sp, mcap, parts;
};

BandPlan planBands(const torch::Tensor& x, const torch::Tensor& weight) {
  BandPlan p;
  p.three_d = weight.dim() == 5;
  p.kz_taps = p.three_d ? 3 : 1;
  p.b = x.size(0), p.c = x.size(1), p.d = p.three_d ? x.size(2) : 1;
  p.h = x.size(-2), p.w = x.size(-1), p.co = weight.size(0), p.nt = p.w / kTile;
  p.groups = weight.size(0) / 4;
  // Bands of rows of at most kChunk tiles (at least one row); with fewer bands x batch than
  // threads, the depth is split too (each part transforms its own KZ - 1 halo planes). Either
  // way every output is summed in the same order: the bits do not depend on the split.
  p.rows = std::min(p.h, std::max<int64_t>(1, kChunk / p.nt));
  p.bands = (p.h + p.rows - 1) / p.rows;
  // Reads reach (rows + 2) nt + 31 (bandProducts512's 32-tile blocks; bandProducts' reach 15).
  p.sp = ((p.rows + 2) * p.nt + 2 * kBlock + 7) / 8 * 8;
  p.mcap = (p.rows * p.nt + 2 * kBlock - 1) / (2 * kBlock) * (2 * kBlock);
  const int64_t threads = at::get_num_threads(), base = p.b * p.bands;
  p.parts = base >= threads ? 1 : std::min(p.d, (threads + base - 1) / base);
  return p;
}

// conv3x3's output, and its epilogue: epilogue.add itself (checked to be the output's shape) or a
// new tensor, and the per-channel scale and shift (checked to be one value per output channel).
torch::Tensor outputWithEpilogue(const torch::Tensor& x, const BandPlan& p,
                                 const ConvEpilogue& epilogue, Epilogue& ep) {
  torch::Tensor out;
  if (epilogue.add.defined()) {
    TORCH_CHECK(epilogue.add.scalar_type() == torch::kFloat && epilogue.add.is_contiguous() &&
                    epilogue.add.dim() == x.dim() && epilogue.add.size(0) == p.b &&
                    epilogue.add.size(1) == p.co && epilogue.add.size(-1) == p.w &&
                    epilogue.add.size(-2) == p.h && (!p.three_d || epilogue.add.size(2) == p.d),
                "winogradConv: the tensor to add into must be the output's shape, contiguous "
                "float, got ",
                epilogue.add.sizes());
    out = epilogue.add;
    ep.accumulate = true;
  } else {
    out = p.three_d ? torch::empty({p.b, p.co, p.d, p.h, p.w}, x.options())
                    : torch::empty({p.b, p.co, p.h, p.w}, x.options());
  }
  if (epilogue.scale) {
    TORCH_CHECK(epilogue.shift && static_cast<int64_t>(epilogue.scale->size()) == p.co &&
                    static_cast<int64_t>(epilogue.shift->size()) == p.co,
                "winogradConv: scale and shift need one value per output channel (", p.co, ")");
    ep.scale = epilogue.scale->data();
    ep.shift = epilogue.shift->data();
    ep.relu = epilogue.relu;
  }
  return out;
}

// Tasks [begin, end) of conv3x3 (task i: part i % parts of band (i / parts) % bands of batch
// element i / (parts * bands)): each output plane of the task's depth range from the U ring of
// the KZ input planes it reads, transformed as the planes come in.
void convBands(const BandPlan& p, const float* xp, const float* v, float* op, const Epilogue& ep,
               const torch::TensorOptions& options, int64_t begin, int64_t end) {
  const int64_t c = p.c, d = p.d, h = p.h, nt = p.nt, sp = p.sp, plane_in = h * p.w;
  const int kz_taps = p.kz_taps;
  // c10's allocator: 64-byte aligned
  auto ring = torch::empty({kz_taps, c, kAlpha, sp}, options);
  auto mt = torch::empty({p.co * kAlpha * p.mcap}, options);
  std::vector<float> pad(static_cast<size_t>(p.w + 40));
  float* rp = ring.data_ptr<float>();
  float* m = mt.data_ptr<float>();
  for (int64_t i = begin; i < end; ++i) {
    const int64_t part = i % p.parts, band = (i / p.parts) % p.bands, bi = i / (p.parts * p.bands);
    const int64_t y0 = band * p.rows, y1 = std::min(h, y0 + p.rows);
    const int64_t z0 = part * d / p.parts, z1 = (part + 1) * d / p.parts;
    int64_t held[3] = {-1, -1, -1};  // the U plane in each ring slot
    for (int64_t z = z0; z < z1; ++z) {
      const float* planes[3];
      for (int kz = 0; kz < kz_taps; ++kz) {
        const int64_t zp = z + kz, slot = zp % kz_taps;  // zp: padded plane (input zp - 1 in 3D)
        float* dst = rp + slot * c * kAlpha * sp;
        if (held[slot] != zp) {
          const int64_t zin = p.three_d ? zp - 1 : zp;
          for (int64_t ci = 0; ci < c; ++ci) {
            const float* src =
                zin >= 0 && zin < d ? xp + ((bi * c + ci) * d + zin) * plane_in : nullptr;
            transformBand(src, h, nt, y0, y1, dst + ci * kAlpha * sp, sp, pad.data());
          }
          held[slot] = zp;
        }
        planes[kz] = dst;
      }
      float* ob = op + (bi * p.co * d + z) * plane_in + kTile * y0 * nt;  // channel stride d HW
      const int64_t n = (y1 - y0) * nt;
      if (p.three_d)
        winogradBand<3>(planes, v, ob, c, p.groups, sp, nt, n, d * plane_in, m, p.mcap, ep);
      else
        winogradBand<1>(planes, v, ob, c, p.groups, sp, nt, n, d * plane_in, m, p.mcap, ep);
    }
  }
}

torch::Tensor conv3x3(const torch::Tensor& input, const torch::Tensor& weight,
                      const ConvEpilogue& epilogue) {
  TORCH_CHECK(winogradShapeOk(input, weight, 1, 1, 1),
              "winogradConv3x3: needs float CPU [B,C,(D,)H,W] with W % 4 == 0 and a 3x3(x3) "
              "weight of a multiple of 4 outputs, got ",
              input.sizes(), " and ", weight.sizes());
  TORCH_CHECK(hasAvx2Fma(), "winogradConv: this CPU has no AVX2 + FMA");
  const auto x = input.contiguous();
  const BandPlan p = planBands(x, weight);
  const std::vector<float> v = transformedWeights(weight, p.kz_taps);
  Epilogue ep;
  torch::Tensor out = outputWithEpilogue(x, p, epilogue, ep);
  float* op = out.data_ptr<float>();
  const float* xp = x.data_ptr<float>();
  at::parallel_for(0, p.b * p.bands * p.parts, 1, [&](int64_t begin, int64_t end) {
    convBands(p, xp, v.data(), op, ep, x.options(), begin, end);
  });
  return out;
}

torch::Tensor conv5x5Stride2(const torch::Tensor& input, const torch::Tensor& weight,
                             const ConvEpilogue& epilogue) {
  TORCH_CHECK(winograd5x5Stride2ShapeOk(input, weight, 2, 2, 1),
              "winogradConv5x5Stride2: needs float CPU [B,C,H,W] with H even, W % 8 == 0 and a "
              "5x5 weight of a multiple of 4 outputs, got ",
              input.sizes(), " and ", weight.sizes());
  const auto x = input.contiguous();
  const int64_t b = x.size(0), c = x.size(1), h = x.size(2), w = x.size(3), co = weight.size(0);
  const int64_t hh = h / 2, wh = w / 2;
  // Output (Y, X) reads input rows 2Y + ky - 2, ky = 2(a + 1) + p for a in {-1, 0, 1}: phase p of
  // space-to-depth row Y + a (ky = 5 is the padding's zero), and likewise along x.
  const auto w3 = torch::constant_pad_nd(weight, {0, 1, 0, 1})
                      .view({co, c, 3, 2, 3, 2})
                      .permute({0, 1, 3, 5, 2, 4})
                      .reshape({co, 4 * c, 3, 3});
  auto s2d = torch::empty({b, 4 * c, hh, wh}, x.options());
  const float* xp = x.data_ptr<float>();
  float* sp = s2d.data_ptr<float>();
  // LibTorch's pixel_unshuffle took ~0.9 ms on GC-Net's [2,3,240,320], this ~0.1.
  at::parallel_for(0, b * c * hh, 1, [&](int64_t begin, int64_t end) {
    for (int64_t i = begin; i < end; ++i) {
      const int64_t y = i % hh, bc = i / hh;
      for (int p = 0; p < 2; ++p) {
        const float* src = xp + (bc * h + 2 * y + p) * w;
        float* d0 = sp + ((bc * 4 + 2 * p) * hh + y) * wh;
        float* d1 = d0 + hh * wh;  // q = 1
        for (int64_t xx = 0; xx < wh; ++xx) {
          d0[xx] = src[2 * xx];
          d1[xx] = src[2 * xx + 1];
        }
      }
    }
  });
  return conv3x3(s2d, w3, epilogue);
}
}  // namespace

torch::Tensor winogradConv3x3(const torch::Tensor& input, const torch::Tensor& weight) {
  return conv3x3(input, weight, {});
}

torch::Tensor winogradConv5x5Stride2(const torch::Tensor& input, const torch::Tensor& weight) {
  return conv5x5Stride2(input, weight, {});
}

bool winogradServes(const torch::Tensor& input, const torch::Tensor& weight, int64_t stride,
                    int64_t padding, int64_t dilation) {
  if (!winogradEnabled() || !fastOpsEnabled() || !hasAvx2Fma() || bf16Conv3dActive()) return false;
  if (at::GradMode::is_enabled() && (input.requires_grad() || weight.requires_grad())) return false;
  return winogradShapeOk(input, weight, stride, padding, dilation) ||
         winograd5x5Stride2ShapeOk(input, weight, stride, padding, dilation);
}

torch::Tensor winogradConv(const torch::Tensor& input, const torch::Tensor& weight, int64_t stride,
                           const ConvEpilogue& epilogue) {
  TORCH_CHECK(stride == 1 || stride == 2, "winogradConv: stride must be 1 or 2, got ", stride);
  return stride == 1 ? conv3x3(input, weight, epilogue) : conv5x5Stride2(input, weight, epilogue);
}

}  // namespace bayes_stereo::core
