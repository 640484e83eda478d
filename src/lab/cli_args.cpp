#include "bayes_stereo/lab/cli_args.hpp"

#include <ATen/Parallel.h>
#include <unistd.h>

#include <cmath>
#include <csignal>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <limits>
#include <new>
#include <opencv2/core.hpp>
#include <sstream>
#include <thread>

#include "bayes_stereo/runtime/error.hpp"
#include "bayes_stereo/runtime/stereo_model.hpp"

namespace bayes_stereo::core {

PropagationFlags PropagationFlags::read(const CliArgs& a) {
  PropagationFlags f;
  if (a.has("--propagation-correlation"))
    f.level_correlation =
        a.real("--propagation-correlation", 0.0, 0.0, kMaxPropagationLevelCorrelation);
  if (a.has("--propagation-variance-scale"))
    f.variance_scale =
        a.real("--propagation-variance-scale", 1.0, 1e-6, kMaxPropagationVarianceScale);
  return f;
}

InferenceFlags InferenceFlags::read(const CliArgs& a) {
  InferenceFlags f;
  const std::string method =
      a.str("--propagation-method", propagationMethodName(f.options.propagation));
  try {
    f.options.propagation = parsePropagationMethod(method);
  } catch (const ConfigError&) {
    throw ConfigError("--propagation-method " + method + ": expected channel_mean_field or full");
  }
  const long long mib = a.integer("--weight-cache-mib", kDefaultWeightCacheBytes >> 20, 0,
                                  static_cast<long long>(kMaxWeightCacheBytes >> 20));
  f.options.weight_cache_bytes = static_cast<std::size_t>(mib) << 20;
  f.options.validate();
  return f;
}

std::set<std::string> InferenceFlags::names() {
  return {"--propagation-method", "--weight-cache-mib"};
}

void InferenceFlags::applyTo(StereoModel& model) const { model.setInferenceOptions(options); }

OutputFlags OutputFlags::read(const CliArgs& a) {
  OutputFlags f;
  f.max_input_pixels = a.integer("--max-input-pixels", 0, 0, 100'000'000);
  if (f.max_input_pixels != 0 && f.max_input_pixels < 1024)
    throw ConfigError("--max-input-pixels " + std::to_string(f.max_input_pixels) +
                      ": must be 0 (no budget) or >= 1024 px");
  f.upsampling = parseUpsampleMethod(a.str("--upsampling", upsampleMethodName(f.upsampling)));
  f.joint_bilateral.sigma_colour =
      a.real("--jbu-sigma-colour", f.joint_bilateral.sigma_colour, 1e-3, 1000.0);
  f.joint_bilateral.sigma_space =
      a.real("--jbu-sigma-space", f.joint_bilateral.sigma_space, 1e-3, 16.0);
  const std::string fusion = a.str("--fusion", "none");
  if (fusion != "none" && fusion != "sgbm")
    throw ConfigError("--fusion " + fusion + ": expected none or sgbm");
  SgbmFusionOptions& fu = f.sgbm_fusion;
  fu.enabled = fusion == "sgbm";
  fu.measurement_variance =
      a.real("--fusion-measurement-variance", fu.measurement_variance, 1e-6, 100.0);
  fu.gate = a.real("--fusion-gate", fu.gate, 1e-3, 10.0);
  fu.max_innovation = a.real("--fusion-max-innovation", fu.max_innovation, 1e-3, 64.0);
  if (a.has("--softargmin-window"))
    f.softargmin_window =
        static_cast<int>(a.integer("--softargmin-window", 0, 0, kMaxSoftArgminWindow));
  return f;
}

std::set<std::string> OutputFlags::names() {
  return {"--max-input-pixels",
          "--upsampling",
          "--jbu-sigma-colour",
          "--jbu-sigma-space",
          "--softargmin-window",
          "--fusion",
          "--fusion-measurement-variance",
          "--fusion-gate",
          "--fusion-max-innovation"};
}

void OutputFlags::applyTo(SamplerOptions& so) const {
  so.max_input_pixels = max_input_pixels;
  so.upsampling = upsampling;
  so.joint_bilateral = joint_bilateral;
  so.sgbm_fusion = sgbm_fusion;
}

void OutputFlags::applyTo(StereoModel& model) const {
  if (softargmin_window >= 0) model.setSoftArgminWindow(softargmin_window);
  model.setHeadResolutionOutput(upsampling == UpsampleMethod::kJointBilateral);
}

std::set<std::string> unite(std::set<std::string> a, const std::set<std::string>& b) {
  a.insert(b.begin(), b.end());
  return a;
}

void PropagationFlags::applyTo(StereoModel& model) const {
  if (level_correlation >= 0.0) model.setPropagationLevelCorrelation(level_correlation);
  if (variance_scale > 0.0) model.setPropagationVarianceScale(variance_scale);
}

CliArgs::CliArgs(int argc, char** argv, const std::set<std::string>& value_flags,
                 const std::set<std::string>& switches) {
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    if (switches.count(a)) {
      switches_.insert(a);
    } else if (value_flags.count(a)) {
      if (i + 1 >= argc) throw ConfigError("flag " + a + " needs a value");
      values_[a].push_back(argv[++i]);
    } else {
      throw ConfigError("unknown argument '" + a + "' (see --help)");
    }
  }
}

