#include "bayes_stereo/lab/distributed.hpp"

// LibTorch's CMake config defines USE_C10D_GLOO, which this header needs (Debian's libtorch
// ships ProcessGroupGloo and links libgloo; the Gloo headers come from libgloo-dev).
#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <iostream>
#include <sstream>
#include <thread>
#include <torch/csrc/distributed/c10d/ProcessGroupGloo.hpp>
#include <torch/csrc/distributed/c10d/TCPStore.hpp>

#include "bayes_stereo/lab/cli_args.hpp"
#include "bayes_stereo/runtime/cpu_runtime.hpp"

namespace bayes_stereo::core {

namespace {

using Ms = std::chrono::milliseconds;

// An integer from the environment, or `fallback` when unset; bad text is the user's to fix.
long long envInteger(const char* name, long long fallback) {
  const char* v = std::getenv(name);
  if (!v || !*v) return fallback;
  char* end = nullptr;
  const long long x = std::strtoll(v, &end, 10);
  if (*end != '\0') throw ConfigError(std::string(name) + "=" + v + ": expected an integer");
  return x;
}

std::string envString(const char* name, const std::string& fallback) {
  const char* v = std::getenv(name);
  return v && *v ? std::string(v) : fallback;
}

std::string seconds(double s) {
  std::ostringstream o;
  o << s << " s";
  return o.str();
}

bool isLoopback(const std::string& host) {
  return host == "127.0.0.1" || host == "localhost" || host == "::1";
}

}  // namespace

void DistributedOptions::validate() const {
  if (world_size < 1 || world_size > 1024)
    throw ConfigError("DistributedOptions.world_size = " + std::to_string(world_size) +
                      ": must be in [1, 1024]");
  if (rank < 0 || rank >= world_size)
    throw ConfigError("DistributedOptions.rank = " + std::to_string(rank) + ": must be in [0, " +
                      std::to_string(world_size) + ")");
  if (master_host.empty()) throw ConfigError("DistributedOptions.master_host is empty");
  if (master_port < 1 || master_port > 65535)
    throw ConfigError("DistributedOptions.master_port = " + std::to_string(master_port) +
                      ": must be in [1, 65535]");
  if (!(timeout_s >= 0.1 && timeout_s <= 86400.0))
    throw ConfigError("DistributedOptions.timeout_s = " + std::to_string(timeout_s) +
                      ": must be in [0.1, 86400] s");
}

std::set<std::string> distributedFlagNames() {
  return {"--world-size", "--rank", "--master", "--dist-timeout"};
}

DistributedOptions readDistributedFlags(const CliArgs& a) {
  DistributedOptions d;
  d.world_size = static_cast<int>(a.integer("--world-size", envInteger("WORLD_SIZE", 1), 1, 1024));
  d.rank = static_cast<int>(a.integer("--rank", envInteger("RANK", 0), 0, d.world_size - 1));
  d.master_host = envString("MASTER_ADDR", d.master_host);
  d.master_port = static_cast<int>(envInteger("MASTER_PORT", d.master_port));
  if (a.has("--master")) {
    const std::string m = a.str("--master");
    const auto colon = m.rfind(':');
    if (colon == std::string::npos || colon == 0 || colon + 1 == m.size())
      throw ConfigError("--master " + m + ": expected HOST:PORT (e.g. 10.0.0.1:29500)");
    d.master_host = m.substr(0, colon);
    char* end = nullptr;
    const long port = std::strtol(m.c_str() + colon + 1, &end, 10);
    if (*end != '\0' || port < 1 || port > 65535)
      throw ConfigError("--master " + m + ": the port must be an integer in [1, 65535]");
    d.master_port = static_cast<int>(port);
  }
  d.timeout_s = a.real("--dist-timeout", 60.0, 0.1, 86400.0);
  d.validate();
  return d;
}

struct DataParallel::Impl {
  c10::intrusive_ptr<c10d::TCPStore> store;
  c10::intrusive_ptr<c10d::ProcessGroupGloo> group;
};

std::string DataParallel::peerText() const {
  // With two ranks the failed peer is known; with more, Gloo's message names its address.
  return options_.world_size == 2 ? "rank " + std::to_string(1 - options_.rank) : "a peer rank";
}

DataParallel::DataParallel(const DistributedOptions& options)
    : options_(options), impl_(std::make_unique<Impl>()) {
  options_.validate();
  const Ms timeout(static_cast<long long>(options_.timeout_s * 1000.0));
  const std::string me = "rank " + std::to_string(options_.rank);
  const std::string where = options_.master_host + ":" + std::to_string(options_.master_port);
  const std::string within = " within " + seconds(options_.timeout_s);
  c10d::TCPStoreOptions so;
  so.port = static_cast<std::uint16_t>(options_.master_port);
  so.isServer = options_.rank == 0;
  so.numWorkers = static_cast<std::size_t>(options_.world_size);
  so.waitWorkers = false;  // joining is checked below, naming who is missing
  so.timeout = timeout;
  try {
    impl_->store = c10::make_intrusive<c10d::TCPStore>(options_.master_host, so);
  } catch (const std::exception& e) {
    throw DistributedError(me + ": no rendezvous at " + where + within +
                           (so.isServer ? "" : " (is rank 0 running?)") + ": " +
                           firstLine(e.what()));
  }
  std::vector<std::string> keys;
  for (int r = 0; r < options_.world_size; ++r) keys.push_back("joined/" + std::to_string(r));
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  try {
    impl_->store->set(keys[options_.rank], std::vector<std::uint8_t>{1});
    while (!impl_->store->check(keys)) {
      if (std::chrono::steady_clock::now() > deadline) {
        std::string missing;
        for (int r = 0; r < options_.world_size; ++r)
          if (!impl_->store->check({keys[r]}))
            missing += (missing.empty() ? "" : ", ") + std::to_string(r);
        throw DistributedError(me + ": rank(s) " + missing + " never joined the rendezvous at " +
                               where + within);
      }
      std::this_thread::sleep_for(Ms(20));
    }
    auto go = c10d::ProcessGroupGloo::Options::create(timeout);
    // Loopback runs bind 127.0.0.1; across machines GLOO_SOCKET_IFNAME names the interface,
    // else this host's name must resolve to the address the other ranks reach.
    const std::string ifname = envString("GLOO_SOCKET_IFNAME", "");
    go->devices.push_back(isLoopback(options_.master_host)
                              ? c10d::ProcessGroupGloo::createDeviceForHostname("127.0.0.1")
                              : (!ifname.empty()
                                     ? c10d::ProcessGroupGloo::createDeviceForInterface(ifname)
                                     : c10d::ProcessGroupGloo::createDefaultDevice()));
    go->threads = 1;
    impl_->group = c10::make_intrusive<c10d::ProcessGroupGloo>(impl_->store, options_.rank,
                                                               options_.world_size, go);
  } catch (const DistributedError&) {
    throw;
  } catch (const std::exception& e) {
    throw DistributedError(me + ": joining the group at " + where + " failed" + within + ": " +
                           firstLine(e.what()));
  }
}

DataParallel::~DataParallel() = default;

void DataParallel::allReduce(torch::Tensor& flat, bool max, const char* what) {
  std::vector<at::Tensor> t{flat};
  c10d::AllreduceOptions ao;
  ao.reduceOp = max ? c10d::ReduceOp::MAX : c10d::ReduceOp::SUM;
  try {
    impl_->group->allreduce(t, ao)->wait();
  } catch (const std::exception& e) {
    throw DistributedError("rank " + std::to_string(options_.rank) + ": " + what +
                           " failed: " + peerText() + " stopped or cannot be reached (timeout " +
                           seconds(options_.timeout_s) + "): " + firstLine(e.what()));
  }
}

void DataParallel::broadcast(const std::vector<torch::Tensor>& tensors) {
  torch::NoGradGuard no_grad;
  std::vector<torch::Tensor> floats;
  std::vector<torch::Tensor> buckets;
  for (const auto& t : tensors) {
    TORCH_CHECK(t.is_contiguous(), "DataParallel::broadcast: tensors must be contiguous");
    if (t.scalar_type() == torch::kFloat)
      floats.push_back(t);
    else
      buckets.push_back(t);  // counters (int64): few and small, each its own message
  }
  torch::Tensor flat;
  if (!floats.empty()) {
    std::vector<torch::Tensor> views;
    for (const auto& t : floats) views.push_back(t.reshape({-1}));
    flat = torch::cat(views);
    buckets.push_back(flat);
  }
  for (auto& b : buckets) {
    std::vector<at::Tensor> one{b};
    try {
      impl_->group->broadcast(one)->wait();
    } catch (const std::exception& e) {
      throw DistributedError("rank " + std::to_string(options_.rank) + ": broadcast from rank 0 " +
                             "failed: " + peerText() + " stopped or cannot be reached (timeout " +
                             seconds(options_.timeout_s) + "): " + firstLine(e.what()));
    }
  }
  long long offset = 0;
  for (auto& t : floats) {
    t.copy_(flat.narrow(0, offset, t.numel()).view_as(t));
    offset += t.numel();
  }
}

std::vector<double> DataParallel::averageGradients(const std::vector<torch::Tensor>& params,
                                                   const std::vector<double>& scalars) {
  torch::NoGradGuard no_grad;
  std::vector<torch::Tensor> parts;
  for (const auto& p : params)
    parts.push_back(p.grad().defined() ? p.grad().to(torch::kFloat).reshape({-1})
                                       : torch::zeros({p.numel()}, torch::kFloat));
  std::vector<float> s(scalars.begin(), scalars.end());
  parts.push_back(torch::from_blob(s.data(), {static_cast<long long>(s.size())}, torch::kFloat));
  torch::Tensor flat = torch::cat(parts);
  last_bucket_bytes_ = flat.numel() * static_cast<long long>(sizeof(float));
  allReduce(flat, false, "gradient all-reduce");
  flat.div_(static_cast<double>(options_.world_size));
  long long offset = 0;
  for (const auto& p : params) {
    auto mean = flat.narrow(0, offset, p.numel()).view_as(p);
    if (p.grad().defined())
      p.mutable_grad().copy_(mean);
    else
      p.mutable_grad() = mean.clone();
    offset += p.numel();
  }
  std::vector<double> out;
  auto tail = flat.narrow(0, offset, static_cast<long long>(s.size()));
  for (long long i = 0; i < tail.numel(); ++i) out.push_back(tail[i].item<double>());
  return out;
}

double DataParallel::maxOver(double value) {
  torch::Tensor t = torch::full({1}, value, torch::kDouble);
  allReduce(t, true, "all-reduce");
  return t.item<double>();
}

RunRank startRun(const DistributedOptions& options, const std::string& out_dir) {
  configureCpuRuntime();
  RunRank r;
  if (options.enabled()) {
    r.group = std::make_unique<DataParallel>(options);
    r.world = r.group->worldSize();
    r.rank = r.group->rank();
  }
  if (r.writer()) std::filesystem::create_directories(out_dir);
  return r;
}

void RunRank::reportTraffic(const std::string& tool, int scalars) const {
  if (!group || !writer()) return;
  std::cout << tool << ": data-parallel over " << world << " ranks, " << group->lastBucketBytes()
            << " bytes all-reduced per step (gradients and " << scalars << " scalars, float32)"
            << std::endl;
}

void alignRanks(DataParallel& dp, torch::nn::Module& net, long long step) {
  const double hi = dp.maxOver(static_cast<double>(step));
  const double lo = -dp.maxOver(-static_cast<double>(step));
  if (hi != lo)
    throw DistributedError("rank " + std::to_string(dp.rank()) + " starts at step " +
                           std::to_string(step) + ", the ranks range over steps " +
                           std::to_string(static_cast<long long>(lo)) + ".." +
                           std::to_string(static_cast<long long>(hi)) +
                           ": every rank must read rank 0's checkpoint (--out on a shared folder)");
  std::vector<torch::Tensor> state;
  for (auto& p : net.parameters()) state.push_back(p);
  for (auto& b : net.buffers()) state.push_back(b);
  dp.broadcast(state);
}

}  // namespace bayes_stereo::core
