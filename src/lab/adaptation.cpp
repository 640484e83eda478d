#include "bayes_stereo/lab/adaptation.hpp"

#include <chrono>
#include <filesystem>
#include <fstream>
#include <iomanip>
#include <iostream>
#include <nlohmann/json.hpp>
#include <opencv2/calib3d.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <random>
#include <set>
#include <sstream>

#include "bayes_stereo/lab/distributed.hpp"
#include "bayes_stereo/lab/euroc.hpp"
#include "bayes_stereo/lab/synthetic_generator.hpp"
#include "bayes_stereo/lab/training_session.hpp"
#include "bayes_stereo/lab/warm_start.hpp"
#include "bayes_stereo/runtime/checkpoint.hpp"
#include "bayes_stereo/runtime/error.hpp"
#include "bayes_stereo/runtime/estimator.hpp"
#include "bayes_stereo/runtime/hints.hpp"
#include "bayes_stereo/runtime/image_tensor.hpp"
#include "bayes_stereo/runtime/posterior_anchor.hpp"
#include "bayes_stereo/runtime/stereo_model.hpp"

namespace bayes_stereo::core {

namespace fs = std::filesystem;

namespace {

cv::Mat readBgr(const fs::path& p) {
  cv::Mat m;
  try {
    m = cv::imread(p.string(), cv::IMREAD_COLOR);
  } catch (const cv::Exception&) {
  }
  if (m.empty()) throw InputError("cannot read image '" + p.string() + "'");
  return m;
}

std::set<std::string> imageNames(const fs::path& dir) {
  std::error_code ec;
  if (!fs::is_directory(dir, ec)) throw InputError("'" + dir.string() + "' is not a folder");
  std::set<std::string> names;
  for (const auto& e : fs::directory_iterator(dir)) {
    const auto ext = e.path().extension().string();
    if (e.is_regular_file() && (ext == ".png" || ext == ".jpg" || ext == ".ppm"))
      names.insert(e.path().filename().string());
  }
  return names;
}

cv::Mat toTensorImage(const cv::Mat& bgr8) {
  cv::Mat f;
  bgr8.convertTo(f, CV_32FC3, 1.0 / 255.0);
  return f;
}

torch::Tensor rawTensor(const cv::Mat& bgr8) {
  cv::Mat f = toTensorImage(bgr8);
  return torch::from_blob(f.data, {f.rows, f.cols, 3}, torch::kFloat)
      .permute({2, 0, 1})
      .unsqueeze(0)
      .contiguous();
}

}  // namespace

std::vector<RealPair> readPairFolders(const std::string& left_dir, const std::string& right_dir,
                                      const std::string& source) {
  const auto l = imageNames(left_dir), r = imageNames(right_dir);
  std::vector<RealPair> out;
  for (const auto& name : l) {
    if (!r.count(name)) continue;
    RealPair p;
    p.name = source + "/" + fs::path(name).stem().string();
    p.left = readBgr(fs::path(left_dir) / name);
    p.right = readBgr(fs::path(right_dir) / name);
    if (p.left.size() != p.right.size())
      throw InputError("pair '" + name + "': left and right sizes differ");
    out.push_back(std::move(p));
  }
  if (out.empty())
    throw InputError("no image file name is in both '" + left_dir + "' and '" + right_dir + "'");
  return out;
}

EurocRig eurocRectification(const std::string& mav0_dir) {
  const EurocCalibration cal = readEurocCalibration(mav0_dir);
  const EurocCamera &c0 = cal.left, &c1 = cal.right;
  EurocRig rig;
  rig.size = c0.size;
  cv::initUndistortRectifyMap(c0.k, c0.dist, cal.r1, cal.p1, c0.size, CV_32FC1, rig.map_lx,
                              rig.map_ly);
  cv::initUndistortRectifyMap(c1.k, c1.dist, cal.r2, cal.p2, c0.size, CV_32FC1, rig.map_rx,
                              rig.map_ry);
  rig.focal_px = cal.p1.at<double>(0, 0);
  rig.baseline_m = -cal.p2.at<double>(0, 3) / cal.p2.at<double>(0, 0);
  if (!(rig.baseline_m > 0.0))
    throw InputError("EuRoC: rectified baseline " + std::to_string(rig.baseline_m) +
                     " m is not positive: is cam0 the left camera?");
  return rig;
}

std::vector<RealPair> readEuroc(const std::string& mav0_dir, const EurocRig& rig, int every) {
  if (every < 1) throw ConfigError("EuRoC: every = " + std::to_string(every) + ": must be >= 1");
  const fs::path root(mav0_dir);
  std::vector<RealPair> out;
  int index = 0;
  for (const EurocImage& image : readEurocImageList((root / "cam0").string())) {
    if (index++ % every) continue;
    const std::string& file = image.file;
    const fs::path lp = root / "cam0" / "data" / file, rp = root / "cam1" / "data" / file;
    if (!fs::exists(rp)) continue;
    cv::Mat l = readBgr(lp), r = readBgr(rp);
    if (l.size() != rig.size || r.size() != rig.size)
      throw InputError("EuRoC frame '" + file + "' is not " + std::to_string(rig.size.width) + "x" +
                       std::to_string(rig.size.height));
    RealPair p;
    p.name = "euroc/" + fs::path(file).stem().string();
    cv::remap(l, p.left, rig.map_lx, rig.map_ly, cv::INTER_LINEAR);
    cv::remap(r, p.right, rig.map_rx, rig.map_ry, cv::INTER_LINEAR);
    out.push_back(std::move(p));
  }
  if (out.empty()) throw InputError("EuRoC: no frame pair under '" + mav0_dir + "'");
  return out;
}

void AdaptRunOptions::validate() const {
  train.validate();
  if (init.empty()) throw ConfigError("adapt: the checkpoint to adapt (--model) is missing");
  if (out_dir.empty()) throw ConfigError("adapt: --out is missing");
  if (pairs.empty()) throw ConfigError("adapt: no real pairs given");
  if (steps < 1 || steps > 10'000'000)
    throw ConfigError("adapt: steps = " + std::to_string(steps) + ": must be in [1, 1e7]");
  if (!(photometric_weight >= 0 && photometric_weight <= 100) ||
      !(proxy_weight >= 0 && proxy_weight <= 100) || photometric_weight + proxy_weight <= 0)
    throw ConfigError("adapt: photometric and proxy weights must be in [0, 100], not both 0");
  if (synthetic_every < 0 || synthetic_every > 1000)
    throw ConfigError("adapt: synthetic_every = " + std::to_string(synthetic_every) +
                      ": must be in [0, 1000]");
  if (!(min_scale > 0.05 && min_scale <= max_scale && max_scale <= 2.0))
    throw ConfigError("adapt: scales must satisfy 0.05 < min <= max <= 2");
  if (train.lr_final < 0.0 || (train.lr_final > 0.0 && train.lr_final > train.learning_rate))
    throw ConfigError("adapt: lr_final must be in [0, lr]");
  if (train.decay_start < 0 || (train.lr_final > 0.0 && train.decay_start >= steps))
    throw ConfigError("adapt: decay_start must be in [0, steps) when lr_final > 0, got " +
                      std::to_string(train.decay_start));
  if (refine_blocks < 0 || refine_blocks > 8)
    throw ConfigError("adapt: refine_blocks = " + std::to_string(refine_blocks) +
                      ": must be in [0, 8]");
  if (!(proxy_agreement >= 0.0 && proxy_agreement <= 64.0))
    throw ConfigError("adapt: proxy_agreement = " + std::to_string(proxy_agreement) +
                      ": must be in [0, 64] px");
  if (anchor_to_start && refine_blocks > 0)
    throw ConfigError(
        "adapt: --anchor-to-start with --refine-blocks: a fresh refinement has no starting "
        "posterior to anchor to");
  if (batch < 1 || batch > 4096)
    throw ConfigError("adapt: batch = " + std::to_string(batch) + ": must be in [1, 4096]");
  distributed.validate();
  if (!(checkpoint_minutes > 0) || log_every < 1)
    throw ConfigError("adapt: checkpoint_minutes must be > 0 and log_every >= 1");
}

namespace {

/// The photometric and proxy losses and the proxy-label density of one real-pair step (means over
/// its examples).
struct RealStepLosses {
  double photometric = 0, proxy = 0, density = 0;
};

/// One real-pair example drawn from (train.seed, `key`): a random scale and crop, SGBM hints and
/// proxy labels on the scaled pair, the photometric + proxy loss; it adds 1/n of its losses to
/// `losses` when its data loss runs.
UnlabeledExample realExample(const AdaptRunOptions& o, const ModelOptions& model, long long key,
                             double n, RealStepLosses& losses) {
  std::mt19937_64 rng(sampleSeed(o.train.seed ^ 0x7265616cULL, static_cast<std::uint64_t>(key)));
  std::uniform_real_distribution<double> u(0.0, 1.0);
  const RealPair& p = o.pairs[rng() % o.pairs.size()];
  const double s = o.min_scale + (o.max_scale - o.min_scale) * u(rng);
  cv::Mat l, r;
  cv::resize(p.left, l, cv::Size(), s, s, cv::INTER_AREA);
  cv::resize(p.right, r, l.size(), 0, 0, cv::INTER_AREA);
  const int cw = o.train.crop_width, ch = o.train.crop_height;
  if (l.cols < cw || l.rows < ch) {
    const double up = std::max(static_cast<double>(cw) / l.cols, static_cast<double>(ch) / l.rows);
    cv::resize(l, l, cv::Size(), up, up, cv::INTER_LINEAR);
    cv::resize(r, r, l.size(), 0, 0, cv::INTER_LINEAR);
    cv::resize(l, l, cv::Size(std::max(cw, l.cols), std::max(ch, l.rows)));
    cv::resize(r, r, l.size());
  }
  // Hints and proxy labels from SGBM on the whole scaled pair (context), then cropped.
  const cv::Mat hints_full = computeSgbmHints(l, r, model.max_disparity);
  const int x0 = static_cast<int>(u(rng) * (l.cols - cw + 1));
  const int y0 = static_cast<int>(u(rng) * (l.rows - ch + 1));
  const cv::Rect roi(std::min(x0, l.cols - cw), std::min(y0, l.rows - ch), cw, ch);
  const cv::Mat lc = l(roi).clone(), rc = r(roi).clone(), hc = hints_full(roi).clone();
  UnlabeledExample e;
  e.left = imageToTensor(lc, model.sizeMultiple());
  e.right = imageToTensor(rc, model.sizeMultiple());
  const auto left_raw = rawTensor(lc), right_raw = rawTensor(rc);
  const auto proxy = hintsToTensor(hc, model.sizeMultiple()).squeeze(1);
  const bool drop = u(rng) < o.train.hint_dropout;
  if (model.hints && !drop) e.hints = proxy.unsqueeze(1);
  const auto proxy_mask = (proxy > 0).to(torch::kFloat);
  losses.density += proxy_mask.mean().item<double>() / n;
  e.data_loss = [&o, model, left_raw, right_raw, proxy, proxy_mask, n,
                 &losses](const GcNetOutput& out) {
    auto total = torch::zeros({});
    if (o.photometric_weight > 0) {
      auto ph = photometricLoss(left_raw, right_raw, out.disparity);
      losses.photometric += ph.item<double>() / n;
      total = total + o.photometric_weight * ph;
    }
    if (o.proxy_weight > 0) {
      const auto mask =
          o.proxy_agreement > 0
              ? proxy_mask *
                    ((out.disparity.detach() - proxy).abs() <= o.proxy_agreement).to(torch::kFloat)
              : proxy_mask;
      auto px = model.hasAleatoric() && !o.proxy_l1
                    ? kendallLoss(out.disparity, out.log_var, proxy, mask)
                    : maskedL1(out.disparity, proxy, mask);
      losses.proxy += px.item<double>() / n;
      total = total + o.proxy_weight * px;
    }
    return total;
  };
  return e;
}

/// The network to adapt: the checkpoint's, or with o.refine_blocks a copy with a fresh refinement
/// (noted in `history`) when a new run starts from a checkpoint without one.
GcNet networkToAdapt(const AdaptRunOptions& o, const LoadedNetwork& loaded, bool resuming,
                     std::string& history) {
  if (resuming || o.refine_blocks == 0) return loaded.net;
  if (loaded.options.refine_blocks == o.refine_blocks) return loaded.net;
  if (loaded.options.refine_blocks != 0)
    throw ConfigError("adapt: --refine-blocks " + std::to_string(o.refine_blocks) + " but '" +
                      o.init + "' already has a refinement of " +
                      std::to_string(loaded.options.refine_blocks) + " blocks");
  ModelOptions refined = loaded.options;
  refined.refine_blocks = o.refine_blocks;
  // The fresh refinement's initial weights come from one fixed seed, not --seed: runs that
  // differ only in their data order start from the same weights and can be averaged.
  torch::manual_seed(0);
  GcNet net(refined);
  warmStart(net, loaded.net);
  history += "; refinement of " + std::to_string(o.refine_blocks) + " blocks added";
  return net;
}

/// Where an adaptation run starts: its network, the checkpoint's step, the step the adaptation
/// began at (earlier on a resume) and the history its checkpoints carry.
struct AdaptStart {
  GcNet net{nullptr};
  long long steps = 0, start_step = 0, done = 0;
  std::string history;
  bool resuming = false;
};

/// The network and steps of a new run (from o.init) or of a resumed one (from `dir`). Only the
/// `writer` removes an old log.
AdaptStart startAdaptation(const AdaptRunOptions& o, const fs::path& dir, bool writer) {
  const fs::path ckpt = dir / "checkpoint.pt", state = dir / "state.json";
  const bool resuming = o.resume && fs::exists(ckpt);
  auto loaded = loadCheckpoint(resuming ? ckpt.string() : o.init);
  AdaptStart a;
  a.resuming = resuming;
  a.history = loaded.meta.training;
  a.net = networkToAdapt(o, loaded, resuming, a.history);
  a.steps = a.start_step = loaded.meta.steps;
  if (resuming) {
    std::ifstream sin(state);
    if (!sin) throw InputError("adapt: '" + state.string() + "' is missing: cannot resume");
    const auto j = nlohmann::json::parse(sin, nullptr, false);
    if (j.is_discarded()) throw InputError("adapt: '" + state.string() + "' is not JSON");
    a.start_step = j.value("start_step", a.start_step);
    a.done = loaded.meta.steps - a.start_step;
    a.history = j.value("history", a.history);
  } else {
    if (writer) fs::remove(dir / "adapt_log.csv");
    a.history += "; adapted (" + o.command + ")";
  }
  return a;
}

/// Writes the checkpoint, the optimiser and state.json (rank 0 only).
void saveAdaptation(const AdaptRunOptions& o, const fs::path& dir, const AdaptStart& start,
                    GcNet& net, Trainer& trainer, int world) {
  CheckpointMeta meta;
  meta.name = dir.filename().string();
  meta.steps = trainer.steps();
  meta.training = start.history + "; adapted on (no ground truth): " + o.data_description + ", " +
                  std::to_string(trainer.steps() - start.start_step) + " adaptation steps";
  saveTrainerState((dir / "checkpoint.pt").string(), (dir / "optimizer.pt").string(), net, trainer,
                   meta);
  nlohmann::json j;
  j["step"] = trainer.steps();
  j["start_step"] = start.start_step;
  j["history"] = start.history;
  j["adapted_on"] = o.data_description;
  j["photometric_weight"] = o.photometric_weight;
  j["proxy_weight"] = o.proxy_weight;
  j["proxy_l1"] = o.proxy_l1;
  j["proxy_agreement_px"] = o.proxy_agreement;
  j["synthetic_every"] = o.synthetic_every;
  j["anchor_to_start"] = o.anchor_to_start;
  j["freeze_batch_norm"] = o.train.freeze_batch_norm;
  if (world > 1 || o.batch > 1) {
    j["world_size"] = world;
    j["batch_per_rank"] = o.batch;
  }
  std::ofstream(dir / "state.json") << j.dump(2) << "\n";
}

/// One adaptation step: a synthetic GT step every o.synthetic_every steps of the run, else a
/// real-pair step. This rank's examples of step k are keyed (k x world + rank) x batch + j.
TrainStepStats adaptationStep(const AdaptRunOptions& o, const ModelOptions& model,
                              const SyntheticGenerator& gen, const TrainOptions& topt,
                              Trainer& trainer, long long start_step, int world, int rank,
                              bool& synthetic, RealStepLosses& real) {
  const long long k = trainer.steps();
  synthetic = o.synthetic_every > 0 && (k - start_step) % o.synthetic_every == 0;
  std::vector<long long> keys;
  for (int j = 0; j < o.batch; ++j) keys.push_back((k * world + rank) * o.batch + j);
  real = RealStepLosses();
  if (synthetic) {
    // Steps of the original recipe keep the synthetic skills (and the aleatoric head's GT
    // calibration) while the real pairs pull the features towards the real domain.
    std::vector<TrainingBatch> examples;
    for (long long key : keys) examples.push_back(syntheticTrainingBatch(gen, model, topt, key));
    return trainer.stepBatch(examples, keys);
  }
  std::vector<UnlabeledExample> examples;
  for (long long key : keys) examples.push_back(realExample(o, model, key, o.batch, real));
  return trainer.stepWithBatch(examples, keys);
}

/// Running means of the real steps' losses between two progress lines.
struct RealMeans {
  double loss = 0, photometric = 0, proxy = 0, density = 0;
  int n = 0;
  void add(const TrainStepStats& st, const RealStepLosses& r) {
    loss += st.loss;
    photometric += r.photometric;
    proxy += r.proxy;
    density += r.density;
    ++n;
  }
};

/// The progress line after `s` steps of the run (`done` of them before this process started).
void printAdaptProgress(const AdaptRunOptions& o, const RealMeans& acc, long long s, long long done,
                        double run_s) {
  const double rate = (s - done) / std::max(run_s, 1e-9);
  std::ostringstream line;
  const double n = std::max(1, acc.n);
  line << progressBar(s, o.steps) << std::fixed << std::setprecision(4) << " real: loss "
       << acc.loss / n << " photometric " << acc.photometric / n << " proxy " << acc.proxy / n
       << std::setprecision(2) << " (hints " << 100 * acc.density / n << "%) | " << rate * 3600
       << " steps/h, ETA " << static_cast<long long>((o.steps - s) / std::max(rate, 1e-9) / 60)
       << " min";
  printProgress(line.str(), o.progress_bar);
}

/// Averages the gradients, the step's stats and the stop request over the ranks before every
/// update; `stopping` becomes true on every rank in the same step.
void averageOverRanks(DataParallel& dp, Trainer& trainer, const std::atomic<bool>* stop,
                      RealStepLosses& real, bool& stopping) {
  trainer.setGradientHook([&dp, &trainer, stop, &real, &stopping](TrainStepStats& st) {
    const double mine = stop && stop->load() ? 1.0 : 0.0;
    const auto m = dp.averageGradients(
        trainer.trainableParameters(),
        {st.loss, st.data_loss, st.kl, real.photometric, real.proxy, real.density, mine});
    st = TrainStepStats{m[0], m[1], m[2], 0.0};
    real = RealStepLosses{m[3], m[4], m[5]};
    stopping = m[6] > 0.0;
  });
}

}  // namespace

long long runAdaptation(const AdaptRunOptions& o, const std::atomic<bool>* stop) {
  o.validate();
  const RunRank run = startRun(o.distributed, o.out_dir);
  DataParallel* dp = run.group.get();
  const fs::path dir(o.out_dir);
  AdaptStart start = startAdaptation(o, dir, run.writer());
  GcNet net = start.net;
  if (dp) alignRanks(*dp, *net, start.steps);
  const ModelOptions model = net->options();
  TrainOptions topt = o.train;
  topt.warmup_from = start.start_step;
  topt.decay_start = start.start_step + o.train.decay_start;  // relative to the adaptation's start
  Trainer trainer(net, topt);
  trainer.setSteps(start.steps);
  // The anchor is the starting checkpoint's posterior, also on a resume (not the resumed one).
  const PosteriorAnchor anchor =
      o.anchor_to_start ? PosteriorAnchor(net, loadCheckpoint(o.init).net) : PosteriorAnchor();
  if (o.anchor_to_start) trainer.setKlTerm([&anchor] { return anchor.kl(); });
  if (start.resuming && fs::exists(dir / "optimizer.pt"))
    trainer.loadOptimizer((dir / "optimizer.pt").string());
  const SyntheticGenerator gen(trainingSceneOptions(o.train, model.max_disparity));
  const fs::path log_path = dir / "adapt_log.csv";
  std::ofstream log;  // unopened (writes ignored) on ranks other than 0
  if (run.writer()) {
    const bool new_log = !fs::exists(log_path);
    log.open(log_path, std::ios::app);
    if (new_log) log << "step,kind,loss,photometric,proxy,kl,hint_density,lr,ms\n";
  }
  RealStepLosses real;
  bool stopping = false, synthetic = false;
  if (dp) averageOverRanks(*dp, trainer, stop, real, stopping);
  using Clock = std::chrono::steady_clock;
  const auto t_start = Clock::now();
  auto last_ckpt = t_start;
  const long long last = start.start_step + o.steps;
  RealMeans acc;
  while (trainer.steps() < last && !(dp ? stopping : stop && stop->load())) {
    const auto t0 = Clock::now();
    const double lr = topt.learningRateAt(trainer.steps(), last);
    trainer.setLearningRate(lr);
    const TrainStepStats st = adaptationStep(o, model, gen, topt, trainer, start.start_step,
                                             run.world, run.rank, synthetic, real);
    const double ms = std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
    if (!run.writer()) continue;
    log << trainer.steps() << "," << (synthetic ? "synthetic" : "real") << "," << st.loss << ","
        << real.photometric << "," << real.proxy << "," << st.kl << "," << real.density << "," << lr
        << "," << ms << "\n";
    if (!synthetic) acc.add(st, real);
    const long long s = trainer.steps() - start.start_step;
    if (s % o.log_every == 0 || trainer.steps() == last) {
      printAdaptProgress(o, acc, s, start.done,
                         std::chrono::duration<double>(Clock::now() - t_start).count());
      acc = RealMeans();
    }
    if (std::chrono::duration<double>(Clock::now() - last_ckpt).count() >
        60.0 * o.checkpoint_minutes) {
      saveAdaptation(o, dir, start, net, trainer, run.world);
      log.flush();
      last_ckpt = Clock::now();
    }
  }
  if (run.writer()) {
    saveAdaptation(o, dir, start, net, trainer, run.world);
    if (o.progress_bar) std::cerr << "\n";
  }
  run.reportTraffic("adapt", 7);
  return trainer.steps();
}

}  // namespace bayes_stereo::core