bool CliArgs::wantsHelp(int argc, char** argv) {
  for (int i = 1; i < argc; ++i)
    if (std::string(argv[i]) == "--help") return true;
  return false;
}

bool CliArgs::has(const std::string& flag) const {
  return switches_.count(flag) || values_.count(flag);
}

std::string CliArgs::str(const std::string& flag) const {
  auto it = values_.find(flag);
  if (it == values_.end()) throw ConfigError("missing required flag " + flag);
  return it->second.back();
}

std::string CliArgs::str(const std::string& flag, const std::string& fallback) const {
  auto it = values_.find(flag);
  return it == values_.end() ? fallback : it->second.back();
}

std::vector<std::string> CliArgs::all(const std::string& flag) const {
  auto it = values_.find(flag);
  return it == values_.end() ? std::vector<std::string>{} : it->second;
}

namespace {

// The whole of `text` as one number (std::stoll / std::stod: nothing left over, not empty, in
// range); false otherwise.
bool parseWhole(const std::string& text, long long& out) {
  size_t used = 0;
  try {
    out = std::stoll(text, &used);
  } catch (const std::exception&) {
    return false;
  }
  return !text.empty() && used == text.size();
}

bool parseWhole(const std::string& text, double& out) {
  size_t used = 0;
  try {
    out = std::stod(text, &used);
  } catch (const std::exception&) {
    return false;
  }
  return !text.empty() && used == text.size();
}

std::string num(double v) {
  std::ostringstream o;
  o << v;
  return o.str();
}

std::vector<std::string> commaItems(const std::string& text) {
  std::vector<std::string> out;
  std::stringstream ss(text);
  std::string item;
  while (std::getline(ss, item, ',')) out.push_back(item);
  return out;
}

}  // namespace

long long CliArgs::integer(const std::string& flag, long long fallback) const {
  if (!values_.count(flag)) return fallback;
  const std::string v = str(flag);
  long long out = 0;
  if (!parseWhole(v, out)) throw ConfigError(flag + " " + v + ": not an integer");
  return out;
}

double CliArgs::real(const std::string& flag, double fallback) const {
  if (!values_.count(flag)) return fallback;
  const std::string v = str(flag);
  double out = 0;
  if (!parseWhole(v, out)) throw ConfigError(flag + " " + v + ": not a number");
  return out;
}

std::vector<int> CliArgs::integers(const std::string& flag,
                                   const std::vector<int>& fallback) const {
  if (!values_.count(flag)) return fallback;
  std::vector<int> out;
  for (const std::string& item : commaItems(str(flag))) {
    long long v = 0;
    if (!parseWhole(item, v) || v < std::numeric_limits<int>::min() ||
        v > std::numeric_limits<int>::max())
      throw ConfigError(flag + " " + str(flag) + ": '" + item + "' is not an integer");
    out.push_back(static_cast<int>(v));
  }
  return out;
}

long long CliArgs::integer(const std::string& flag, long long fallback, long long lo,
                           long long hi) const {
  const long long v = integer(flag, fallback);
  if (v < lo || v > hi)
    throw ConfigError(flag + " " + (values_.count(flag) ? str(flag) : std::to_string(v)) +
                      ": must be an integer in [" + std::to_string(lo) + ", " + std::to_string(hi) +
                      "]");
  return v;
}

double CliArgs::real(const std::string& flag, double fallback, double lo, double hi) const {
  const double v = real(flag, fallback);
  if (!std::isfinite(v) || v < lo || v > hi)
    throw ConfigError(flag + " " + (values_.count(flag) ? str(flag) : num(v)) +
                      ": must be a number in [" + num(lo) + ", " + num(hi) + "]");
  return v;
}

std::vector<int> CliArgs::integers(const std::string& flag, const std::vector<int>& fallback,
                                   int lo, int hi) const {
  const std::vector<int> v = integers(flag, fallback);
  if (v.empty()) throw ConfigError(flag + " \"" + str(flag, "") + "\": needs at least one value");
  for (int x : v)
    if (x < lo || x > hi)
      throw ConfigError(flag + " " + str(flag, "") + ": " + std::to_string(x) + " is not in [" +
                        std::to_string(lo) + ", " + std::to_string(hi) + "]");
  return v;
}

