// benchmark: times one forward and T-sample frames of a model at several sizes and worker
// counts, with OpenCV StereoSGBM on the same input as the anchor, plus peak RSS and training
// steps. Writes a Markdown table with --write FILE (never over a file it did not write).
#include <sys/resource.h>
#include <sys/utsname.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <ctime>
#include <fstream>
#include <iomanip>
#include <iostream>
#include <memory>
#include <opencv2/calib3d.hpp>
#include <opencv2/imgproc.hpp>
#include <sstream>
#include <thread>

#include "bayes_stereo/lab/cli_args.hpp"
#include "bayes_stereo/lab/trainer.hpp"
#include "bayes_stereo/runtime/checkpoint.hpp"
#include "bayes_stereo/runtime/cpu_runtime.hpp"
#include "bayes_stereo/runtime/error.hpp"
#include "bayes_stereo/runtime/estimator.hpp"
#include "bayes_stereo/runtime/fast_ops.hpp"
#include "bayes_stereo/runtime/image_tensor.hpp"
#include "bayes_stereo/runtime/memory_budget.hpp"
#include "bayes_stereo/runtime/stage_profile.hpp"
#include "bayes_stereo/runtime/stereo_model.hpp"
#include "bayes_stereo/runtime/timing.hpp"

using namespace bayes_stereo::core;
using Clock = std::chrono::steady_clock;

