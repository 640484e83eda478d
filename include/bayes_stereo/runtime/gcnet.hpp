#pragma once

#include <torch/torch.h>

#include "bayes_stereo/runtime/bayes_conv.hpp"
#include "bayes_stereo/runtime/cost_regularizer.hpp"
#include "bayes_stereo/runtime/deconv3d.hpp"
#include "bayes_stereo/runtime/model_options.hpp"

namespace bayes_stereo::core {

/// \brief Output of one GC-Net forward at the (padded) input resolution.
struct GcNetOutput {
  torch::Tensor disparity;  ///< [B,H,W], px
  torch::Tensor log_var;    ///< [B,H,W], s = log of the Laplace scale b (px); undefined for gcnet
};

/// \brief Shared-weight residual 2D feature extractor (one tower for both views).
class FeatureTowerImpl : public torch::nn::Module {
 public:
  explicit FeatureTowerImpl(const ModelOptions& o);
  /// image [B,3,H,W] -> features [B,F,H/s,W/s] with s = cost_volume_scale.
  torch::Tensor forward(const torch::Tensor& image, SampleContext& ctx);

 private:
  std::vector<BayesConv> down_;
  std::vector<torch::nn::BatchNorm2d> down_bn_;
  std::vector<BayesConv> res_;
  std::vector<torch::nn::BatchNorm2d> res_bn_;
  BayesConv out_{nullptr};
};
TORCH_MODULE(FeatureTower);

/// \brief Residual refinement at the soft-argmin's resolution (ModelOptions::refine_blocks > 0).
///
/// Input channels: the left image (average-pooled to the head's resolution, 3), the disparity
/// divided by max_disparity (1) and, with the aleatoric head, the log scale (1). A 3x3 Bayesian
/// conv to F channels and ReLU, refine_blocks residual blocks (two dilated 3x3 Bayesian convs with
/// ReLU, added to their input, as the feature tower's blocks; no BatchNorm), then a 3x3 Bayesian
/// conv to 1 channel: the residual of the disparity in px. The log scale passes unchanged (a
/// second output channel for its residual was tried: it learnt the synthetic steps' larger errors
/// and tripled the mean aleatoric sigma on Middlebury, docs/history/2026-12-accuracy-recipe.md).
/// The last conv's means start at zero, so a fresh refinement passes its input through unchanged.
class RefinementImpl : public torch::nn::Module {
 public:
  explicit RefinementImpl(const ModelOptions& o);
  /// image [B,3,h,w]; in.disparity [B,h,w] px; in.log_var [B,h,w] when the model is aleatoric.
  GcNetOutput forward(const torch::Tensor& image, const GcNetOutput& in, SampleContext& ctx);
  /// Dilation of residual block `block` (both its convs): 1, 2, 4, 8, then 1.
  static int64_t dilationOf(int block) { return block < 4 ? int64_t{1} << block : 1; }
  /// The input's channel count: 4, or 5 with the aleatoric head.
  int64_t inputChannels() const { return aleatoric_ ? 5 : 4; }

