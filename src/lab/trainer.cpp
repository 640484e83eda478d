#include "bayes_stereo/lab/trainer.hpp"

#include <cmath>
#include <utility>

#include "bayes_stereo/runtime/error.hpp"
#include "bayes_stereo/runtime/estimator.hpp"
#include "bayes_stereo/runtime/posterior_anchor.hpp"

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
  if (!(lr_final >= 0.0 && lr_final < 1.0))
    throw ConfigError("TrainOptions.lr_final = " + std::to_string(lr_final) +
                      ": must be in [0, 1)");
  if (!(kl_weight > 0.0 && kl_weight <= 1e6))
    throw ConfigError("TrainOptions.kl_weight = " + std::to_string(kl_weight) +
                      ": must be in (0, 1e6]");
  if (decay_start < 0 || warmup_steps < 0 || warmup_from < 0)
    throw ConfigError("TrainOptions: decay_start, warmup_steps and warmup_from must be >= 0");
  for (const auto& [name, p] :
       {std::pair<const char*, double>{"asymmetric_jitter", asymmetric_jitter},
        {"eraser", eraser},
        {"hint_dropout", hint_dropout},
        {"hint_corruption", hint_corruption},
        {"textureless", textureless},
        {"camouflage", camouflage}})
    if (!(p >= 0.0 && p <= 1.0))
      throw ConfigError(std::string("TrainOptions.") + name + " = " + std::to_string(p) +
                        ": must be a probability in [0, 1]");
}

TrainOptions::KlScale parseKlScale(const std::string& name) {
  if (name == "pixel") return TrainOptions::KlScale::kPixel;
  if (name == "image") return TrainOptions::KlScale::kImage;
  throw ConfigError("unknown KL scaling '" + name + "' (expected pixel or image)");
}

double TrainOptions::klDenominator() const {
  if (kl_denominator > 0.0) return kl_denominator;
  const double examples = static_cast<double>(planned_examples);
  return (kl_scale == KlScale::kImage ? examples : examples * crop_width * crop_height) / kl_weight;
}

double TrainOptions::learningRateAt(long long step, long long last_step) const {
  double lr = learning_rate;
  if (lr_final > 0.0 && step >= decay_start && last_step > decay_start) {
    const double t = std::min(1.0, static_cast<double>(step - decay_start) /
                                       static_cast<double>(last_step - decay_start));
    // Cosine in log space would favour the tail; plain cosine as in SGDR.
    lr = lr_final + 0.5 * (learning_rate - lr_final) * (1.0 + std::cos(M_PI * t));
  }
  if (warmup_steps > 0 && step >= warmup_from && step < warmup_from + warmup_steps)
    lr *= static_cast<double>(step - warmup_from + 1) / static_cast<double>(warmup_steps);
  return lr;
}

namespace {
/// The parameters the optimiser updates: all, or with refine_only those of the refinement, the
/// others frozen (requires_grad false: no graph is built through the frozen network).
std::vector<torch::Tensor> selectTrainable(GcNet& net, const TrainOptions& options) {
  options.validate();
  if (!options.refine_only) return net->parameters();
  if (net->options().refine_blocks < 1)
    throw ConfigError("TrainOptions.refine_only: the network has no refinement (refine_blocks 0)");
  std::vector<torch::Tensor> out;
  for (auto& p : net->named_parameters(true)) {
    const bool mine = p.key().rfind("refine.", 0) == 0;
    p.value().set_requires_grad(mine);
    if (mine) out.push_back(p.value());
  }
  return out;
}
}  // namespace

Trainer::Trainer(GcNet net, const TrainOptions& options)
    : net_(std::move(net)),
      options_(options),
      optimizer_(selectTrainable(net_, options_),
                 torch::optim::RMSpropOptions(options.learning_rate)) {}

void Trainer::setTrainMode() {
  net_->train();
  if (options_.refine_only)
    for (auto& c : net_->named_children())
      if (c.key() != "refine") c.value()->eval();
  if (options_.freeze_batch_norm) keepBatchNormStatistics(*net_);
}

TrainStepStats Trainer::lossOf(const GcNetOutput& out, const torch::Tensor& gt,
                               const torch::Tensor& mask, bool with_kl, torch::Tensor* total) {
  TrainStepStats st;
  const bool aleatoric = net_->options().hasAleatoric();
  auto data = aleatoric ? kendallLoss(out.disparity, out.log_var, gt, mask)
                        : maskedL1(out.disparity, gt, mask);
  auto loss = data;
  if (with_kl && net_->options().isBayesian()) {
    auto kl = klTerm() / options_.klDenominator();
    st.kl = kl.item<double>();
    loss = loss + kl;
  }
  st.data_loss = data.item<double>();
  st.loss = loss.item<double>();
  st.epe = maskedL1(out.disparity.detach(), gt, mask).item<double>();
  if (total) *total = loss;
  return st;
}

TrainStepStats Trainer::stepWith(
    const torch::Tensor& left, const torch::Tensor& right, const torch::Tensor& hints,
    const std::function<torch::Tensor(const GcNetOutput&)>& data_loss) {
  return stepWithBatch({UnlabeledExample{left, right, hints, data_loss}}, {steps_});
}