namespace {

long peakRssMiB() {
  rusage ru{};
  getrusage(RUSAGE_SELF, &ru);
  return ru.ru_maxrss / 1024;
}

// A textured pair: left is multi-scale noise, right is left shifted by `shift` px (x_r = x_l - d).
std::pair<cv::Mat, cv::Mat> texturedPair(cv::Size size, int shift, std::uint64_t seed) {
  cv::RNG rng(seed);
  cv::Mat acc = cv::Mat::zeros(size.height, size.width + shift, CV_32F);
  for (int s : {1, 4, 16}) {
    cv::Mat n((size.height + s - 1) / s, (size.width + shift + s - 1) / s, CV_32F);
    rng.fill(n, cv::RNG::UNIFORM, 0.0, 1.0);
    cv::resize(n, n, acc.size(), 0, 0, cv::INTER_CUBIC);
    acc += n;
  }
  cv::Mat u8;
  acc.convertTo(u8, CV_8U, 255.0 / 3.0);
  cv::Mat left = u8(cv::Rect(shift, 0, size.width, size.height)).clone();
  cv::Mat right = u8(cv::Rect(0, 0, size.width, size.height)).clone();
  cv::cvtColor(left, left, cv::COLOR_GRAY2BGR);
  cv::cvtColor(right, right, cv::COLOR_GRAY2BGR);
  return {left, right};
}

struct Timing {
  double median = 0, min = 0;
};

template <typename Fn>
Timing timeIt(int repeats, Fn fn) {
  std::vector<double> t;
  for (int i = 0; i < repeats; ++i) {
    const auto t0 = Clock::now();
    fn();
    t.push_back(msSince(t0));
  }
  std::sort(t.begin(), t.end());
  return {t[t.size() / 2], t.front()};
}

cv::Size parseSize(const std::string& s) {
  int w = 0, h = 0;
  char x = 0;
  std::istringstream in(s);
  if (!(in >> w >> x >> h) || x != 'x' || !(in >> std::ws).eof() || w < 16 || h < 16 || w > 4096 ||
      h > 4096)
    throw ConfigError("--sizes: size '" + s +
                      "': expected WxH with 16 <= W, H <= 4096, e.g. 320x240");
  return {w, h};
}

std::vector<std::string> split(const std::string& s) {
  std::vector<std::string> out;
  std::stringstream ss(s);
  std::string item;
  while (std::getline(ss, item, ',')) out.push_back(item);
  return out;
}

std::string cpuModel() {
  std::ifstream in("/proc/cpuinfo");
  std::string line;
  while (std::getline(in, line))
    if (line.rfind("model name", 0) == 0) return line.substr(line.find(':') + 2);
  return "unknown CPU";
}

void usage() {
  std::cout
      << "benchmark [--model M] [--sizes 256x128,320x240,640x480] [--samples 1,8,50]\n"
         "          [--workers 1,2] [--threads-per-worker N] [--repeats 3]\n"
         "          [--uncertainty-mode mc[,propagation]] [--bf16-3d] [--no-avx512]\n"
         "          [--train-steps N] [--no-rss] [--profile (a per-stage table per frame row)]\n"
         "          [--write FILE.md (refuses a file benchmark did not write)] [--memory-budget-gb "
         "8]\n"
         "          [--propagation-correlation L (head levels; default: the checkpoint's)]\n"
         "          [--propagation-variance-scale K (default: the checkpoint's)]\n"
         "          [--propagation-method channel_mean_field|full (propagation mode; full: every\n"
         "           channel's variance, for the fidelity comparison; default "
         "channel_mean_field)]\n"
         "          [--weight-cache-mib N (MC's cache of drawn weights; 0 = off; default 16)]\n"
         "  M: checkpoint path or random:<variant>:<preset> (default random:probabilistic:fast)\n"
         "  The peak-RSS rows (unless --no-rss) run child processes: benchmark --rss-probe\n"
         "  [--rss-per-thread-arenas] (the node's allocator settings) --sizes WxH --samples T\n"
         "  [--repeats FRAMES (default 2)].\n"
         "  --no-avx512: the AVX2 loops even where the CPU has AVX-512F (the same bits).\n";
}

int rssProbe(const std::string& model, const InferenceFlags& inference, cv::Size size, int samples,
             int workers, int tpw, int frames) {
  auto m = StereoModel::load(model);
  inference.applyTo(*m);
  SamplerOptions so;
  so.num_samples = samples;
  so.num_workers = workers;
  so.threads_per_worker = tpw;
  StereoEstimator est(m, so);
  auto [l, r] = texturedPair(size, 8, 1);
  for (int i = 0; i < frames; ++i) est.estimate(l, r);
  std::cout << peakRssMiB() << std::endl;
  return 0;
}

// Peak RSS (MiB) of a child `benchmark --rss-probe`; `per_thread_arenas`: the allocator settings
// of bayes_stereo_node (configureCpuRuntime(false)) instead of the tools' single arena.
long runRssProbe(const std::string& model, const InferenceFlags& inference, cv::Size size,
                 int samples, int workers, int tpw, bool per_thread_arenas, int frames = 2) {
  std::string exe;
  {
    char buf[4096];
    const ssize_t n = readlink("/proc/self/exe", buf, sizeof(buf) - 1);
    exe = n > 0 ? std::string(buf, n) : "benchmark";
  }
  std::ostringstream c;
  c << "'" << exe << "' --rss-probe --model '" << model << "' --sizes " << size.width << "x"
    << size.height << " --samples " << samples << " --workers " << workers
    << " --threads-per-worker " << tpw << " --repeats " << frames << " --weight-cache-mib "
    << (inference.options.weight_cache_bytes >> 20)
    << (per_thread_arenas ? " --rss-per-thread-arenas" : "");
  FILE* p = popen(c.str().c_str(), "r");
  if (!p) return -1;
  long v = -1;
  if (fscanf(p, "%ld", &v) != 1) v = -1;
  pclose(p);
  return v;
}

/// Settings of one run, read from the command line (sizes in px, memory budget in bytes).
struct BenchConfig {
  std::string model_spec;
  int cores = 1;                      ///< hardware threads
  std::vector<cv::Size> sizes;        ///< px, at least one
  std::vector<int> samples, workers;  ///< T of the MC frames; worker counts
  int tpw_flag = 0;                   ///< --threads-per-worker; 0 = cores / workers
  int repeats = 3;                    ///< timed runs per entry
  int train_steps = 0;                ///< timed training steps; 0 = none
  bool profile = false;               ///< --profile: a per-stage table of each frame row
  double budget = 8e9;                ///< bytes
  std::vector<UncertaintyMode> modes;
  PropagationFlags propagation;  ///< --propagation-correlation, --propagation-variance-scale
  InferenceFlags inference;      ///< --propagation-method, --weight-cache-mib
  OutputFlags output;            ///< --upsampling, --softargmin-window, ...
  bool runs(UncertaintyMode m) const {
    return std::find(modes.begin(), modes.end(), m) != modes.end();
  }
  int threadsPerWorker(int w) const { return tpw_flag > 0 ? tpw_flag : std::max(1, cores / w); }
};

// The words every page this tool writes has (writeHeader): a file without them in its first lines
// is someone else's (a hand-written page) and is not overwritten.
constexpr const char* kMadeBy = "Made by `benchmark";

void refuseForeignFile(const std::string& path) {
  std::ifstream in(path);
  if (!in) return;  // a new file
  std::string line;
  for (int i = 0; i < 5 && std::getline(in, line); ++i)
    if (line.find(kMadeBy) != std::string::npos) return;  // after "Measured <date>. "
  throw InputError("--write '" + path +
                   "': refusing to overwrite a file benchmark did not write "
                   "(no '" +
                   std::string(kMadeBy) + "' in its first 5 lines); write elsewhere");
}

// Every flag but --uncertainty-mode (read after configureCpuRuntime(), as it always was), and
// proves --write writable and not someone else's page.
BenchConfig parseConfig(const CliArgs& args) {
  BenchConfig c;
  c.model_spec = args.str("--model", "random:probabilistic:fast");
  c.cores = std::max(1u, std::thread::hardware_concurrency());
  // Every flag is bounded before any arithmetic on it (--workers 0 once divided by zero,
  // --repeats 0 read an empty vector, --sizes "" indexed an empty one).
  for (const auto& s : split(args.str("--sizes", "256x128,320x240,640x480")))
    c.sizes.push_back(parseSize(s));
  if (c.sizes.empty())
    throw ConfigError("--sizes \"" + args.str("--sizes", "") + "\": needs at least one WxH");
  c.samples = args.integers("--samples", {1, 8, 50}, 1, 1000);
  c.workers = args.integers("--workers", {1, 2}, 1, 64);
  c.tpw_flag = static_cast<int>(args.integer("--threads-per-worker", 0, 0, 64));
  c.repeats = static_cast<int>(args.integer("--repeats", 3, 1, 1000));
  c.train_steps = static_cast<int>(args.integer("--train-steps", 0, 0, 100000));
  c.profile = args.has("--profile");
  c.budget = args.real("--memory-budget-gb", 8.0, 0.1, 1e4) * 1e9;
  c.propagation = PropagationFlags::read(args);
  c.inference = InferenceFlags::read(args);
  c.output = OutputFlags::read(args);
  if (args.has("--write")) {
    ensureWritableFile("--write", args.str("--write"));
    refuseForeignFile(args.str("--write"));
  }
  return c;
}

// The title, the machine and model, and the header of the table.
void writeHeader(std::ostringstream& md, int argc, char** argv, const BenchConfig& c,
                 const ModelOptions& opt) {
  utsname un{};
  uname(&un);
  md << "# Benchmarks\n\n";
  const std::time_t now = std::time(nullptr);
  char date[32];
  std::strftime(date, sizeof(date), "%Y-%m-%d", std::gmtime(&now));
  // scripts/make_benchmarks.sh names the commit; the tool itself does not need git.
  const char* commit = std::getenv("BAYES_STEREO_COMMIT");
  md << "Measured " << date;
  if (commit && *commit) md << " at commit `" << std::string(commit).substr(0, 40) << "`";
  md << ". ";
  md << kMadeBy;
  for (int i = 1; i < argc; ++i) md << " " << argv[i];
  md << "` on " << cpuModel() << ", " << c.cores << " cores, " << un.sysname << " " << un.release
     << " (" << cpuLoopsSummary() << ")"
     << ". Model `" << c.model_spec << "` (variant " << variantName(opt.variant) << ", preset "
     << opt.preset << ", D=" << opt.max_disparity << ", F=" << opt.features << ", volume at 1/"
     << opt.cost_volume_scale << ").\n\n";
  md << "Times in ms (median and min of " << c.repeats
     << " runs after one warm-up). A frame = T Monte-Carlo samples, every 2D/3D conv weight "
        "re-sampled per sample; \"frame propagation\" = the sampling-free mode "
        "(docs/propagation.md): "
        "a mean-weights pass plus one moment-propagation pass.\n\n";
  md << "| size | what | W x threads | median ms | min ms | ms/sample | SGBM median ms | ratio "
        "to "
        "SGBM |\n|---|---|---|---|---|---|---|---|\n";
}

// SGBM's disparity range for the model's: a multiple of 16.
int sgbmDisparities(int max_disparity) { return ((max_disparity + 15) / 16) * 16; }

// The SGBM anchor needs a pair wider than its disparity range plus its 5 px block (OpenCV throws
// from a destructor otherwise, which aborts): refuse such a size before any work.
void checkSgbmWidth(const cv::Size& size, int max_disparity) {
  const int min_width = sgbmDisparities(max_disparity) + 6;
  if (size.width < min_width)
    throw ConfigError("--sizes " + std::to_string(size.width) + "x" + std::to_string(size.height) +
                      ": the width must be >= " + std::to_string(min_width) +
                      " px for the SGBM anchor (this model's disparity range is " +
                      std::to_string(max_disparity) + " px)");
}

// The anchor row: OpenCV SGBM on the pair.
Timing benchSgbm(std::ostringstream& md, const cv::Mat& left, const cv::Mat& right,
                 int max_disparity, int repeats) {
  // Anchor: OpenCV SGBM 3-way, blockSize 5, same disparity range, same input.
  const int nd = sgbmDisparities(max_disparity);
  auto sgbm = cv::StereoSGBM::create(0, nd, 5, 8 * 3 * 25, 32 * 3 * 25, 1, 63, 10, 100, 32,
                                     cv::StereoSGBM::MODE_SGBM_3WAY);
  cv::Mat sgbm_out;
  sgbm->compute(left, right, sgbm_out);
  const Timing ts = timeIt(repeats, [&] { sgbm->compute(left, right, sgbm_out); });
  md << "| " << left.cols << "x" << left.rows << " | SGBM 3-way (anchor) | 1 x 1 | " << ts.median
     << " | " << ts.min << " | - | " << ts.median << " | 1.0 |\n";
  std::cout << left.cols << "x" << left.rows << " SGBM " << ts.median << " ms\n";
  return ts;
}

// The "one forward" row and, with --bf16-3d (`bf16_notes` set), the bf16 accuracy note.
void benchForward(std::ostringstream& md, std::ostringstream* bf16_notes, StereoModel& model,
                  const cv::Mat& left, const cv::Mat& right, const Timing& ts,
                  const BenchConfig& c) {
  // One forward (one sample) on the calling thread with all cores.
  at::set_num_threads(c.cores);
  model.prepare(left, right);
  cv::Mat d, v;
  if (bf16_notes) {
    // Accuracy of bf16 3D convs: one sample (same seed) in float and in bf16.
    cv::Mat d32, v32, d16, v16;
    setBf16Conv3dEnabled(false);
    model.predict(2, d32, v32);
    setBf16Conv3dEnabled(true);
    model.predict(2, d16, v16);
    const double mad = cv::mean(cv::abs(d32 - d16))[0];
    double mx = 0;
    cv::minMaxLoc(cv::abs(d32 - d16), nullptr, &mx);
    *bf16_notes << "- " << left.cols << "x" << left.rows
                << ": one sample (same seed), bf16 vs float 3D convs: mean |d difference| "
                << std::setprecision(4) << mad << " px, max " << mx << " px\n"
                << std::setprecision(1);
  }
  model.predict(1, d, v);
  const Timing tf = timeIt(c.repeats, [&] { model.predict(2, d, v); });
  md << "| " << left.cols << "x" << left.rows << " | one forward | 1 x " << c.cores << " | "
     << tf.median << " | " << tf.min << " | " << tf.median << " | " << ts.median << " | "
     << tf.median / ts.median << " |\n";
  std::cout << left.cols << "x" << left.rows << " forward " << tf.median << " ms\n";
}

// --profile: `repeats` more frames of `est` with the stage clock on, as a table of ms per frame
// (summed over the threads that ran a stage: the workers' "sample" stages add up to W times the
// wall time they overlap).
void profileFrames(std::ostringstream& profile, StereoEstimator& est, const cv::Mat& left,
                   const cv::Mat& right, const std::string& label, int repeats) {
  resetStageTotals();
  setStageProfiling(true);
  for (int i = 0; i < repeats; ++i) est.estimate(left, right);
  setStageProfiling(false);
  const auto totals = stageTotals();
  double frame = 0.0;
  for (const auto& t : totals)
    if (t.name == "frame") frame = t.ms / repeats;
  profile << "\n"
          << label << " (" << repeats << " frames, " << std::setprecision(1) << frame
          << " ms per frame):\n\n| stage | ms per frame | calls per frame | share of the frame |\n"
          << "|---|---|---|---|\n";
  for (const auto& t : totals)
    profile << "| " << t.name << " | " << std::setprecision(2) << t.ms / repeats << " | "
            << std::setprecision(1) << static_cast<double>(t.calls) / repeats << " | "
            << (frame > 0 ? 100.0 * t.ms / repeats / frame : 0.0) << "% |\n";
  std::cout << label << " profiled: " << frame << " ms per frame\n";
}

// The frame rows of `w` workers: propagation, then MC with each T (the modes asked for).
void benchFrames(std::ostringstream& md, std::ostringstream& profile,
                 const std::shared_ptr<StereoModel>& model, const cv::Mat& left,
                 const cv::Mat& right, int w, const Timing& ts, const BenchConfig& c) {
  const int tpw = c.threadsPerWorker(w);
  const std::string size = std::to_string(left.cols) + "x" + std::to_string(left.rows);
  SamplerOptions so;
  so.num_workers = w;
  so.threads_per_worker = tpw;
  c.output.applyTo(so);
  if (c.runs(UncertaintyMode::kPropagation)) {
    SamplerOptions sp = so;
    sp.uncertainty_mode = UncertaintyMode::kPropagation;
    StereoEstimator est(model, sp);
    est.estimate(left, right);
    const Timing tt = timeIt(c.repeats, [&] { est.estimate(left, right); });
    md << "| " << size << " | frame propagation | " << w << " x " << tpw << " | " << tt.median
       << " | " << tt.min << " | - | " << ts.median << " | " << tt.median / ts.median << " |\n";
    std::cout << size << " propagation W=" << w << "x" << tpw << " " << tt.median << " ms\n";
    if (c.profile)
      profileFrames(
          profile, est, left, right,
          size + ", frame propagation, " + std::to_string(w) + " x " + std::to_string(tpw),
          c.repeats);
  }
  if (!c.runs(UncertaintyMode::kMonteCarlo)) return;
  StereoEstimator est(model, so);
  for (int t : c.samples) {
    est.setNumSamples(t);
    est.estimate(left, right);
    const int reps = t >= 50 ? 1 : c.repeats;
    int run = 0;
    const Timing tt = timeIt(reps, [&] { run = est.estimate(left, right).samples; });
    md << "| " << size << " | frame T=" << t << " (" << run << " run) | " << w << " x " << tpw
       << " | " << tt.median << " | " << tt.min << " | " << tt.median / run << " | " << ts.median
       << " | " << tt.median / ts.median << " |\n";
    std::cout << size << " T=" << t << " W=" << w << "x" << tpw << " " << tt.median << " ms ("
              << tt.median / run << " ms/sample)\n";
    if (c.profile)
      profileFrames(profile, est, left, right,
                    size + ", frame T=" + std::to_string(t) + ", " + std::to_string(w) + " x " +
                        std::to_string(tpw),
                    reps);
  }
}

// The training-step sentence: one warm-up step, then --train-steps timed ones.
void benchTraining(std::ostringstream& md, const ModelOptions& opt, const BenchConfig& c) {
  at::set_num_threads(c.cores);
  torch::manual_seed(0);
  TrainOptions to;
  Trainer trainer(GcNet(opt), to);
  auto [l, r] = texturedPair({to.crop_width, to.crop_height}, 12, 3);
  auto lt = imageToTensor(l, opt.sizeMultiple());
  auto rt = imageToTensor(r, opt.sizeMultiple());
  auto gt = torch::full({1, to.crop_height, to.crop_width}, 12.0f);
  auto mask = torch::ones_like(gt);
  trainer.step(lt, rt, gt, mask);
  const Timing tt = timeIt(c.train_steps, [&] { trainer.step(lt, rt, gt, mask); });
  md << "\nTraining step (forward + backward + RMSProp, " << to.crop_width << "x" << to.crop_height
     << ", batch 1, " << (opt.isBayesian() ? "Flipout" : "deterministic") << ", " << c.cores
     << " threads): median " << tt.median << " ms, min " << tt.min << " ms over " << c.train_steps
     << " steps = " << static_cast<int>(3.6e6 / tt.median) << " steps/hour.\n";
  std::cout << "train step " << tt.median << " ms (" << static_cast<int>(3.6e6 / tt.median)
            << " steps/h)\n";
}

// Peak RSS at 640x480 with T=2 and T=50, each in a separate process.
void benchRss(std::ostringstream& md, const BenchConfig& c) {
  const cv::Size big(640, 480);
  const int w = c.workers.back();
  const int tpw = c.threadsPerWorker(w);
  auto pct = [](long a, long b) { return a > 0 ? 100.0 * (b - a) / a : 0.0; };
  const long r2 = runRssProbe(c.model_spec, c.inference, big, 2, w, tpw, false);
  const long r50 = runRssProbe(c.model_spec, c.inference, big, 50, w, tpw, false);
  const long n2 = runRssProbe(c.model_spec, c.inference, big, 2, w, tpw, true);
  const long n50 = runRssProbe(c.model_spec, c.inference, big, 50, w, tpw, true);
  // The same number of forwards as the T=50 probe (2 frames x 50): what a long-running T=2
  // process reaches, since the heap grows with the forwards run, not with T.
  const long r2_long = runRssProbe(c.model_spec, c.inference, big, 2, w, tpw, false, 50);
  md << std::fixed << "\nPeak RSS at 640x480 (separate processes, W=" << w << ", 2 frames each"
     << "): one malloc arena (the tools) T=2 " << r2 << " MiB, T=50 " << r50 << " MiB ("
     << std::setprecision(1) << pct(r2, r50)
     << "% more); per-thread arenas (bayes_stereo_node) T=2 " << n2 << " MiB, T=50 " << n50
     << " MiB (" << pct(n2, n50) << "% more). T=2 over 50 frames (as many forwards as T=50 "
     << "over 2), one arena: " << r2_long << " MiB (T=50 " << pct(r2_long, r50) << "% more).\n";
  std::cout << "peak RSS 640x480: one arena T=2 " << r2 << " MiB, T=50 " << r50
            << " MiB; per-thread arenas T=2 " << n2 << " MiB, T=50 " << n50
            << " MiB; one arena T=2 x 50 frames " << r2_long << " MiB\n";
}

}  // namespace

