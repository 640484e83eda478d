#include "bayes_stereo/lab/training_session.hpp"

#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iomanip>
#include <iostream>
#include <memory>
#include <nlohmann/json.hpp>
#include <opencv2/imgproc.hpp>
#include <random>
#include <sstream>
#include <vector>

#include "bayes_stereo/lab/synthetic_generator.hpp"
#include "bayes_stereo/runtime/checkpoint.hpp"
#include "bayes_stereo/runtime/error.hpp"
#include "bayes_stereo/runtime/estimator.hpp"
#include "bayes_stereo/runtime/hints.hpp"
#include "bayes_stereo/runtime/image_tensor.hpp"
#include "bayes_stereo/runtime/stereo_model.hpp"

namespace bayes_stereo::core {

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

void TrainRunOptions::validate() const {
  model.validate();
  train.validate();
  distributed.validate();
  if (out_dir.empty()) throw ConfigError("TrainRunOptions.out_dir is empty");
  if (batch < 1 || batch > 4096)
    throw ConfigError("TrainRunOptions.batch = " + std::to_string(batch) +
                      ": must be in [1, 4096]");
  if (steps < 1)
    throw ConfigError("TrainRunOptions.steps = " + std::to_string(steps) + ": must be >= 1");
  if (val_every < 0 || val_count < 0)
    throw ConfigError("TrainRunOptions.val_every/val_count must be >= 0");
  if (log_every < 1)
    throw ConfigError("TrainRunOptions.log_every = " + std::to_string(log_every) +
                      ": must be >= 1");
  if (!(checkpoint_minutes > 0.0))
    throw ConfigError("TrainRunOptions.checkpoint_minutes must be > 0");
  if (train.crop_width % model.sizeMultiple() || train.crop_height % model.sizeMultiple())
    throw ConfigError("TrainOptions.crop " + std::to_string(train.crop_width) + "x" +
                      std::to_string(train.crop_height) + " must be a multiple of " +
                      std::to_string(model.sizeMultiple()) + " for this architecture");
}

namespace {

using Batch = TrainingBatch;

// Asymmetric colour jitter and the "eraser" on the right view (the accuracy recipe,
// docs/history/2026-12-accuracy-recipe.md): the network must match across unequal exposures and
// infer occluded-like regions from context.
void augmentPair(StereoSample& s, const TrainOptions& t, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  if (t.asymmetric_jitter > 0.0 && u(rng) < t.asymmetric_jitter) {
    const double gain = 0.8 + 0.4 * u(rng), offset = (u(rng) - 0.5) * 0.2 * 255.0;
    const double gamma = std::exp((u(rng) - 0.5) * 2.0 * std::log(1.25));
    double chan[3];
    for (double& c : chan) c = 0.9 + 0.2 * u(rng);
    cv::Mat lut(1, 256, CV_8UC3);
    for (int i = 0; i < 256; ++i)
      for (int c = 0; c < 3; ++c) {
        const double g = 255.0 * std::pow(i / 255.0, gamma);
        lut.at<cv::Vec3b>(0, i)[c] = cv::saturate_cast<uchar>(g * gain * chan[c] + offset);
      }
    cv::LUT(s.right, lut, s.right);
  }
  if (t.eraser > 0.0 && u(rng) < t.eraser) {
    const cv::Scalar mean = cv::mean(s.right);
    const int n = 1 + (u(rng) < 0.5 ? 1 : 0);
    const int lo = std::max(4, s.right.cols / 10), hi = std::max(lo + 1, s.right.cols / 5);
    for (int i = 0; i < n; ++i) {
      const int w = lo + static_cast<int>(u(rng) * (hi - lo));
      const int h = lo + static_cast<int>(u(rng) * (hi - lo));
      const int x = static_cast<int>(u(rng) * std::max(1, s.right.cols - w));
      const int y = static_cast<int>(u(rng) * std::max(1, s.right.rows - h));
      cv::rectangle(s.right, cv::Rect(x, y, w, h) & cv::Rect(0, 0, s.right.cols, s.right.rows),
                    mean, cv::FILLED);
    }
  }
}

// corruption_seed != 0: the hints get one wrong region (corruptHints).
Batch toBatch(const StereoSample& s, const ModelOptions& m, bool with_hints,
              std::uint64_t corruption_seed = 0) {
  Batch b;
  b.left = imageToTensor(s.left, m.sizeMultiple());
  b.right = imageToTensor(s.right, m.sizeMultiple());
  b.gt = torch::from_blob(const_cast<float*>(s.disparity.ptr<float>()),
                          {1, s.disparity.rows, s.disparity.cols}, torch::kFloat)
             .clone();
  // Supervise every pixel with a disparity inside the network's range (as FlyingThings3D
  // training does: occluded pixels included).
  b.mask = ((b.gt > 0) & (b.gt < static_cast<float>(m.max_disparity))).to(torch::kFloat);
  if (with_hints) {
    cv::Mat hints = computeSgbmHints(s.left, s.right, m.max_disparity);
    if (corruption_seed != 0)
      corruptHints(hints, static_cast<float>(m.max_disparity), corruption_seed);
    b.hints = hintsToTensor(hints, m.sizeMultiple());
  }
  return b;
}

// Keeps the CSV logs consistent with the checkpoint: rows past `step` came from a run that was
// stopped before its next checkpoint and will be recomputed identically.
void truncateLog(const fs::path& path, long long step) {
  if (!fs::exists(path)) return;
  std::ifstream in(path);
  std::vector<std::string> keep;
  std::string line;
  while (std::getline(in, line)) {
    if (keep.empty()) {
      keep.push_back(line);  // header
      continue;
    }
    if (std::stoll(line.substr(0, line.find(','))) <= step) keep.push_back(line);
  }
  in.close();
  std::ofstream out(path, std::ios::trunc);
  for (const auto& l : keep) out << l << "\n";
}

std::string isoNow() {
  const auto t = std::time(nullptr);
  char buf[32];
  std::strftime(buf, sizeof(buf), "%Y-%m-%dT%H:%M:%SZ", std::gmtime(&t));
  return buf;
}

}  // namespace

SyntheticOptions trainingSceneOptions(const TrainOptions& train, int max_disparity) {
  SyntheticOptions so;
  so.width = train.crop_width;
  so.height = train.crop_height;
  so.max_disparity = static_cast<float>(max_disparity) * 0.95f;
  so.textureless_probability = static_cast<float>(train.textureless);
  so.camouflage_probability = static_cast<float>(train.camouflage);
  return so;
}

void corruptHints(cv::Mat& hints, float max_disparity, std::uint64_t seed) {
  if (hints.type() != CV_32FC1) throw InputError("corruptHints: hints must be CV_32FC1");
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  const double cx = u(rng) * hints.cols, cy = u(rng) * hints.rows;
  const double ax = hints.cols * (0.125 + u(rng) * (1.0 / 3.0 - 0.125));
  const double ay = hints.rows * (0.125 + u(rng) * (1.0 / 3.0 - 0.125));
  // Two statements: the order of two draws inside one expression is unspecified in C++.
  const double magnitude = 3.0 + 13.0 * u(rng);
  const float offset = static_cast<float>(u(rng) < 0.5 ? -magnitude : magnitude);
  for (int y = 0; y < hints.rows; ++y) {
    float* h = hints.ptr<float>(y);
    const double dy = (y - cy) / ay;
    for (int x = 0; x < hints.cols; ++x) {
      const double dx = (x - cx) / ax;
      if (h[x] <= 0.0f || dx * dx + dy * dy > 1.0) continue;
      const float moved = h[x] + offset;
      h[x] = (moved > 0.0f && moved < max_disparity) ? moved : 0.0f;
    }
  }
}

TrainingBatch syntheticTrainingBatch(const SyntheticGenerator& gen, const ModelOptions& model,
                                     const TrainOptions& train, long long step) {
  const auto k = static_cast<std::uint64_t>(step);
  auto sample = gen.generate(splitSeed(Split::kTrain, k));
  const std::uint64_t aug_seed = sampleSeed(train.seed ^ 0x61756721ULL, k);
  augmentPair(sample, train, aug_seed);
  const bool hints_now =
      model.hints && (std::mt19937_64(aug_seed ^ 0x68696e74ULL)() % 1000000) >=
                         static_cast<std::uint64_t>(train.hint_dropout * 1000000);
  // Its own stream, so the rest of the example is the same with and without corruption.
  std::mt19937_64 corrupt_rng(aug_seed ^ 0x636f7272ULL);
  const bool corrupt =
      hints_now && train.hint_corruption > 0.0 &&
      std::uniform_real_distribution<double>(0.0, 1.0)(corrupt_rng) < train.hint_corruption;
  return toBatch(sample, model, hints_now, corrupt ? corrupt_rng() | 1ULL : 0);
}

std::string progressBar(long long done, long long total) {
  const int width = 24;
  const int filled = static_cast<int>(width * static_cast<double>(done) / total);
  return "[" + std::string(filled, '#') + std::string(width - filled, '.') + "] " +
         std::to_string(done) + "/" + std::to_string(total);
}

void printProgress(const std::string& line, bool progress_bar) {
  if (progress_bar)
    std::cerr << "\r" << line << "   " << std::flush;
  else
    std::cout << line << std::endl;
}

void saveTrainerState(const std::string& checkpoint, const std::string& optimizer, GcNet& net,
                      Trainer& trainer, const CheckpointMeta& meta) {
  saveCheckpoint(checkpoint, net, meta);
  trainer.saveOptimizer(optimizer + ".tmp");
  fs::rename(optimizer + ".tmp", optimizer);
}

namespace {

/// Where a training run starts: its network, step count, the wall time and provenance of the
/// earlier runs, and the step its lr warm-up counts from.
struct TrainStart {
  GcNet net{nullptr};
  long long step = 0;
  double elapsed_before = 0.0;  ///< s
  std::string history;
  long long warmup_from = 0;
};

/// Resumes from `ckpt` (and `state`), or builds a fresh network, warm-started from
/// o.init_from when given; a fresh run removes the old logs.
TrainStart startTraining(const TrainRunOptions& o, const fs::path& ckpt, const fs::path& state,
                         const fs::path& log_path, const fs::path& val_path, bool writer) {
  TrainStart t;
  if (o.resume && fs::exists(ckpt)) {
    auto loaded = loadCheckpoint(ckpt.string(), o.model);
    t.net = loaded.net;
    t.step = loaded.meta.steps;
    std::ifstream sin(state);
    if (sin) {
      const auto j = nlohmann::json::parse(sin);
      t.elapsed_before = j.value("elapsed_s", 0.0);
      t.history = j.value("history", std::string());
      t.warmup_from = j.value("warmup_from", 0LL);
    }
    return t;
  }
  if (o.resume && writer)
    std::cerr << "train: no checkpoint in " << o.out_dir << ", starting fresh\n";
  torch::manual_seed(o.train.seed);
  t.net = GcNet(o.model);
  if (!o.init_from.empty()) {
    auto from = loadCheckpoint(o.init_from);
    if (from.options.variant != o.model.variant)
      throw ConfigError("--init-from " + o.init_from + " is a " +
                        variantName(from.options.variant) + " model, this run trains " +
                        variantName(o.model.variant));
    warmStart(t.net, from.net);
    if (o.reset_posterior) {
      torch::NoGradGuard ng;
      const double rho0 = std::log(std::expm1(o.model.posterior_sigma_init));
      for (auto& p : t.net->named_parameters(true))
        if (p.key().find("weight_rho") != std::string::npos) p.value().fill_(rho0);
    }
    t.step = from.meta.steps;
    t.warmup_from = t.step;
    t.history = "warm start from " + o.init_from + " (" + std::to_string(t.step) +
                " steps: " + from.meta.training + ")";
  }
  if (writer) {
    fs::remove(log_path);
    fs::remove(val_path);
  }
  return t;
}

/// Mean end-point error (px) over o.val_count synthetic val-split pairs; writes the val_log row.
double validateOnce(const TrainRunOptions& o, GcNet& net, Trainer& trainer,
                    const SyntheticGenerator& val_gen, std::ofstream& vlog) {
  double epe = 0, dl = 0, bad = 0;
  for (int i = 0; i < o.val_count; ++i) {
    auto b = toBatch(val_gen.generate(splitSeed(Split::kVal, i)), o.model, o.model.hints);
    auto st = trainer.evaluate(b.left, b.right, b.gt, b.mask, b.hints);
    epe += st.epe;
    dl += st.data_loss;
    torch::NoGradGuard ng;
    SampleContext ctx;
    net->eval();
    auto out = net->forward(b.left, b.right, ctx, b.hints);
    net->train();
    bad += (((out.disparity - b.gt).abs() > 3.0).to(torch::kFloat) * b.mask).sum().item<double>() /
           std::max(1.0, b.mask.sum().item<double>());
  }
  const double n = std::max(1, o.val_count);
  vlog << trainer.steps() << "," << epe / n << "," << dl / n << "," << bad / n << "\n";
  vlog.flush();
  return epe / n;
}

/// Running means of the logged training losses between two progress lines.
struct LossMeans {
  double loss = 0, data = 0, kl = 0, epe = 0;
  int n = 0;
  void add(const TrainStepStats& st) {
    loss += st.loss;
    data += st.data_loss;
    kl += st.kl;
    epe += st.epe;
    ++n;
  }
};

}  // namespace

namespace {

/// This rank's examples of step `s`: (s x world + rank) x batch + j, j < batch.
void shardOfStep(const TrainRunOptions& o, const SyntheticGenerator& gen, long long s, int world,
                 int rank, std::vector<TrainingBatch>& examples, std::vector<long long>& keys) {
  examples.clear();
  keys.clear();
  for (int j = 0; j < o.batch; ++j) {
    const long long k = (s * world + rank) * o.batch + j;
    examples.push_back(syntheticTrainingBatch(gen, o.model, o.train, k));
    keys.push_back(k);
  }
}

/// The CSV row and the progress line of step `s`, from the means since the last line.
void logProgress(const TrainRunOptions& o, std::ofstream& log, const LossMeans& acc, long long s,
                 long long first, double ms, double elapsed, double run_s, double lr,
                 double last_val) {
  const double rate = (s - first) / std::max(1e-9, run_s);
  log << s << "," << acc.loss / acc.n << "," << acc.data / acc.n << "," << acc.kl / acc.n << ","
      << acc.epe / acc.n << "," << ms << "," << elapsed << "," << lr << "\n";
  std::ostringstream line;
  line << progressBar(s, o.steps) << std::fixed << std::setprecision(3) << " loss "
       << acc.loss / acc.n << " kl " << acc.kl / acc.n << " epe " << std::setprecision(2)
       << acc.epe / acc.n << " px | " << rate << " steps/s (" << static_cast<long long>(rate * 3600)
       << "/h) ETA " << static_cast<long long>((o.steps - s) / std::max(rate, 1e-9) / 60) << " min";
  if (last_val >= 0) line << " | val epe " << last_val;
  printProgress(line.str(), o.progress_bar);
}

/// Writes the checkpoint, the optimiser and state.json (rank 0 only).
void saveRun(const TrainRunOptions& o, const fs::path& dir, GcNet& net, Trainer& trainer,
             const std::string& history, long long warmup_from, int world, double elapsed) {
  CheckpointMeta meta;
  meta.name = dir.filename().string();
  meta.steps = trainer.steps();
  meta.training = "synthetic FlyingThings-style generator (train split seeds 0.." +
                  std::to_string(trainer.steps() * world * o.batch - 1) + "), " + history;
  saveTrainerState((dir / "checkpoint.pt").string(), (dir / "optimizer.pt").string(), net, trainer,
                   meta);
  nlohmann::json j;
  j["step"] = trainer.steps();
  j["elapsed_s"] = elapsed;
  j["history"] = history;
  j["model"] = nlohmann::json::parse(o.model.toJson());
  j["kl_denominator"] = o.train.klDenominator();
  j["learning_rate"] = o.train.learning_rate;
  j["warmup_from"] = warmup_from;
  j["kl_scale"] = o.train.kl_scale == TrainOptions::KlScale::kImage ? "image" : "pixel";
  j["world_size"] = world;
  j["batch_per_rank"] = o.batch;
  std::ofstream(dir / "state.json") << j.dump(2) << "\n";
}

/// Validation: the training crop, the generator's own scene mix (always), no photometric jitter.
SyntheticOptions validationSceneOptions(SyntheticOptions vo) {
  vo.textureless_probability = SyntheticOptions().textureless_probability;
  vo.camouflage_probability = SyntheticOptions().camouflage_probability;
  vo.photometric_augmentation = false;
  return vo;
}

/// Cuts the CSV logs back to `step` and opens them for appending (headers on new files).
void openLogs(const fs::path& log_path, const fs::path& val_path, long long step,
              std::ofstream& log, std::ofstream& vlog) {
  truncateLog(log_path, step);
  truncateLog(val_path, step);
  const bool new_log = !fs::exists(log_path), new_val = !fs::exists(val_path);
  log.open(log_path, std::ios::app);
  vlog.open(val_path, std::ios::app);
  if (new_log) log << "step,loss,data_loss,kl,epe,ms_per_step,elapsed_s,lr\n";
  if (new_val) vlog << "step,val_epe,val_data_loss,val_bad3\n";
}

}  // namespace

long long runTraining(const TrainRunOptions& o, const std::atomic<bool>* stop) {
  o.validate();
  const RunRank run = startRun(o.distributed, o.out_dir);
  DataParallel* dp = run.group.get();
  const fs::path dir(o.out_dir);
  const fs::path log_path = dir / "train_log.csv", val_path = dir / "val_log.csv";
  TrainStart start =
      startTraining(o, dir / "checkpoint.pt", dir / "state.json", log_path, val_path, run.writer());
  GcNet net = start.net;
  const long long step = start.step;
  if (dp) alignRanks(*dp, *net, step);
  TrainOptions topt = o.train;
  topt.warmup_from = start.warmup_from;
  Trainer trainer(net, topt);
  trainer.setSteps(step);
  if (o.resume && fs::exists(dir / "optimizer.pt") && step > 0)
    trainer.loadOptimizer((dir / "optimizer.pt").string());
  const std::string history = start.history + (start.history.empty() ? "" : "; ") + isoNow() +
                              ": " + o.command + " (from step " + std::to_string(step) + ")";
  const SyntheticOptions so = trainingSceneOptions(o.train, o.model.max_disparity);
  const SyntheticGenerator gen(so), val_gen(validationSceneOptions(so));
  std::ofstream log, vlog;  // unopened (writes ignored) on ranks other than 0
  if (run.writer()) openLogs(log_path, val_path, step, log, vlog);
  // A stop on any rank (SIGINT) travels in the gradient bucket: every rank ends the same step.
  bool stopping = false;
  if (dp)
    trainer.setGradientHook([&](TrainStepStats& st) {
      const double mine = stop && stop->load() ? 1.0 : 0.0;
      const auto m = dp->averageGradients(trainer.trainableParameters(),
                                          {st.loss, st.data_loss, st.kl, st.epe, mine});
      st = TrainStepStats{m[0], m[1], m[2], m[3]};
      stopping = m[4] > 0.0;
    });
  const auto t_start = Clock::now();
  auto last_ckpt = t_start;
  auto since = [](Clock::time_point t) {
    return std::chrono::duration<double>(Clock::now() - t).count();
  };
  LossMeans acc;
  double last_val = -1;
  std::vector<TrainingBatch> examples;
  std::vector<long long> keys;
  while (trainer.steps() < o.steps && !(dp ? stopping : stop && stop->load())) {
    const auto t0 = Clock::now();
    shardOfStep(o, gen, trainer.steps(), run.world, run.rank, examples, keys);
    const double lr = topt.learningRateAt(trainer.steps(), o.steps);
    trainer.setLearningRate(lr);
    acc.add(trainer.stepBatch(examples, keys));
    const long long s = trainer.steps();
    const double elapsed = start.elapsed_before + since(t_start);
    if (run.writer() && (s % o.log_every == 0 || s == o.steps)) {
      logProgress(o, log, acc, s, step, 1000.0 * since(t0), elapsed, since(t_start), lr, last_val);
      acc = LossMeans();
    }
    if (run.writer() && o.val_every > 0 && o.val_count > 0 && s % o.val_every == 0)
      last_val = validateOnce(o, net, trainer, val_gen, vlog);
    if (run.writer() && since(last_ckpt) > 60.0 * o.checkpoint_minutes) {
      saveRun(o, dir, net, trainer, history, start.warmup_from, run.world, elapsed);
      log.flush();
      last_ckpt = Clock::now();
    }
  }
  if (run.writer()) {
    saveRun(o, dir, net, trainer, history, start.warmup_from, run.world,
            start.elapsed_before + since(t_start));
    if (o.progress_bar) std::cerr << "\n";
  }
  run.reportTraffic("train", 5);
  return trainer.steps();
}

}  // namespace bayes_stereo::core
