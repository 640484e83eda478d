#include "bayes_stereo/core/stereo_model.hpp"

#include <dlfcn.h>
#include <malloc.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <mutex>
#include <nlohmann/json.hpp>
#include <opencv2/imgproc.hpp>
#include <sstream>

#include "bayes_stereo/core/checkpoint.hpp"
#include "bayes_stereo/core/error.hpp"
#include "bayes_stereo/core/uncertainty.hpp"

namespace bayes_stereo::core {

namespace {
constexpr const char* kMetaKey = "bayes_stereo_meta";
constexpr int kFormatVersion = 1;
}  // namespace

bool configureCpuRuntime() {
  static std::once_flag once;
  bool changed = false;
  std::call_once(once, [&] {
    // LibTorch frees and re-maps its multi-MB activations every forward; with glibc's default
    // mmap threshold each one costs a page-fault storm (~40% of a forward here). Keep freed memory
    // in the heap instead (docs/benchmarks.md has the measurement).
    changed = mallopt(M_MMAP_THRESHOLD, 1 << 30) == 1;
    changed = (mallopt(M_TRIM_THRESHOLD, 1 << 30) == 1) && changed;
    changed = (mallopt(M_TOP_PAD, 64 << 20) == 1) && changed;
    // Worker threads otherwise get their own arenas, whose heaps are capped at 64 MiB: larger
    // activations (the paper preset's volumes are ~200 MB) are then mmapped on every forward
    // regardless of the threshold. Measured: paper preset, 256x128, one sample on a 1-thread
    // worker 10.3 s -> 2.1 s with one arena.
    changed = (mallopt(M_ARENA_MAX, 1) == 1) && changed;
    // Debian's LibTorch calls BLAS through libblas.so.3; with libopenblas0-pthread behind that
    // name, OpenBLAS starts its own thread pool (one thread per core) regardless of
    // at::set_num_threads, and its idle threads busy-wait in sched_yield between the many small
    // sgemm calls. Measured: a 1-thread fast-preset training process spent ~30% of its time in
    // sched_yield and ran at ~2,900 steps/h; with one BLAS thread ~16,000 steps/h. LibTorch
    // parallelises around BLAS with its own pool, so OpenBLAS gets one thread. Looked up at run
    // time: no link dependency, and nothing to do with the reference BLAS.
    using SetThreads = void (*)(int);
    if (auto* set_threads =
            reinterpret_cast<SetThreads>(dlsym(RTLD_DEFAULT, "openblas_set_num_threads"))) {
      set_threads(1);
      changed = true;
    }
  });
  return changed;
}

void saveCheckpoint(const std::string& path, GcNet& net, const CheckpointMeta& meta) {
  nlohmann::json j;
  j["format_version"] = kFormatVersion;
  j["name"] = meta.name;
  j["random_weights"] = meta.random_weights;
  j["training"] = meta.training;
  j["steps"] = meta.steps;
  j["sigma_scale"] = meta.sigma_scale;
  j["options"] = nlohmann::json::parse(net->options().toJson());
  try {
    torch::serialize::OutputArchive ar;
    net->save(ar);
    ar.write(kMetaKey, c10::IValue(j.dump()));
    const std::string tmp = path + ".tmp";
    ar.save_to(tmp);
    std::filesystem::rename(tmp, path);  // never leave a half-written checkpoint under `path`
  } catch (const std::exception& e) {
    throw ModelLoadError("cannot write checkpoint '" + path + "': " + e.what());
  }
}

LoadedNetwork loadCheckpoint(const std::string& path, const std::optional<ModelOptions>& expected) {
  if (!std::filesystem::is_regular_file(path))
    throw ModelLoadError("model file '" + path + "' does not exist or is not a file");
  torch::serialize::InputArchive ar;
  try {
    ar.load_from(path);
  } catch (const std::exception& e) {
    throw ModelLoadError("model file '" + path +
                         "' is not a readable bayes_stereo checkpoint (truncated or not a LibTorch "
                         "archive)");
  }
  LoadedNetwork out;
  try {
    c10::IValue v;
    if (!ar.try_read(kMetaKey, v) || !v.isString())
      throw ModelLoadError("model file '" + path + "' has no bayes_stereo metadata");
    const auto j = nlohmann::json::parse(v.toStringRef());
    const int version = j.at("format_version").get<int>();
    if (version != kFormatVersion)
      throw ModelLoadError("model file '" + path + "' has format version " +
                           std::to_string(version) + ", this build reads " +
                           std::to_string(kFormatVersion));
    out.options = ModelOptions::fromJson(j.at("options").dump());
    out.meta.format_version = version;
    out.meta.name = j.at("name").get<std::string>();
    out.meta.random_weights = j.at("random_weights").get<bool>();
    out.meta.training = j.at("training").get<std::string>();
    out.meta.steps = j.at("steps").get<long long>();
    if (j.contains("sigma_scale")) out.meta.sigma_scale = j.at("sigma_scale").get<double>();
    if (!(std::isfinite(out.meta.sigma_scale) && out.meta.sigma_scale > 0.0))
      throw ModelLoadError("model file '" + path + "' has sigma_scale " +
                           std::to_string(out.meta.sigma_scale) + " (must be finite and > 0)");
  } catch (const ModelLoadError&) {
    throw;
  } catch (const std::exception& e) {
    throw ModelLoadError("model file '" + path + "' has malformed metadata: " + e.what());
  }
  if (expected && *expected != out.options)
    throw ModelLoadError("model file '" + path + "' holds " + out.options.toJson() +
                         " but the caller asked for " + expected->toJson());
  out.net = GcNet(out.options);
  try {
    out.net->load(ar);
  } catch (const std::exception& e) {
    throw ModelLoadError("model file '" + path +
                         "' does not match its metadata: " + std::string(e.what()).substr(0, 300));
  }
  out.net->eval();
  return out;
}

LoadedNetwork randomNetwork(const std::string& spec) {
  // random:<variant>:<preset>[:seed]
  std::vector<std::string> parts;
  size_t start = 0;
  while (true) {
    const size_t p = spec.find(':', start);
    parts.push_back(spec.substr(start, p - start));
    if (p == std::string::npos) break;
    start = p + 1;
  }
  if (parts.size() < 3 || parts.size() > 5 || parts[0] != "random")
    throw ConfigError("model spec '" + spec +
                      "': expected random:<variant>:<preset>[:seed[:key=value,...]]");
  LoadedNetwork out;
  out.options = ModelOptions::fromPreset(parts[2], parseVariant(parts[1]));
  if (parts.size() == 5) {
    // Architecture overrides, e.g. features=12,volume_features=8 (for design sweeps).
    auto j = nlohmann::json::parse(out.options.toJson());
    std::stringstream ss(parts[4]);
    std::string kv;
    while (std::getline(ss, kv, ',')) {
      const auto eq = kv.find('=');
      if (eq == std::string::npos || !j.contains(kv.substr(0, eq)) || kv.substr(0, eq) == "variant")
        throw ConfigError("model spec '" + spec + "': bad override '" + kv + "'");
      const std::string key = kv.substr(0, eq), val = kv.substr(eq + 1);
      if (key == "preset")
        j[key] = val;
      else if (j[key].is_number_integer())
        j[key] = std::stoi(val);
      else
        j[key] = std::stod(val);
    }
    out.options = ModelOptions::fromJson(j.dump());
  }
  std::uint64_t seed = 0;
  if (parts.size() >= 4) {
    try {
      seed = std::stoull(parts[3]);
    } catch (const std::exception&) {
      throw ConfigError("model spec '" + spec + "': seed '" + parts[3] + "' is not a number");
    }
  }
  torch::manual_seed(seed);
  out.net = GcNet(out.options);
  out.net->eval();
  out.meta.name = spec;
  out.meta.random_weights = true;
  out.meta.training = "untrained (random initialisation, seed " + std::to_string(seed) + ")";
  return out;
}

torch::Tensor imageToTensor(const cv::Mat& image, int64_t multiple) {
  cv::Mat bgr;
  if (image.channels() == 1)
    cv::cvtColor(image, bgr, cv::COLOR_GRAY2BGR);
  else if (image.channels() == 4)
    cv::cvtColor(image, bgr, cv::COLOR_BGRA2BGR);
  else
    bgr = image;
  cv::Mat f;
  bgr.convertTo(f, CV_32FC3, 1.0 / 255.0);
  // Per-channel standardisation: robust to exposure differences between rigs.
  cv::Scalar mean, stddev;
  cv::meanStdDev(f, mean, stddev);
  for (int c = 0; c < 3; ++c) stddev[c] = std::max(stddev[c], 1e-2);
  cv::subtract(f, mean, f);
  cv::divide(f, stddev, f);
  const int ph = static_cast<int>((multiple - f.rows % multiple) % multiple);
  const int pw = static_cast<int>((multiple - f.cols % multiple) % multiple);
  if (ph || pw) cv::copyMakeBorder(f, f, 0, ph, 0, pw, cv::BORDER_REPLICATE);
  return torch::from_blob(f.data, {f.rows, f.cols, 3}, torch::kFloat)
      .permute({2, 0, 1})
      .unsqueeze(0)
      .contiguous();
}

struct StereoModel::Impl {
  LoadedNetwork loaded;
  torch::Tensor left, right;
  int rows = 0, cols = 0;
};

StereoModel::StereoModel(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
StereoModel::~StereoModel() = default;

std::shared_ptr<StereoModel> StereoModel::load(const std::string& spec,
                                               const std::optional<ModelOptions>& expected) {
  configureCpuRuntime();
  auto impl = std::make_unique<Impl>();
  if (spec.rfind("random:", 0) == 0) {
    impl->loaded = randomNetwork(spec);
    if (expected && *expected != impl->loaded.options)
      throw ModelLoadError("model '" + spec + "' does not match the requested options " +
                           expected->toJson());
  } else {
    impl->loaded = loadCheckpoint(spec, expected);
  }
  return std::make_shared<StereoModel>(std::move(impl));
}

const ModelOptions& StereoModel::options() const { return impl_->loaded.options; }
const CheckpointMeta& StereoModel::meta() const { return impl_->loaded.meta; }
bool StereoModel::stochastic() const { return impl_->loaded.options.isBayesian(); }
void StereoModel::initWorkerThread(int threads) const { at::set_num_threads(threads); }
double StereoModel::varianceScale() const {
  return impl_->loaded.meta.sigma_scale * impl_->loaded.meta.sigma_scale;
}
void StereoModel::setSigmaScale(double sigma_scale) {
  if (!(std::isfinite(sigma_scale) && sigma_scale > 0.0))
    throw ConfigError("sigma_scale must be finite and > 0, got " + std::to_string(sigma_scale));
  impl_->loaded.meta.sigma_scale = sigma_scale;
}

void StereoModel::prepare(const cv::Mat& left, const cv::Mat& right) {
  const int64_t m = impl_->loaded.options.sizeMultiple();
  impl_->left = imageToTensor(left, m);
  impl_->right = imageToTensor(right, m);
  impl_->rows = left.rows;
  impl_->cols = left.cols;
}

void StereoModel::predict(std::uint64_t seed, cv::Mat& disparity, cv::Mat& variance) const {
  if (!impl_->left.defined()) throw InputError("StereoModel::predict called before prepare()");
  c10::InferenceMode guard;
  SampleContext ctx;
  ctx.mode = stochastic() ? SampleMode::kSampled : SampleMode::kMean;
  ctx.generator = at::make_generator<at::CPUGeneratorImpl>(seed);
  auto out = impl_->loaded.net->forward(impl_->left, impl_->right, ctx);
  using torch::indexing::Slice;
  auto crop = [&](const torch::Tensor& t) {
    return t.index({0, Slice(0, impl_->rows), Slice(0, impl_->cols)}).contiguous();
  };
  auto d = crop(out.disparity);
  disparity.create(impl_->rows, impl_->cols, CV_32FC1);
  std::memcpy(disparity.data, d.data_ptr<float>(), d.numel() * sizeof(float));
  variance.create(impl_->rows, impl_->cols, CV_32FC1);
  if (out.log_var.defined()) {
    auto s = crop(out.log_var);
    const cv::Mat log_scale(impl_->rows, impl_->cols, CV_32FC1, s.data_ptr<float>());
    aleatoricVarianceFromLogScale(log_scale, variance);
  } else {
    variance.setTo(0.0f);
  }
}

}  // namespace bayes_stereo::core
