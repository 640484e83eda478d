#include "bayes_stereo/runtime/posterior_anchor.hpp"

#include <map>
#include <string>
#include <utility>
#include <vector>

#include "bayes_stereo/runtime/error.hpp"

namespace bayes_stereo::core {

namespace {

/// The Bayesian layers in module order (the order of the KL's sum), with their names.
std::vector<std::pair<std::string, std::shared_ptr<BayesConvImpl>>> bayesianLayers(
    const GcNet& net) {
  std::vector<std::pair<std::string, std::shared_ptr<BayesConvImpl>>> out;
  for (const auto& m : net->named_modules("", false)) {
    auto layer = std::dynamic_pointer_cast<BayesConvImpl>(m.value());
    if (layer && layer->bayesian()) out.emplace_back(m.key(), layer);
  }
  return out;
}

}  // namespace

PosteriorAnchor::PosteriorAnchor(const GcNet& net, const GcNet& start) {
  if (!net || !start) throw ConfigError("PosteriorAnchor: a network is missing");
  const auto ours = bayesianLayers(net), listed = bayesianLayers(start);
  const std::map<std::string, std::shared_ptr<BayesConvImpl>> theirs(listed.begin(), listed.end());
  if (ours.size() != theirs.size())
    throw ConfigError("PosteriorAnchor: the networks have " + std::to_string(ours.size()) +
                      " and " + std::to_string(theirs.size()) +
                      " Bayesian layers: not one architecture");
  torch::NoGradGuard no_grad;
  for (const auto& [name, layer] : ours) {
    const auto it = theirs.find(name);
    if (it == theirs.end() || !it->second->weightMean().sizes().equals(layer->weightMean().sizes()))
      throw ConfigError("PosteriorAnchor: layer '" + name +
                        "' is missing or has another shape in the starting network");
    layers_.push_back(
        {layer, it->second->weightMean().detach().clone(), it->second->sigma().detach().clone()});
  }
}

torch::Tensor PosteriorAnchor::kl() const {
  auto total = torch::zeros({});
  for (const auto& a : layers_)
    total = total + gaussianKlTo(a.layer->weightMean(), a.layer->sigma(), a.mu, a.sigma);
  return total;
}

void keepBatchNormStatistics(torch::nn::Module& module) {
  for (const auto& m : module.modules(true))
    if (dynamic_cast<torch::nn::BatchNorm2dImpl*>(m.get()) ||
        dynamic_cast<torch::nn::BatchNorm3dImpl*>(m.get()))
      m->eval();
}

}  // namespace bayes_stereo::core