int main(int argc, char** argv) {
  return runToolMain(
      "benchmark", argc, argv, usage,
      [&]() -> int {
        CliArgs args(argc, argv,
                     unite({"--model", "--sizes", "--samples", "--workers", "--threads-per-worker",
                            "--repeats", "--train-steps", "--write", "--memory-budget-gb",
                            "--uncertainty-mode", "--propagation-correlation",
                            "--propagation-variance-scale"},
                           unite(OutputFlags::names(), InferenceFlags::names())),
                     {"--no-rss", "--rss-probe", "--rss-per-thread-arenas", "--bf16-3d",
                      "--no-avx512", "--profile"});
        BenchConfig c = parseConfig(args);
        configureCpuRuntime(/*single_arena=*/!args.has("--rss-per-thread-arenas"));
        if (args.has("--no-avx512")) setAvx512Enabled(false);
        for (const auto& m : split(args.str("--uncertainty-mode", "mc")))
          c.modes.push_back(parseUncertaintyMode(m));
        if (const auto w = requestBf16Conv3d(args.has("--bf16-3d")); !w.empty())
          std::cerr << "benchmark: warning: " << w << "\n";
        if (args.has("--rss-probe"))
          return rssProbe(c.model_spec, c.inference, c.sizes.at(0), c.samples.at(0),
                          c.workers.at(0), std::max(1, c.tpw_flag),
                          args.has("--repeats") ? c.repeats : 2);

        const bool bf16 = args.has("--bf16-3d") && bf16Conv3dActive();
        std::ostringstream bf16_notes;
        auto model = StereoModel::load(c.model_spec);
        c.propagation.applyTo(*model);
        c.inference.applyTo(*model);
        c.output.applyTo(*model);
        for (const auto& size : c.sizes) checkSgbmWidth(size, model->options().max_disparity);
        for (const auto& size : c.sizes)
          checkInputSize(
              model->options(), size, 1.0, *std::max_element(c.workers.begin(), c.workers.end()),
              c.budget,
              "--sizes " + std::to_string(size.width) + "x" + std::to_string(size.height));
        const auto& opt = model->options();
        std::ostringstream md;
        writeHeader(md, argc, argv, c, opt);
        std::cout << std::fixed << std::setprecision(1);
        std::ostringstream profile;
        profile << std::fixed;

        for (const auto& size : c.sizes) {
          const auto [left, right] = texturedPair(size, 12, 7);
          const Timing ts = benchSgbm(md, left, right, opt.max_disparity, c.repeats);
          benchForward(md, bf16 ? &bf16_notes : nullptr, *model, left, right, ts, c);
          for (int w : c.workers) benchFrames(md, profile, model, left, right, w, ts, c);
        }

        if (c.profile)
          md << "\nPer stage (`--profile`: the stage clock of `runtime/stage_profile`, on for "
                "these frames only; a stage's time includes its sub-stages'; `sample.*` are summed "
                "over the workers):\n"
             << profile.str();
        if (bf16) md << "\nAll 3D convolutions in bfloat16 (`--bf16-3d`):\n" << bf16_notes.str();
        if (c.train_steps > 0) benchTraining(md, opt, c);
        if (!args.has("--no-rss")) benchRss(md, c);
        std::cout << "peak RSS of this run: " << peakRssMiB() << " MiB\n";
        if (args.has("--write")) {
          std::ofstream out(args.str("--write"));
          out << md.str();
          std::cout << "wrote " << args.str("--write") << "\n";
        } else {
          std::cout << "\n" << md.str();
        }
        return 0;
      },
      "fewer or smaller --sizes, fewer --workers");
}
