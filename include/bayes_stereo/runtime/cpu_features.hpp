#pragma once

// What the CPU can run (detected once) and the process-wide switches of the fast paths.

namespace bayes_stereo::core {

/// \brief Routes convolutions through oneDNN (at::mkldnn_convolution, with autograd) on CPU.
///
/// LibTorch 1.13 sends few batch-1 3D convs to oneDNN and has none for transposed convs; its
/// native fallback is 6-10x slower here. Disabled: plain at::convolution (the reference).
/// Process-wide; default enabled. Not meant to be flipped while a forward runs.
void setFastOpsEnabled(bool enabled);
bool fastOpsEnabled();

/// \brief Runs the oneDNN 3D convolutions (convNd on 5-D input, convTranspose3dS2) in bfloat16
/// (inputs and weights rounded to bf16, accumulation and output in float). Process-wide; default
/// disabled (docs/history/2026-12-benchmarks-zen5.md has its speed and accuracy). Not meant to be
/// flipped while a forward runs. No effect without oneDNN (setFastOpsEnabled(false)).
void setBf16Conv3dEnabled(bool enabled);
bool bf16Conv3dEnabled();
/// \brief True when this CPU can run oneDNN's bf16 convolutions at all (avx512bw, avx512vl and
/// avx512dq, LibTorch 1.13's check); native bf16 arithmetic (avx512_bf16) is faster still.
bool bf16Conv3dSupported();
/// \brief True when CPU 3D convs will actually run in bf16: enabled, oneDNN on and available,
/// and bf16Conv3dSupported(). Otherwise they run in float, whatever setBf16Conv3dEnabled said.
/// A bf16 input to such a conv is then taken as it is (no second rounding).
bool bf16Conv3dActive();

/// \brief Runs convNd's stride-1 3x3(x3) convs of a multiple of 4 output channels on rows of a
/// multiple of 4 as winogradConv3x3 (F(4,3) along x: half the multiply-adds) where the direct
/// paths would take them, no gradient and AVX2 + FMA. Process-wide; default enabled. Not meant
/// to be flipped while a forward runs. Off: oneDNN or the direct loop, as before.
void setWinogradEnabled(bool enabled);
bool winogradEnabled();

/// \brief True when this CPU runs the direct AVX2 + FMA loops (direct_conv.cpp, fast_ops.cpp,
/// volume_conv.cpp, winograd_conv.cpp),
/// compiled for it whatever the baseline.
bool hasAvx2Fma();

/// \brief Runs the widest of those loops 16 floats at a time with AVX-512F where the CPU has it
/// (the Winograd products, the cost-volume convs' projections and sums, the direct transposed
/// conv): every output is the same multiply-adds in the same order as in the AVX2 loops, so the
/// bits do not change. Process-wide; default enabled. Each loop reads the switch once, as it
/// starts; not meant to be flipped while a forward runs. Off: the AVX2 loops.
void setAvx512Enabled(bool enabled);
bool avx512Enabled();
/// \brief True when this CPU has AVX-512F as well as AVX2 + FMA.
bool hasAvx512();
/// \brief avx512Enabled() && hasAvx512(): the AVX-512 loops run.
bool avx512Active();

}  // namespace bayes_stereo::core
