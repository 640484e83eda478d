#pragma once

#include <cstdint>
#include <string>

namespace bayes_stereo::core {

/// \brief The three networks of the paper's comparison.
enum class Variant {
  kGcNet,           ///< deterministic GC-Net, L1 loss, no uncertainty
  kGcNetAleatoric,  ///< GC-Net with a second (log-variance) output volume: aleatoric only
  kProbabilistic,   ///< aleatoric head + every 2D/3D conv Bayesian: aleatoric and epistemic
};

/// \brief "gcnet", "gcnet_aleatoric" or "probabilistic".
std::string variantName(Variant v);
/// \brief Inverse of variantName(); throws ConfigError naming the unknown string.
Variant parseVariant(const std::string& name);

/// \brief Architecture of a (probabilistic) GC-Net. Plain data; validate() before use.
///
/// The structure is always the paper's: shared-weight residual 2D feature extractor, concatenation
/// cost volume, 3D encoder-decoder with skips, soft-argmin. The knobs size it.
struct ModelOptions {
  Variant variant = Variant::kProbabilistic;
  std::string preset = "fast";  ///< label only ("paper", "fast", "custom", ...)
  int features = 16;            ///< F: 2D feature channels (paper 32)
  int volume_features = 8;      ///< V: 3D channels at the cost-volume level; 2V below, 4V deepest
  int residual_blocks = 4;      ///< 2D residual blocks of two 3x3 convs each (paper 8)
  int cost_volume_scale = 4;    ///< cost volume at 1/scale resolution: 2 (paper) or 4
  int max_disparity = 96;       ///< D in full-resolution px; the volume has D/scale levels
  int hourglass_levels = 3;     ///< stride-2 levels of the 3D encoder (paper 4), 1..4
  double prior_sigma = 0.1;     ///< std of the N(0, s^2) weight prior (probabilistic only)
  double posterior_sigma_init = 1e-3;  ///< initial std of every weight posterior
  /// Guided matching (Poggi et al., CVPR 2019): where a cost-volume block has a disparity hint,
  /// its features are scaled by (1 - v + v 10 G(d)), G a unit Gaussian around the hint, and two
  /// extra channels carry G and the validity v. A hinted model also runs without hints
  /// (all-invalid: the features pass unchanged). Absent from older checkpoints (= false).
  bool hints = false;
  /// Residual refinement (StereoNet-style, Khamis et al. ECCV 2018) at the soft-argmin's
  /// resolution: this many residual blocks of two dilated 3x3 Bayesian 2D convs (dilations 1, 2,
  /// 4, 8, then 1) read the left image, the disparity and the log scale, and add a residual to
  /// the disparity. 0 = none. Absent from older checkpoints (= 0).
  int refine_blocks = 0;

  /// Throws ConfigError naming the field and the value when anything is out of range.
  void validate() const;
  /// Input height and width are padded internally to a multiple of this (px).
  int sizeMultiple() const;
  /// Resolution divisor of the output volume (1 for the paper, 2 when the volume is at 1/4).
  int headScale() const { return cost_volume_scale / 2; }
  bool hasAleatoric() const { return variant != Variant::kGcNet; }
  bool isBayesian() const { return variant == Variant::kProbabilistic; }

  /// The paper's GC-Net: F=32, 8 residual blocks, 1/2-resolution volume over D/2 of D=192, 4
  /// levels.
  static ModelOptions paper(Variant v);
  /// Our 2-core CPU design (docs/design.md): F=16, V=8, 4 residual blocks, 1/4-resolution volume
  /// over D/4 of D=96, 3 levels, soft-argmin at 1/2 resolution.
  static ModelOptions fast(Variant v);
  /// A tiny network for tests (F=4, D=16); same structure.
  static ModelOptions tiny(Variant v);
  /// "paper", "fast" or "tiny"; throws ConfigError otherwise.
  static ModelOptions fromPreset(const std::string& name, Variant v);

  /// Stable text form (JSON) stored in checkpoints; fromJson() validates.
  std::string toJson() const;
  static ModelOptions fromJson(const std::string& json);
  bool operator==(const ModelOptions& o) const;
  bool operator!=(const ModelOptions& o) const { return !(*this == o); }
};

}  // namespace bayes_stereo::core
