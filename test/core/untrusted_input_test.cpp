// Nothing a file or a flag contains may crash, read out of bounds or allocate tens of
// GB. The checkpoint loader trusts nothing; the estimator cancels a failed frame.
#include <gtest/gtest.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <filesystem>
#include <fstream>
#include <limits>
#include <nlohmann/json.hpp>
#include <thread>

#include "bayes_stereo/lab/cli_args.hpp"
#include "bayes_stereo/lab/pfm_io.hpp"
#include "bayes_stereo/runtime/checkpoint.hpp"
#include "bayes_stereo/runtime/error.hpp"
#include "bayes_stereo/runtime/estimator.hpp"
#include "bayes_stereo/runtime/memory_budget.hpp"
#include "bayes_stereo/runtime/stereo_model.hpp"

namespace bayes_stereo::core {
namespace {

namespace fs = std::filesystem;

class UntrustedInput : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() /
           ("bayes_untrusted_input_" + std::to_string(getpid()) + "_" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }
  std::string path(const std::string& name) const { return (dir_ / name).string(); }

  // Writes `net` with metadata `options_json` (which may disagree with the network) and lets
  // `edit` change the tensors first. Same layout as saveCheckpoint().
  std::string write(const std::string& name, GcNet& net, const nlohmann::json& options_json) {
    nlohmann::json j;
    j["format_version"] = 1;
    j["name"] = name;
    j["random_weights"] = false;
    j["training"] = "untrusted input test";
    j["steps"] = 1;
    j["options"] = options_json;
    torch::serialize::OutputArchive ar;
    net->save(ar);
    ar.write("bayes_stereo_meta", c10::IValue(j.dump()));
    ar.save_to(path(name));
    return path(name);
  }
  static nlohmann::json json(const ModelOptions& o) { return nlohmann::json::parse(o.toJson()); }