TrainStepStats Trainer::stepWithBatch(const std::vector<UnlabeledExample>& examples,
                                      const std::vector<long long>& keys) {
  TORCH_CHECK(!examples.empty() && examples.size() == keys.size(),
              "Trainer::stepWithBatch: one key per example, at least one example");
  setTrainMode();
  optimizer_.zero_grad();
  const double n = static_cast<double>(examples.size());
  TrainStepStats mean;
  for (std::size_t i = 0; i < examples.size(); ++i) {
    const UnlabeledExample& e = examples[i];
    SampleContext ctx;
    ctx.mode = net_->options().isBayesian() ? SampleMode::kFlipout : SampleMode::kMean;
    ctx.generator = at::make_generator<at::CPUGeneratorImpl>(
        sampleSeed(options_.seed ^ 0x61646170ULL, static_cast<std::uint64_t>(keys[i])));
    auto out = net_->forward(e.left, e.right, ctx, e.hints);
    auto data = e.data_loss(out);
    auto loss = data;
    double kl = 0.0;
    if (net_->options().isBayesian()) {
      auto kl_term = klTerm() / options_.klDenominator();
      kl = kl_term.item<double>();
      loss = loss + kl_term;
    }
    mean.data_loss += data.item<double>() / n;
    mean.loss += loss.item<double>() / n;
    mean.kl += kl / n;
    (n == 1.0 ? loss : loss / n).backward();
  }
  if (hook_) hook_(mean);
  optimizer_.step();
  ++steps_;
  return mean;
}

void Trainer::setLearningRate(double lr) {
  for (auto& group : optimizer_.param_groups())
    static_cast<torch::optim::RMSpropOptions&>(group.options()).lr(lr);
}

TrainStepStats Trainer::step(const torch::Tensor& left, const torch::Tensor& right,
                             const torch::Tensor& gt, const torch::Tensor& mask,
                             const torch::Tensor& hints) {
  setTrainMode();
  SampleContext ctx;
  ctx.mode = net_->options().isBayesian() ? SampleMode::kFlipout : SampleMode::kMean;
  // The noise of step k depends only on (seed, k): a resumed run draws exactly the same.
  ctx.generator = at::make_generator<at::CPUGeneratorImpl>(
      sampleSeed(options_.seed ^ 0x7472616eULL, static_cast<std::uint64_t>(steps_)));
  auto out = net_->forward(left, right, ctx, hints);
  torch::Tensor loss;
  auto st = lossOf(out, gt, mask, true, &loss);
  optimizer_.zero_grad();
  loss.backward();
  optimizer_.step();
  ++steps_;
  return st;
}

std::vector<torch::Tensor> Trainer::trainableParameters() const {
  std::vector<torch::Tensor> out;
  for (const auto& group : optimizer_.param_groups())
    for (const auto& p : group.params()) out.push_back(p);
  return out;
}

TrainStepStats Trainer::stepBatch(const std::vector<TrainingBatch>& examples,
                                  const std::vector<long long>& keys) {
  TORCH_CHECK(!examples.empty() && examples.size() == keys.size(),
              "Trainer::stepBatch: one key per example, at least one example");
  setTrainMode();
  optimizer_.zero_grad();
  const double n = static_cast<double>(examples.size());
  TrainStepStats mean;
  for (std::size_t i = 0; i < examples.size(); ++i) {
    const TrainingBatch& b = examples[i];
    SampleContext ctx;
    ctx.mode = net_->options().isBayesian() ? SampleMode::kFlipout : SampleMode::kMean;
    // As step(): the noise of an example depends only on (seed, its key).
    ctx.generator = at::make_generator<at::CPUGeneratorImpl>(
        sampleSeed(options_.seed ^ 0x7472616eULL, static_cast<std::uint64_t>(keys[i])));
    auto out = net_->forward(b.left, b.right, ctx, b.hints);
    torch::Tensor loss;
    const auto st = lossOf(out, b.gt, b.mask, true, &loss);
    // Each example carries 1/n of the data term and of the KL: the sum is the batch's ELBO.
    (n == 1.0 ? loss : loss / n).backward();
    mean.loss += st.loss / n;
    mean.data_loss += st.data_loss / n;
    mean.kl += st.kl / n;
    mean.epe += st.epe / n;
  }
  if (hook_) hook_(mean);
  optimizer_.step();
  ++steps_;
  return mean;
}

TrainStepStats Trainer::evaluate(const torch::Tensor& left, const torch::Tensor& right,
                                 const torch::Tensor& gt, const torch::Tensor& mask,
                                 const torch::Tensor& hints) {
  torch::NoGradGuard no_grad;
  net_->eval();
  SampleContext ctx;  // mean weights
  auto out = net_->forward(left, right, ctx, hints);
  auto st = lossOf(out, gt, mask, false, nullptr);
  setTrainMode();
  return st;
}

void Trainer::saveOptimizer(const std::string& path) { torch::save(optimizer_, path); }
void Trainer::loadOptimizer(const std::string& path) { torch::load(optimizer_, path); }

}  // namespace bayes_stereo::core