 private:
  bool aleatoric_;
  double disparity_scale_;  // 1 / max_disparity
  BayesConv first_{nullptr};
  std::vector<BayesConv> res_;
  BayesConv out_{nullptr};
};
TORCH_MODULE(Refinement);

/// \brief What an inference forward reads from the frame alone, not from the weights: the hint
/// volume (undefined without hints) and the cost-volume convs' modulation (costVolumeModulation()
/// of the hints' modulation, or of 1). The same for every Monte-Carlo sample of a frame: made
/// once by GcNetImpl::prepareFrame() and passed to each infer().
struct FrameInputs {
  torch::Tensor vol_hints, modulation;
};

/// \brief (Probabilistic) GC-Net: features, concatenation cost volume, 3D encoder-decoder with
/// skips (CostRegularizer), soft-argmin, optional log-variance volume. Module names are the
/// checkpoint format.
///
/// Two graphs: the training graph (the cost volume composed of differentiable ops, the full
/// soft-argmin; what autograd and Flipout need) and the inference graph (infer(): the volume
/// never built, fused layers, the windowed soft-argmin, optionally the head's resolution). Both
/// compute the same network on the same weights.
///
/// infer() only reads the parameters, so one instance in eval mode may be shared by threads
/// that each pass their own SampleContext.
class GcNetImpl : public torch::nn::Module {
 public:
  explicit GcNetImpl(const ModelOptions& options);
  /// \brief The trainer's forward (and evaluation's): the training graph while the features
  /// record a graph or ctx.mode is kFlipout, else the inference graph (as infer() without its
  /// checks); a trunk frozen under training (TrainOptions::refine_only) so runs the inference
  /// graph before the refinement it trains.
  /// left, right [B,3,H,W], normalised, H and W multiples of options().sizeMultiple().
  /// hints [B,1,H,W] disparity hints in px at the input resolution, 0 = no hint; only read when
  /// options().hints (an undefined tensor = no hints at all).
  /// `frame`: prepareFrame(left, hints), read only by the inference graph (made when null).
  GcNetOutput forward(const torch::Tensor& left, const torch::Tensor& right, SampleContext& ctx,
                      const torch::Tensor& hints = {}, const FrameInputs* frame = nullptr);
  /// \brief The inference graph, without gradient (a NoGradGuard inside): the runtime's
  /// forward. Arguments as forward(); ctx.mode kMean or kSampled (kFlipout is training's:
  /// c10::Error). Reads ctx.softargmin_window and ctx.head_resolution. Thread-safe in eval mode.
  GcNetOutput infer(const torch::Tensor& left, const torch::Tensor& right, SampleContext& ctx,
                    const torch::Tensor& hints = {}, const FrameInputs* frame = nullptr);
  /// The frame's inputs of an inference forward on `left`'s shape with these hints (as forward).
  FrameInputs prepareFrame(const torch::Tensor& left, const torch::Tensor& hints) const;
  /// Sum of the closed-form KL of every Bayesian layer (0 for deterministic variants).
  torch::Tensor kl() const;
  /// Number of weights in Bayesian layers (each has a mean and a std).
  int64_t numBayesianWeights() const;
  const ModelOptions& options() const { return options_; }
  /// [B,2F,D/s,H/s,W/s] concatenation cost volume: level d pairs left x with right x - d.
  static torch::Tensor costVolume(const torch::Tensor& fl, const torch::Tensor& fr, int64_t levels);
  /// \brief The 3D network's input in one pass, for inference: costVolume(fl, fr, levels) with its
  /// 2F feature channels times `modulation` ([B,1,D/s,H/s,W/s], undefined = 1), followed by the
  /// channels of `extra` ([B,k,D/s,H/s,W/s], undefined = none), as a `dtype` (kFloat or kBFloat16)
  /// tensor. Equal, to the bit, to cat({costVolume(fl, fr, levels) * modulation, extra}, 1)
  /// converted to `dtype` (the products are formed in float), without the intermediate volumes
  /// (the composed ops write the volume three times). Not differentiable: fl and fr must not
  /// require grad (training uses the composed ops). fl, fr: float [B,F,H/s,W/s] of one shape.
  static torch::Tensor modulatedCostVolume(const torch::Tensor& fl, const torch::Tensor& fr,
                                           int64_t levels, const torch::Tensor& modulation,
                                           const torch::Tensor& extra,
                                           torch::ScalarType dtype = torch::kFloat);
  /// [B,2,D/s,H/s,W/s] hint channels from full-resolution hints [B,1,H,W] (px, 0 = none): a unit
  /// Gaussian (std 1 level) around the block's mean hint, and the block's validity (1 when at least
  /// half of its s x s pixels are hinted and they agree within s px), both 0 where invalid.
  static torch::Tensor hintVolume(const torch::Tensor& hints, int64_t scale, int64_t levels);
  /// [B,1,D/s,H/s,W/s] feature modulation of Poggi et al. (CVPR 2019), 1 - v + k G(d) with k = 10,
  /// from a hintVolume(): the factor the cost volume's feature channels are multiplied by.
  static torch::Tensor hintModulation(const torch::Tensor& hint_volume);
  /// Number of cost-volume channels the first 3D convs read: 2F, plus 2 with hints.
  int64_t volumeChannels() const { return 2 * options_.features + (options_.hints ? 2 : 0); }

 private:
  /// D/s: the cost volume's disparity levels.
  int64_t volumeLevels() const { return options_.max_disparity / options_.cost_volume_scale; }
  /// Both views through the one tower: [2B,F,H/s,W/s], the left view's features first.
  torch::Tensor features(const torch::Tensor& left, const torch::Tensor& right, SampleContext& ctx);
  /// The graphs from features() `both` on: the output at the input resolution (the inference
  /// graph's at the head's with ctx.head_resolution).
  GcNetOutput trainingGraph(const torch::Tensor& left, const torch::Tensor& both,
                            const torch::Tensor& hints, SampleContext& ctx);
  GcNetOutput inferenceGraph(const torch::Tensor& left, const torch::Tensor& both,
                             const torch::Tensor& hints, const FrameInputs* frame,
                             SampleContext& ctx);
  /// The training graph's cost volume [B,volumeChannels(),D/s,H/s,W/s] (hints modulated in).
  torch::Tensor trainingVolume(const torch::Tensor& fl, const torch::Tensor& fr,
                               const torch::Tensor& left, const torch::Tensor& hints) const;
  /// The inference graph's head: disparity (px) and log scale at the head's resolution.
  GcNetOutput inferenceHead(const torch::Tensor& z, SampleContext& ctx);
  /// The refinement's output (`in` when the model has none).
  GcNetOutput refined(const torch::Tensor& left, GcNetOutput in, SampleContext& ctx);
  /// The maps bilinearly upsampled to left's size (unchanged when headScale() is 1).
  GcNetOutput atInputResolution(const torch::Tensor& left, GcNetOutput in) const;

  ModelOptions options_;
  FeatureTower tower_{nullptr};
  /// Owns the 3D layers, but is not registered itself: its layers are registered on GcNet
  /// under their own names ("volume0_a", "up0_bn", ...), the names checkpoints have always had
  /// (registering both would list every parameter twice, to the optimiser too). So its own
  /// is_training() is not kept (nothing reads it); its BatchNorms' is, through GcNet.
  CostRegularizer regularizer_{nullptr};
  Deconv3d head_{nullptr};
  Refinement refine_{nullptr};  // only when options_.refine_blocks > 0
  std::vector<BayesConv> bayes_layers_;
};
TORCH_MODULE(GcNet);

}  // namespace bayes_stereo::core
