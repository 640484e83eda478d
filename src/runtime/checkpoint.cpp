#include "bayes_stereo/runtime/checkpoint.hpp"

#include <c10/core/CPUAllocator.h>
#include <malloc.h>

#include <cmath>
#include <filesystem>
#include <limits>
#include <list>
#include <nlohmann/json.hpp>
#include <set>
#include <sstream>

#include "bayes_stereo/runtime/error.hpp"

namespace bayes_stereo::core {

namespace {
constexpr const char* kMetaKey = "bayes_stereo_meta";
constexpr int kFormatVersion = 1;
}  // namespace

void saveCheckpoint(const std::string& path, GcNet& net, const CheckpointMeta& meta) {
  nlohmann::json j;
  j["format_version"] = kFormatVersion;
  j["name"] = meta.name;
  j["random_weights"] = meta.random_weights;
  j["training"] = meta.training;
  j["steps"] = meta.steps;
  j["sigma_scale"] = meta.sigma_scale;
  j["propagation_level_correlation"] = meta.propagation_level_correlation;
  j["propagation_variance_scale"] = meta.propagation_variance_scale;
  j["softargmin_window"] = meta.softargmin_window;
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

void checkCheckpointBounds(const ModelOptions& o) {
  o.validate();
  auto require = [](bool ok, const std::string& field, long long value, const std::string& why) {
    if (!ok)
      throw ConfigError("ModelOptions." + field + " = " + std::to_string(value) + ": " + why +
                        " (checkpoint bound)");
  };
  // What a model of this project can use; each bound keeps one frame's memory and one load's
  // time small (the paper preset is F=32, V=32, 8 blocks, D=192, 4 levels).
  require(o.max_disparity <= kMaxCheckpointDisparity, "max_disparity", o.max_disparity,
          "must be <= " + std::to_string(kMaxCheckpointDisparity));
  require(o.features <= kMaxCheckpointFeatures, "features", o.features,
          "must be <= " + std::to_string(kMaxCheckpointFeatures));
  require(o.volume_features <= kMaxCheckpointVolumeFeatures, "volume_features", o.volume_features,
          "must be <= " + std::to_string(kMaxCheckpointVolumeFeatures));
  require(o.residual_blocks <= kMaxCheckpointResidualBlocks, "residual_blocks", o.residual_blocks,
          "must be <= " + std::to_string(kMaxCheckpointResidualBlocks));
}

namespace {

// The record `dotted` (e.g. "features.out.weight_mu") of the archive's module tree, or an
// undefined IValue when it is absent or not a tensor. Reads nothing into our network, so a
// record can never replace a parameter's shape (LibTorch's own Module::load does that).
bool findRecord(torch::serialize::InputArchive& root, const std::string& dotted,
                torch::Tensor& out) {
  torch::serialize::InputArchive* cur = &root;
  std::list<torch::serialize::InputArchive> chain;  // stable addresses
  size_t start = 0;
  while (true) {
    const size_t dot = dotted.find('.', start);
    const std::string part = dotted.substr(start, dot - start);
    if (dot == std::string::npos) {
      c10::IValue v;
      if (!cur->try_read(part, v) || !v.isTensor()) return false;
      out = v.toTensor();
      return true;
    }
    chain.emplace_back();
    if (!cur->try_read(part, chain.back())) return false;
    cur = &chain.back();
    start = dot + 1;
  }
}

// Bytes the tensor's view reaches into its storage (0 for an empty tensor).
int64_t bytesNeeded(const torch::Tensor& t) {
  if (t.numel() == 0) return 0;
  int64_t last = t.storage_offset();
  for (int64_t d = 0; d < t.dim(); ++d) {
    if (t.stride(d) < 0) return std::numeric_limits<int64_t>::max();
    last += (t.size(d) - 1) * t.stride(d);
  }
  return (last + 1) * static_cast<int64_t>(t.element_size());
}

// Bytes actually allocated for a storage read from an archive. LibTorch sizes a loaded storage by
// the element count in data.pkl, not by its data record: a record shorter than that count says
// would be read past its end (a malformed file once had a 16-byte block read as 9216 bytes). The
// record is read into one block from LibTorch's CPU allocator (posix_memalign), whose usable size
// glibc knows (ASan reports the exact request). 0 for a null pointer (a zero-length record).
size_t allocatedBytes(const void* data) {
  static const bool malloc_backed = [] {
    // The probe guards the assumption: LibTorch's CPU allocator hands out glibc blocks.
    auto probe = c10::GetCPUAllocator()->allocate(1000);
    return probe.get() != nullptr && malloc_usable_size(probe.get()) >= 1000;
  }();
  if (data == nullptr) return 0;
  if (!malloc_backed) return std::numeric_limits<size_t>::max();  // cannot tell: other checks only
  return malloc_usable_size(const_cast<void*>(data));
}

std::string shapeText(c10::IntArrayRef s) {
  std::ostringstream o;
  o << s;
  return o.str();
}

// Checks one record against what the network needs and copies it in. Throws ModelLoadError
// naming the record.
void loadRecord(const std::string& path, const std::string& name, torch::Tensor& record,
                torch::Tensor& target) {
  auto fail = [&](const std::string& why) {
    throw ModelLoadError("model file '" + path + "': record '" + name + "' " + why);
  };
  if (!record.defined()) fail("is undefined");
  if (record.scalar_type() != target.scalar_type())
    fail(std::string("has dtype ") + c10::toString(record.scalar_type()) + ", expected " +
         c10::toString(target.scalar_type()));
  if (record.sizes() != target.sizes())
    fail("has shape " + shapeText(record.sizes()) + " but the architecture in the metadata needs " +
         shapeText(target.sizes()));
  if (record.layout() != torch::kStrided || !record.device().is_cpu())
    fail("is not a dense CPU tensor");
  if (record.numel() > 0) {
    const auto storage_bytes = static_cast<int64_t>(record.storage().nbytes());
    if (storage_bytes == 0 || record.storage().data() == nullptr)
      fail("is empty (zero-length data) but declares shape " + shapeText(record.sizes()));
    if (bytesNeeded(record) > storage_bytes)
      fail("is truncated: " + std::to_string(storage_bytes) + " bytes of data for shape " +
           shapeText(record.sizes()) + " (" + std::to_string(bytesNeeded(record)) + " needed)");
    const size_t allocated = allocatedBytes(record.storage().data());
    if (allocated < static_cast<size_t>(storage_bytes))
      fail(allocated == 0
               ? "is empty (zero-length data) but declares shape " + shapeText(record.sizes())
               : "is truncated: its data record holds at most " + std::to_string(allocated) +
                     " bytes, shape " + shapeText(record.sizes()) + " needs " +
                     std::to_string(storage_bytes));
  }
  if (record.is_floating_point()) {
    if (!torch::isfinite(record).all().item<bool>()) fail("holds non-finite values (NaN or inf)");
    if (name.size() >= 12 && name.compare(name.size() - 12, 12, ".running_var") == 0 &&
        record.numel() > 0 && record.min().item<double>() < 0.0)
      fail("holds a negative variance");
  }
  torch::NoGradGuard ng;
  target.copy_(record);
}

// The metadata's fields past the options into meta, each bounded (sigma_scale finite and > 0,
// softargmin_window in [0, kMaxSoftArgminWindow], the propagation settings).
void readMetaFields(const nlohmann::json& j, const std::string& path, CheckpointMeta& meta) {
  meta.name = j.at("name").get<std::string>();
  meta.random_weights = j.at("random_weights").get<bool>();
  meta.training = j.at("training").get<std::string>();
  meta.steps = j.at("steps").get<long long>();
  if (j.contains("sigma_scale")) meta.sigma_scale = j.at("sigma_scale").get<double>();
  if (!(std::isfinite(meta.sigma_scale) && meta.sigma_scale > 0.0))
    throw ModelLoadError("model file '" + path + "' has sigma_scale " +
                         std::to_string(meta.sigma_scale) + " (must be finite and > 0)");
  if (j.contains("propagation_level_correlation"))
    meta.propagation_level_correlation = j.at("propagation_level_correlation").get<double>();
  if (j.contains("propagation_variance_scale"))
    meta.propagation_variance_scale = j.at("propagation_variance_scale").get<double>();
  if (j.contains("softargmin_window"))
    meta.softargmin_window = j.at("softargmin_window").get<int>();
  if (meta.softargmin_window < 0 || meta.softargmin_window > kMaxSoftArgminWindow)
    throw ModelLoadError("model file '" + path + "' has softargmin_window " +
                         std::to_string(meta.softargmin_window) + " (must be in [0, " +
                         std::to_string(kMaxSoftArgminWindow) + "])");
  try {
    checkPropagationSettings(meta);
  } catch (const ConfigError& e) {
    throw ModelLoadError("model file '" + path + "' has " + e.what());
  }
}

// The archive's metadata record into out.options (within the checkpoint bounds) and out.meta;
// anything malformed is a ModelLoadError naming the file.
void readCheckpointMeta(torch::serialize::InputArchive& ar, const std::string& path,
                        LoadedNetwork& out) {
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
    checkCheckpointBounds(out.options);
    out.meta.format_version = version;
    readMetaFields(j, path, out.meta);
  } catch (const ModelLoadError&) {
    throw;
  } catch (const std::exception& e) {
    throw ModelLoadError("model file '" + path +
                         "' has malformed metadata: " + firstLine(e.what()));
  }
}

// Each of `items` (the network's parameters or buffers) from its record in the archive, which
// must exist; their names are added to `wanted`.
void loadRecords(torch::serialize::InputArchive& ar, const std::string& path,
                 const ModelOptions& options, torch::OrderedDict<std::string, torch::Tensor> items,
                 std::set<std::string>& wanted) {
  for (auto& item : items) {
    torch::Tensor record;
    wanted.insert(item.key());
    if (!findRecord(ar, item.key(), record))
      throw ModelLoadError("model file '" + path + "' has no record '" + item.key() +
                           "', which the architecture in its metadata needs (" + options.toJson() +
                           ")");
    loadRecord(path, item.key(), record, item.value());
  }
}

// Refuses a tensor record under `prefix` of archive a that is not in `wanted`: the metadata
// describes a smaller network than the tensors (e.g. residual_blocks lowered), which would
// silently drop layers.
void refuseUnknownRecords(torch::serialize::InputArchive& a, const std::string& prefix,
                          const std::string& path, const ModelOptions& options,
                          const std::set<std::string>& wanted) {
  for (const auto& k : a.keys()) {
    const std::string name = prefix.empty() ? k : prefix + "." + k;
    if (prefix.empty() && k == kMetaKey) continue;
    torch::serialize::InputArchive sub;
    if (a.try_read(k, sub)) {
      refuseUnknownRecords(sub, name, path, options, wanted);
    } else if (!wanted.count(name)) {
      c10::IValue v;
      if (a.try_read(k, v) && v.isTensor())
        throw ModelLoadError("model file '" + path + "' has a record '" + name +
                             "' that the architecture in its metadata does not have (" +
                             options.toJson() + ")");
    }
  }
}

}  // namespace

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
  readCheckpointMeta(ar, path, out);
  if (expected && *expected != out.options)
    throw ModelLoadError("model file '" + path + "' holds " + out.options.toJson() +
                         " but the caller asked for " + expected->toJson());
  // The bounds above keep the network this builds small (tens of MB at most); every record is
  // then checked against it before a value is used.
  try {
    out.net = GcNet(out.options);
  } catch (const std::exception& e) {
    throw ModelLoadError("model file '" + path + "': cannot build the network its metadata " +
                         "describes: " + firstLine(e.what()));
  }
  std::set<std::string> wanted;
  loadRecords(ar, path, out.options, out.net->named_parameters(/*recurse=*/true), wanted);
  loadRecords(ar, path, out.options, out.net->named_buffers(/*recurse=*/true), wanted);
  refuseUnknownRecords(ar, "", path, out.options, wanted);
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
      size_t used = 0;
      try {
        if (key == "preset") {
          j[key] = val;
          used = val.size();
        } else if (j[key].is_number_integer()) {
          j[key] = std::stoi(val, &used);
        } else {
          j[key] = std::stod(val, &used);
        }
      } catch (const std::exception&) {
        used = 0;
      }
      if (val.empty() || used != val.size())
        throw ConfigError("model spec '" + spec + "': override '" + kv + "' needs " +
                          (j[key].is_number_integer() ? "an integer" : "a number"));
    }
    out.options = ModelOptions::fromJson(j.dump());
  }
  checkCheckpointBounds(out.options);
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

LoadedNetwork loadNetwork(const std::string& spec, const std::optional<ModelOptions>& expected) {
  if (spec.rfind("random:", 0) != 0) return loadCheckpoint(spec, expected);
  LoadedNetwork loaded = randomNetwork(spec);
  if (expected && *expected != loaded.options)
    throw ModelLoadError("model '" + spec + "' does not match the requested options " +
                         expected->toJson());
  return loaded;
}

}  // namespace bayes_stereo::core
