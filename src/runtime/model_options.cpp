#include "bayes_stereo/runtime/model_options.hpp"

#include <nlohmann/json.hpp>

#include "bayes_stereo/runtime/error.hpp"

namespace bayes_stereo::core {

std::string variantName(Variant v) {
  switch (v) {
    case Variant::kGcNet:
      return "gcnet";
    case Variant::kGcNetAleatoric:
      return "gcnet_aleatoric";
    case Variant::kProbabilistic:
      return "probabilistic";
  }
  return "unknown";
}

Variant parseVariant(const std::string& name) {
  if (name == "gcnet") return Variant::kGcNet;
  if (name == "gcnet_aleatoric") return Variant::kGcNetAleatoric;
  if (name == "probabilistic") return Variant::kProbabilistic;
  throw ConfigError("unknown variant '" + name +
                    "' (expected gcnet, gcnet_aleatoric or probabilistic)");
}

namespace {
void require(bool ok, const std::string& field, const std::string& value, const std::string& why) {
  if (!ok) throw ConfigError("ModelOptions." + field + " = " + value + ": " + why);
}
}  // namespace

int ModelOptions::sizeMultiple() const { return cost_volume_scale << hourglass_levels; }

void ModelOptions::validate() const {
  require(features >= 1 && features <= 512, "features", std::to_string(features),
          "must be in [1, 512]");
  require(volume_features >= 1 && volume_features <= 512, "volume_features",
          std::to_string(volume_features), "must be in [1, 512]");
  require(residual_blocks >= 0 && residual_blocks <= 32, "residual_blocks",
          std::to_string(residual_blocks), "must be in [0, 32]");
  require(cost_volume_scale == 2 || cost_volume_scale == 4, "cost_volume_scale",
          std::to_string(cost_volume_scale), "must be 2 or 4");
  require(hourglass_levels >= 1 && hourglass_levels <= 4, "hourglass_levels",
          std::to_string(hourglass_levels), "must be in [1, 4]");
  const int step = cost_volume_scale << hourglass_levels;
  require(max_disparity >= step && max_disparity % step == 0, "max_disparity",
          std::to_string(max_disparity),
          "must be a positive multiple of cost_volume_scale * 2^hourglass_levels = " +
              std::to_string(step));
  require(prior_sigma > 0.0 && prior_sigma < 100.0, "prior_sigma", std::to_string(prior_sigma),
          "must be in (0, 100)");
  require(posterior_sigma_init > 0.0 && posterior_sigma_init < 10.0, "posterior_sigma_init",
          std::to_string(posterior_sigma_init), "must be in (0, 10)");
  require(refine_blocks >= 0 && refine_blocks <= 8, "refine_blocks", std::to_string(refine_blocks),
          "must be in [0, 8]");
  require(!preset.empty(), "preset", "\"\"", "must not be empty");
}

ModelOptions ModelOptions::paper(Variant v) {
  ModelOptions o;
  o.variant = v;
  o.preset = "paper";
  o.features = 32;
  o.volume_features = 32;
  o.residual_blocks = 8;
  o.cost_volume_scale = 2;
  o.max_disparity = 192;
  o.hourglass_levels = 4;
  return o;
}

ModelOptions ModelOptions::fast(Variant v) {
  ModelOptions o;  // the defaults are the fast preset
  o.variant = v;
  return o;
}

ModelOptions ModelOptions::tiny(Variant v) {
  ModelOptions o;
  o.variant = v;
  o.preset = "tiny";
  o.features = 4;
  o.volume_features = 4;
  o.residual_blocks = 1;
  o.cost_volume_scale = 4;
  o.max_disparity = 16;
  o.hourglass_levels = 2;
  return o;
}

ModelOptions ModelOptions::fromPreset(const std::string& name, Variant v) {
  if (name == "paper") return paper(v);
  if (name == "fast") return fast(v);
  if (name == "tiny") return tiny(v);
  throw ConfigError("unknown preset '" + name + "' (expected paper, fast or tiny)");
}

std::string ModelOptions::toJson() const {
  nlohmann::json j;
  j["variant"] = variantName(variant);
  j["preset"] = preset;
  j["features"] = features;
  j["volume_features"] = volume_features;
  j["residual_blocks"] = residual_blocks;
  j["cost_volume_scale"] = cost_volume_scale;
  j["max_disparity"] = max_disparity;
  j["hourglass_levels"] = hourglass_levels;
  j["prior_sigma"] = prior_sigma;
  j["posterior_sigma_init"] = posterior_sigma_init;
  if (hints) j["hints"] = true;  // only when set: older readers keep reading hint-free models
  if (refine_blocks > 0) j["refine_blocks"] = refine_blocks;  // likewise
  return j.dump();
}

ModelOptions ModelOptions::fromJson(const std::string& text) {
  ModelOptions o;
  try {
    const auto j = nlohmann::json::parse(text);
    o.variant = parseVariant(j.at("variant").get<std::string>());
    o.preset = j.at("preset").get<std::string>();
    o.features = j.at("features").get<int>();
    o.volume_features = j.at("volume_features").get<int>();
    o.residual_blocks = j.at("residual_blocks").get<int>();
    o.cost_volume_scale = j.at("cost_volume_scale").get<int>();
    o.max_disparity = j.at("max_disparity").get<int>();
    o.hourglass_levels = j.at("hourglass_levels").get<int>();
    o.prior_sigma = j.at("prior_sigma").get<double>();
    o.posterior_sigma_init = j.at("posterior_sigma_init").get<double>();
    o.hints = j.value("hints", false);
    o.refine_blocks = j.value("refine_blocks", 0);
  } catch (const nlohmann::json::exception& e) {
    throw ConfigError(std::string("model options JSON is malformed: ") + e.what());
  }
  o.validate();
  return o;
}

bool ModelOptions::operator==(const ModelOptions& o) const {
  // preset is a label: two identical architectures match whatever they are called.
  return variant == o.variant && features == o.features && volume_features == o.volume_features &&
         residual_blocks == o.residual_blocks && cost_volume_scale == o.cost_volume_scale &&
         max_disparity == o.max_disparity && hourglass_levels == o.hourglass_levels &&
         prior_sigma == o.prior_sigma && posterior_sigma_init == o.posterior_sigma_init &&
         hints == o.hints && refine_blocks == o.refine_blocks;
}

}  // namespace bayes_stereo::core