  fs::path dir_;
};

// The message of the ModelLoadError that loading `p` throws ("" when none is thrown).
std::string loadError(const std::string& p) {
  try {
    loadCheckpoint(p);
  } catch (const ModelLoadError& e) {
    return e.what();
  }
  return "";
}

bool contains(const std::string& s, const std::string& needle) {
  return s.find(needle) != std::string::npos;
}

TEST_F(UntrustedInput, ShippedModelsLoadBitIdenticallyToLibTorchsOwnLoader) {
  int checked = 0;
  for (const auto& entry : fs::recursive_directory_iterator(BAYES_STEREO_SOURCE_DIR "/models")) {
    if (entry.path().extension() != ".pt" || entry.path().filename() == "optimizer.pt") continue;
    const std::string p = entry.path().string();
    auto mine = loadCheckpoint(p);
    // The reference: LibTorch's Module::load into a network of the same options.
    GcNet ref(mine.options);
    torch::serialize::InputArchive ar;
    ar.load_from(p);
    ref->load(ar);
    auto a = mine.net->named_parameters(), b = ref->named_parameters();
    ASSERT_EQ(a.size(), b.size()) << p;
    for (const auto& item : a) {
      ASSERT_TRUE(b.contains(item.key())) << item.key();
      EXPECT_TRUE(torch::equal(item.value(), b[item.key()])) << p << " " << item.key();
    }
    auto ab = mine.net->named_buffers(), bb = ref->named_buffers();
    ASSERT_EQ(ab.size(), bb.size()) << p;
    for (const auto& item : ab)
      EXPECT_TRUE(torch::equal(item.value(), bb[item.key()])) << p << " " << item.key();
    ++checked;
  }
  EXPECT_GE(checked, 4);  // models/fast_probabilistic.pt and the three checkpoint.pt
}

TEST_F(UntrustedInput, MetadataBeyondTheBoundsIsRefusedBeforeTheNetworkIsBuilt) {
  torch::manual_seed(1);
  GcNet net(ModelOptions::tiny(Variant::kGcNet));
  auto o = json(ModelOptions::tiny(Variant::kGcNet));
  o["max_disparity"] = 100000;
  auto e = loadError(write("d.pt", net, o));
  EXPECT_TRUE(contains(e, "max_disparity = 100000")) << e;
  EXPECT_TRUE(contains(e, "d.pt")) << e;
  // An inflated architecture: once built in full (90 s, 6 GB) before the mismatch showed.
  o = json(ModelOptions::tiny(Variant::kGcNet));
  o["features"] = 512;
  o["volume_features"] = 512;
  e = loadError(write("f.pt", net, o));
  EXPECT_TRUE(contains(e, "features = 512")) << e;
  o = json(ModelOptions::tiny(Variant::kGcNet));
  o["residual_blocks"] = 1000;
  e = loadError(write("r.pt", net, o));
  EXPECT_TRUE(contains(e, "residual_blocks = 1000")) << e;
  EXPECT_NO_THROW(checkCheckpointBounds(ModelOptions::paper(Variant::kProbabilistic)));
  auto big = ModelOptions::paper(Variant::kProbabilistic);
  big.max_disparity = 1024 + 32;
  EXPECT_THROW(checkCheckpointBounds(big), ConfigError);
}

TEST_F(UntrustedInput, MetadataThatDisagreesWithTheTensorsIsRefusedNamingTheRecord) {
  torch::manual_seed(1);
  const auto tiny = ModelOptions::tiny(Variant::kProbabilistic);  // 1 residual block
  GcNet net(tiny);
  // Fewer blocks in the metadata: LibTorch's loader would silently drop the residual tower.
  auto o = json(tiny);
  o["residual_blocks"] = 0;
  auto e = loadError(write("r0.pt", net, o));
  EXPECT_TRUE(contains(e, "features.res0")) << e;
  EXPECT_TRUE(contains(e, "does not have")) << e;
  // More blocks: a record the architecture needs is missing.
  o["residual_blocks"] = 2;
  e = loadError(write("r2.pt", net, o));
  EXPECT_TRUE(contains(e, "has no record 'features.res2")) << e;
  // Other widths: LibTorch's loader would replace each parameter's shape with the file's.
  o = json(tiny);
  o["features"] = 8;
  e = loadError(write("f8.pt", net, o));
  EXPECT_TRUE(contains(e, "has shape")) << e;
  // Another variant of the same size: the Bayesian records are not in a deterministic net.
  o = json(tiny);
  o["variant"] = "gcnet_aleatoric";
  e = loadError(write("v.pt", net, o));
  EXPECT_FALSE(e.empty());
  // The untouched network loads.
  EXPECT_EQ(loadError(write("ok.pt", net, json(tiny))), "");
}

TEST_F(UntrustedInput, NonFiniteWeightsAndNegativeVariancesAreRefused) {
  const auto tiny = ModelOptions::tiny(Variant::kProbabilistic);
  for (const std::string name : {"features.out.weight_mu", "head.weight", "volume0_a.weight_rho"}) {
    torch::manual_seed(1);
    GcNet net(tiny);
    {
      torch::NoGradGuard ng;
      auto params = net->named_parameters();
      ASSERT_TRUE(params.contains(name)) << name;
      params[name].view(-1)[3] = name == "head.weight" ? std::numeric_limits<float>::infinity()
                                                       : std::numeric_limits<float>::quiet_NaN();
    }
    const auto e = loadError(write("nan.pt", net, json(tiny)));
    EXPECT_TRUE(contains(e, "record '" + name + "'")) << e;
    EXPECT_TRUE(contains(e, "non-finite")) << e;
  }
  torch::manual_seed(1);
  GcNet net(tiny);
  for (auto& b : net->named_buffers())
    if (contains(b.key(), "running_var")) {
      torch::NoGradGuard ng;
      b.value().fill_(-1.0f);
      break;
    }
  const auto e = loadError(write("var.pt", net, json(tiny)));
  EXPECT_TRUE(contains(e, "negative variance")) << e;
}

// A record whose data is shorter than its shape (as a hand-edited or truncated-inside file has):
// the shape says 4x4x3x3 floats, the storage holds `bytes`.
TEST_F(UntrustedInput, ZeroLengthAndShortRecordsAreRefusedNotReadOutOfBounds) {
  const auto tiny = ModelOptions::tiny(Variant::kProbabilistic);
  for (int64_t floats : {0, 4}) {
    torch::manual_seed(1);
    GcNet net(tiny);
    const std::string name = "features.out.weight_rho";
    auto params = net->named_parameters();
    ASSERT_TRUE(params.contains(name));
    const auto shape = params[name].sizes().vec();
    auto small = torch::zeros({floats});
    small.unsafeGetTensorImpl()->set_sizes_contiguous(shape);  // storage stays `floats` long
    ASSERT_EQ(small.storage().nbytes(), static_cast<size_t>(floats * 4));
    {
      torch::NoGradGuard ng;
      params[name].set_data(small);
    }
    const auto e = loadError(write("short.pt", net, json(tiny)));
    EXPECT_TRUE(contains(e, "record '" + name + "'")) << e;
    EXPECT_TRUE(contains(e, floats == 0 ? "zero-length" : "truncated")) << e;
  }
}

// A model that loads but cannot run: its forward throws, or gives NaN maps.
class BrokenSource : public SampleSource {
 public:
  explicit BrokenSource(bool throws) : throws_(throws) {}
  void prepare(const cv::Mat& l, const cv::Mat&) override { size_ = l.size(); }
  void predict(const SampleDraw&, cv::Mat& d, cv::Mat& v) const override {
    if (throws_) throw c10::Error({__func__, __FILE__, __LINE__}, "bad forward\nframe #0: x");
    d = cv::Mat(size_, CV_32FC1, cv::Scalar(NAN));
    v = cv::Mat(size_, CV_32FC1, cv::Scalar(1.0));
  }
  bool stochastic() const override { return false; }

