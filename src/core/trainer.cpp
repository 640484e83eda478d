#include "bayes_stereo/core/trainer.hpp"

#include "bayes_stereo/core/error.hpp"
#include "bayes_stereo/core/estimator.hpp"

namespace bayes_stereo::core {

void TrainOptions::validate() const {
  if (!(learning_rate > 0.0 && learning_rate < 1.0))
    throw ConfigError("TrainOptions.learning_rate = " + std::to_string(learning_rate) +
                      ": must be in (0, 1)");
  if (crop_width < 32 || crop_height < 32)
    throw ConfigError("TrainOptions.crop = " + std::to_string(crop_width) + "x" +
                      std::to_string(crop_height) + ": must be at least 32x32");
  if (planned_examples < 1)
    throw ConfigError("TrainOptions.planned_examples = " + std::to_string(planned_examples) +
                      ": must be >= 1");
}

double TrainOptions::klDenominator() const {
  return kl_denominator > 0.0 ? kl_denominator
                              : static_cast<double>(planned_examples) * crop_width * crop_height;
}

torch::Tensor maskedL1(const torch::Tensor& d, const torch::Tensor& gt, const torch::Tensor& mask) {
  return ((d - gt).abs() * mask).sum() / mask.sum().clamp_min(1.0);
}

torch::Tensor kendallLoss(const torch::Tensor& d, const torch::Tensor& s, const torch::Tensor& gt,
                          const torch::Tensor& mask) {
  const auto per_pixel = 0.5 * torch::exp(-s) * (d - gt).abs() + 0.5 * s;
  return (per_pixel * mask).sum() / mask.sum().clamp_min(1.0);
}

Trainer::Trainer(GcNet net, const TrainOptions& options)
    : net_(std::move(net)),
      options_(options),
      optimizer_(net_->parameters(), torch::optim::RMSpropOptions(options.learning_rate)) {
  options_.validate();
}

TrainStepStats Trainer::lossOf(const GcNetOutput& out, const torch::Tensor& gt,
                               const torch::Tensor& mask, bool with_kl, torch::Tensor* total) {
  TrainStepStats st;
  const bool aleatoric = net_->options().hasAleatoric();
  auto data = aleatoric ? kendallLoss(out.disparity, out.log_var, gt, mask)
                        : maskedL1(out.disparity, gt, mask);
  auto loss = data;
  if (with_kl && net_->options().isBayesian()) {
    auto kl = net_->kl() / options_.klDenominator();
    st.kl = kl.item<double>();
    loss = loss + kl;
  }
  st.data_loss = data.item<double>();
  st.loss = loss.item<double>();
  st.epe = maskedL1(out.disparity.detach(), gt, mask).item<double>();
  if (total) *total = loss;
  return st;
}

TrainStepStats Trainer::step(const torch::Tensor& left, const torch::Tensor& right,
                             const torch::Tensor& gt, const torch::Tensor& mask) {
  net_->train();
  SampleContext ctx;
  ctx.mode = net_->options().isBayesian() ? SampleMode::kFlipout : SampleMode::kMean;
  // The noise of step k depends only on (seed, k): a resumed run draws exactly the same.
  ctx.generator = at::make_generator<at::CPUGeneratorImpl>(
      sampleSeed(options_.seed ^ 0x7472616eULL, static_cast<std::uint64_t>(steps_)));
  auto out = net_->forward(left, right, ctx);
  torch::Tensor loss;
  auto st = lossOf(out, gt, mask, true, &loss);
  optimizer_.zero_grad();
  loss.backward();
  optimizer_.step();
  ++steps_;
  return st;
}

TrainStepStats Trainer::evaluate(const torch::Tensor& left, const torch::Tensor& right,
                                 const torch::Tensor& gt, const torch::Tensor& mask) {
  torch::NoGradGuard no_grad;
  net_->eval();
  SampleContext ctx;  // mean weights
  auto out = net_->forward(left, right, ctx);
  auto st = lossOf(out, gt, mask, false, nullptr);
  net_->train();
  return st;
}

void Trainer::saveOptimizer(const std::string& path) { torch::save(optimizer_, path); }
void Trainer::loadOptimizer(const std::string& path) { torch::load(optimizer_, path); }

}  // namespace bayes_stereo::core