std::vector<double> CliArgs::reals(const std::string& flag, const std::vector<double>& fallback,
                                   double lo, double hi) const {
  if (!values_.count(flag)) return fallback;
  std::vector<double> out;
  for (const std::string& item : commaItems(str(flag))) {
    double v = 0;
    if (!parseWhole(item, v))
      throw ConfigError(flag + " " + str(flag) + ": '" + item + "' is not a number");
    if (!std::isfinite(v) || v < lo || v > hi)
      throw ConfigError(flag + " " + str(flag) + ": " + item + " is not in [" + num(lo) + ", " +
                        num(hi) + "]");
    out.push_back(v);
  }
  if (out.empty()) throw ConfigError(flag + " \"" + str(flag) + "\": needs at least one value");
  return out;
}

cv::Size parseSize(const std::string& flag, const std::string& text, int lo, int hi) {
  const auto x = text.find('x');
  long long w = 0, h = 0;
  if (x == std::string::npos || !parseWhole(text.substr(0, x), w) ||
      !parseWhole(text.substr(x + 1), h) || w < lo || w > hi || h < lo || h > hi)
    throw ConfigError(flag + " " + text + ": expected WxH with " + std::to_string(lo) +
                      " <= W, H <= " + std::to_string(hi) + " (e.g. 320x240)");
  return {static_cast<int>(w), static_cast<int>(h)};
}

void ensureWritableDir(const std::string& flag, const std::string& dir) {
  namespace fs = std::filesystem;
  if (dir.empty()) throw InputError(flag + " is empty");
  std::error_code ec;
  fs::create_directories(dir, ec);
  if (!fs::is_directory(dir))
    throw InputError(flag + " '" + dir + "' is not a folder and cannot be created" +
                     (ec ? ": " + ec.message() : std::string()));
  const fs::path probe = fs::path(dir) / (".bayes_stereo_write_probe_" + std::to_string(getpid()));
  {
    std::ofstream out(probe);
    out << "probe\n";
    out.flush();
    if (!out) {
      fs::remove(probe, ec);
      throw InputError(flag + " '" + dir + "' is not writable");
    }
  }
  fs::remove(probe, ec);
}

void ensureWritableFile(const std::string& flag, const std::string& file) {
  namespace fs = std::filesystem;
  if (file.empty()) throw InputError(flag + " is empty");
  const fs::path p(file);
  if (fs::is_directory(p)) throw InputError(flag + " '" + file + "' is a folder, not a file");
  const fs::path parent = p.has_parent_path() ? p.parent_path() : fs::path(".");
  if (!fs::is_directory(parent))
    throw InputError(flag + " '" + file + "': folder '" + parent.string() + "' does not exist");
  if (access(parent.c_str(), W_OK) != 0 || (fs::exists(p) && access(p.c_str(), W_OK) != 0))
    throw InputError(flag + " '" + file + "' is not writable");
}

int runToolMain(const std::string& tool, int argc, char** argv, void (*usage)(),
                const std::function<int()>& body, const std::string& oom_hint) {
  if (CliArgs::wantsHelp(argc, argv)) {
    usage();
    return 0;
  }
  try {
    return body();
  } catch (const Error& e) {  // ConfigError, InputError, ModelLoadError, ModelError
    std::cerr << tool << ": " << firstLine(e.what()) << "\n";
    return 2;
  } catch (const cv::Exception& e) {  // OpenCV on a file it could not handle
    std::cerr << tool << ": OpenCV: " << firstLine(e.what()) << "\n";
    return 2;
  } catch (const std::bad_alloc&) {
    std::cerr << tool << ": out of memory (" << oom_hint << ")\n";
    return 2;
  } catch (const std::exception& e) {
    std::cerr << tool << ": unexpected error: " << firstLine(e.what()) << "\n";
    return 1;
  }
}

SamplerOptions readSamplerFlags(const CliArgs& a, int default_samples) {
  const int cores = static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
  SamplerOptions so;
  so.num_samples = static_cast<int>(a.integer("--samples", default_samples, 1, 10000));
  so.seed =
      static_cast<std::uint64_t>(a.integer("--seed", 0, 0, std::numeric_limits<long long>::max()));
  so.num_workers = static_cast<int>(a.integer("--workers", std::min(2, cores), 1, 64));
  so.threads_per_worker = static_cast<int>(
      a.integer("--threads-per-worker", std::max(1, cores / so.num_workers), 1, 64));
  return so;
}

std::string applyThreadsAndCommand(const CliArgs& a, int argc, char** argv) {
  const int threads = static_cast<int>(
      a.integer("--threads", std::max(1u, std::thread::hardware_concurrency()), 1, 256));
  at::set_num_threads(threads);
  std::string command;
  for (int i = 0; i < argc; ++i) command += (i ? " " : "") + std::string(argv[i]);
  return command;
}

namespace {
std::atomic<bool> g_stop_requested{false};
void requestStop(int) { g_stop_requested.store(true); }
}  // namespace

const std::atomic<bool>* stopOnSignals() {
  std::signal(SIGINT, requestStop);
  std::signal(SIGTERM, requestStop);
  return &g_stop_requested;
}

}  // namespace bayes_stereo::core