 private:
  bool throws_;
  cv::Size size_;
};

TEST_F(UntrustedInput, WarmUpRefusesAModelThatCannotRun) {
  auto good = StereoModel::load("random:probabilistic:tiny:3");
  EXPECT_NO_THROW(warmUpModel(*good));
  const auto o = ModelOptions::fast(Variant::kGcNet);
  for (bool throws : {true, false}) {
    BrokenSource bad(throws);
    try {
      warmUp(bad, o, "broken");
      FAIL() << "expected ModelError";
    } catch (const ModelError& e) {
      const std::string w = e.what();
      EXPECT_TRUE(contains(w, "'broken'")) << w;
      EXPECT_TRUE(contains(w, throws ? "bad forward" : "non-finite")) << w;
      EXPECT_FALSE(contains(w, "frame #0")) << w;
    }
  }
}

TEST_F(UntrustedInput, RandomSpecOverridesAreParsedStrictly) {
  auto expectConfig = [](const std::string& spec, const std::string& needle) {
    try {
      randomNetwork(spec);
      ADD_FAILURE() << spec;
    } catch (const ConfigError& e) {
      EXPECT_TRUE(contains(e.what(), needle)) << e.what();
    }
  };
  expectConfig("random:gcnet:tiny:0:features=abc", "features=abc");
  expectConfig("random:gcnet:tiny:0:features=4x", "features=4x");
  expectConfig("random:gcnet:tiny:0:features=", "needs an integer");
  expectConfig("random:gcnet:tiny:0:max_disparity=100000", "max_disparity");
  EXPECT_EQ(randomNetwork("random:gcnet:tiny:0:features=6").options.features, 6);
}

// Sample source whose samples can fail or return a map of the wrong size; every output is the
// prepared pair's grey value plus the sample index, so a stale sample is recognisable.
class FaultySource : public SampleSource {
 public:
  void prepare(const cv::Mat& l, const cv::Mat&) override {
    size_ = l.size();
    value_ = l.at<uchar>(0, 0);
  }
  void predict(const SampleDraw& draw, cv::Mat& d, cv::Mat& v) const override {
    int k = 0;
    while (sampleSeed(0, k) != draw.seed) ++k;
    ++calls;
    if (k == fail_at)
      throw c10::Error({__func__, __FILE__, __LINE__},
                       "injected failure\nframe #0: backtrace line");
    if (k > fail_at) std::this_thread::sleep_for(std::chrono::milliseconds(slow_ms));
    const cv::Size s = k == bad_size_at ? cv::Size(size_.width + 1, size_.height) : size_;
    d = cv::Mat(s, CV_32FC1, cv::Scalar(value_ + k));
    v = cv::Mat(s, CV_32FC1, cv::Scalar(1.0));
  }
  bool stochastic() const override { return true; }
  int fail_at = 1 << 30, bad_size_at = 1 << 30, slow_ms = 0;
  mutable std::atomic<int> calls{0};

