#pragma once

#include <torch/torch.h>

#include <memory>
#include <vector>

#include "bayes_stereo/runtime/bayes_conv.hpp"
#include "bayes_stereo/runtime/gcnet.hpp"

namespace bayes_stereo::core {

/// \brief The KL term of an adaptation whose prior is a trained posterior: KL(q || q_start),
/// summed over the Bayesian layers of `net`, each against the (mu, sigma) its counterpart in
/// `start` had when the anchor was made (detached copies). The posterior a model shipped with is
/// the prior of its adaptation (variational continual learning, Nguyen et al. 2018): a weight
/// moves from where it was in proportion to how unsure that posterior was of it.
class PosteriorAnchor {
 public:
  PosteriorAnchor() = default;
  /// Pairs the layers by name; throws ConfigError when the two networks do not have the same
  /// Bayesian layers of the same shapes (another architecture, an added refinement).
  PosteriorAnchor(const GcNet& net, const GcNet& start);
  /// KL(q || q_start) summed (a scalar with gradient to `net`'s parameters; 0 when empty).
  torch::Tensor kl() const;
  std::size_t layers() const { return layers_.size(); }

 private:
  struct Layer {
    std::shared_ptr<BayesConvImpl> layer;
    torch::Tensor mu, sigma;
  };
  std::vector<Layer> layers_;
};

/// \brief Puts every BatchNorm2d / BatchNorm3d of `module` in eval mode: the layers keep their
/// running statistics (their scale and shift still learn). Call after module.train().
void keepBatchNormStatistics(torch::nn::Module& module);

}  // namespace bayes_stereo::core