 private:
  cv::Size size_;
  int value_ = 0;
};

cv::Mat grey(int value) { return cv::Mat(4, 6, CV_8UC1, cv::Scalar(value)); }

TEST(FrameCancellation, AFailedSampleCancelsTheFrameAndIsReportedAsAModelError) {
  auto src = std::make_shared<FaultySource>();
  SamplerOptions so;
  so.num_samples = 200;
  so.num_workers = 2;
  StereoEstimator est(src, so);
  src->fail_at = 2;
  src->slow_ms = 5;
  try {
    est.estimate(grey(10), grey(10));
    FAIL() << "expected ModelError";
  } catch (const ModelError& e) {
    const std::string w = e.what();
    EXPECT_TRUE(contains(w, "sample 2")) << w;
    EXPECT_TRUE(contains(w, "injected failure")) << w;
    EXPECT_FALSE(contains(w, "backtrace")) << w;  // one line, no LibTorch backtrace
    EXPECT_FALSE(contains(w, "\n")) << w;
  }
  // Cancelled: far fewer than the 200 samples ran (2 before the failure, at most one in flight
  // per worker after it).
  EXPECT_LE(src->calls.load(), 2 + 1 + 2);
  // The next frame starts clean: every sample is this frame's (value 50 + k), none stale.
  src->fail_at = 1 << 30;
  src->slow_ms = 0;
  est.setNumSamples(3);
  const auto r = est.estimate(grey(50), grey(50));
  EXPECT_EQ(r.samples, 3);
  EXPECT_NEAR(r.disparity.at<float>(0, 0), 51.0, 1e-5);  // mean of 50, 51, 52
  EXPECT_NEAR(r.epistemic_variance.at<float>(0, 0), 2.0 / 3.0, 1e-5);
}

TEST(FrameCancellation, AFailedReduceCancelsTheFrameAndIsReportedAsAModelError) {
  auto src = std::make_shared<FaultySource>();
  SamplerOptions so;
  so.num_samples = 200;
  so.num_workers = 2;
  StereoEstimator est(src, so);
  src->bad_size_at = 1;  // sample 1 returns a map of another size: the reduce step throws
  src->slow_ms = 5;
  src->fail_at = -1;  // (unused: no sample throws; slow_ms applies to every k > -1)
  try {
    est.estimate(grey(10), grey(10));
    FAIL() << "expected ModelError";
  } catch (const ModelError& e) {
    EXPECT_TRUE(contains(e.what(), "sample 1 cannot be reduced")) << e.what();
  }
  EXPECT_LE(src->calls.load(), 2 + 2 + 2);
  src->bad_size_at = 1 << 30;
  src->slow_ms = 0;
  est.setNumSamples(2);
  const auto r = est.estimate(grey(70), grey(70));
  EXPECT_NEAR(r.disparity.at<float>(0, 0), 70.5, 1e-5);
  // A bad input is still an InputError, not a model failure.
  EXPECT_THROW(est.estimate(grey(1), cv::Mat(5, 6, CV_8UC1)), InputError);
}

TEST(CliFlagBounds, FlagsAreBoundedBeforeUse) {
  std::vector<std::string> words = {"tool", "--workers", "0", "--samples", "4294967297", "--scale",
                                    "1e-9", "--sizes",   "",  "--nan",     "nan"};
  std::vector<char*> argv;
  for (auto& w : words) argv.push_back(w.data());
  CliArgs a(static_cast<int>(argv.size()), argv.data(),
            {"--workers", "--samples", "--scale", "--sizes", "--nan"}, {});
  EXPECT_THROW(a.integer("--workers", 2, 1, 64), ConfigError);
  EXPECT_THROW(a.integer("--samples", 8, 1, 10000), ConfigError);
  EXPECT_THROW(a.real("--scale", 1.0, 0.05, 1.0), ConfigError);
  EXPECT_THROW(a.real("--nan", 1.0, 0.0, 1.0), ConfigError);
  EXPECT_THROW(a.integers("--sizes", {1}, 1, 10), ConfigError);
  EXPECT_EQ(a.integer("--absent", 7, 1, 64), 7);
  try {
    a.integer("--workers", 2, 1, 64);
  } catch (const ConfigError& e) {
    EXPECT_TRUE(contains(e.what(), "--workers 0: must be an integer in [1, 64]")) << e.what();
  }
  EXPECT_THROW(ensureWritableDir("--out", "/dev/null/sub"), InputError);
}

TEST(MemoryBudget, HugeImagesAreRefusedWithTheSizeThatFits) {
  const auto fast = ModelOptions::fast(Variant::kProbabilistic);
  // ~0.78 GB per megapixel per forward for the fast preset (the measurement).
  EXPECT_NEAR(forwardBytes(fast, 1024, 1024) / 1e9 / (1024 * 1024 / 1e6), 0.78, 0.03);
  try {
    checkInputSize(fast, {10000, 10000}, 1.0, 2, 8e9, "left image 'big.png'");
    FAIL();
  } catch (const InputError& e) {
    const std::string w = e.what();
    EXPECT_TRUE(contains(w, "big.png")) << w;
    EXPECT_TRUE(contains(w, "fits")) << w;
    EXPECT_TRUE(contains(w, "--scale 0.2")) << w;  // sqrt(8 / 156) ~ 0.226, minus the margin
  }
  EXPECT_NO_THROW(checkInputSize(fast, {640, 480}, 1.0, 2, 8e9, "x"));
  EXPECT_THROW(checkInputSize(fast, {640, 480}, 1e-9, 2, 8e9, "x"), InputError);
}

TEST_F(UntrustedInput, PfmHeadersWithCrLfAndHugeDimensionsAreHandled) {
  const float px[4] = {1.0f, 2.0f, 3.0f, 4.0f};
  {
    std::ofstream out(path("crlf.pfm"), std::ios::binary);
    out << "Pf\r\n2 2\r\n-1\r\n";
    out.write(reinterpret_cast<const char*>(px), sizeof(px));
  }
  const cv::Mat m = readPfm(path("crlf.pfm"));
  EXPECT_EQ(m.at<float>(1, 0), 1.0f);  // bottom row first in the file
  EXPECT_EQ(m.at<float>(0, 1), 4.0f);
  {
    std::ofstream out(path("huge.pfm"), std::ios::binary);
    out << "PF\n65536 65536\n-1\n";
    out.write(reinterpret_cast<const char*>(px), sizeof(px));
  }
  try {
    readPfm(path("huge.pfm"));
    FAIL();
  } catch (const InputError& e) {
    EXPECT_TRUE(contains(e.what(), "truncated")) << e.what();
    EXPECT_TRUE(contains(e.what(), "65536x65536x3")) << e.what();
  }
}

}  // namespace
}  // namespace bayes_stereo::core
