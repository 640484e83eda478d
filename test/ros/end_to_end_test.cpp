// End-to-end rostest of bayes_stereo/disparity (test/ros/end_to_end.test): three instances on
// 64x32 synthetic pairs with tiny random networks:
//   /stereo  bayes_stereo_node, random:probabilistic:tiny, exact sync
//   /det     the nodelet in a manager, random:gcnet:tiny (deterministic)
//   /approx  bayes_stereo_node, approximate_sync, max_stamp_skew 5 ms, right stamps 2 ms late
#include <bayes_stereo/DisparityUncertainty.h>
#include <dynamic_reconfigure/Reconfigure.h>
#include <gtest/gtest.h>
#include <ros/topic.h>
#include <sensor_msgs/PointCloud2.h>
#include <stereo_msgs/DisparityImage.h>

#include <cmath>

#include "test_helpers.hpp"

using bayes_stereo::DisparityUncertainty;
using namespace bayes_stereo::test;

namespace {

constexpr double kTimeout = 20.0;  // s; generous: the CI machine is shared
constexpr int kW = 64, kH = 32;
constexpr const char* kNode = "stereo/bayes_stereo: disparity";

ros::NodeHandle* nh = nullptr;
FakeCamera* camera = nullptr;
Collector<rosgraph_msgs::Log>* rosout = nullptr;
Collector<diagnostic_msgs::DiagnosticArray>* diagnostics = nullptr;

cv::Mat mat32(const sensor_msgs::Image& m) {
  return cv::Mat(m.height, m.width, CV_32FC1, const_cast<uint8_t*>(m.data.data()), m.step);
}

template <typename M>
boost::shared_ptr<const M> waitFresh(const std::string& topic, const ros::Time& since) {
  // waitForMessage subscribes anew; the first message may predate `since` (already in flight).
  for (int tries = 0; tries < 50; ++tries) {
    auto m = ros::topic::waitForMessage<M>(topic, *nh, ros::Duration(kTimeout));
    if (!m || m->header.stamp >= since) return m;
  }
  return nullptr;
}

void expectHeader(const std_msgs::Header& h) {
  EXPECT_EQ(h.frame_id, FakeCamera::kFrameId);
  EXPECT_TRUE(camera->published(h.stamp)) << "stamp " << h.stamp << " is not a left image's";
}

void expectImage(const sensor_msgs::Image& m, const std::string& encoding) {
  expectHeader(m.header);
  EXPECT_EQ(m.encoding, encoding);
  EXPECT_EQ(m.width, static_cast<uint32_t>(kW));
  EXPECT_EQ(m.height, static_cast<uint32_t>(kH));
  EXPECT_GE(m.step * m.height, m.data.size());
  EXPECT_EQ(m.data.size(), static_cast<size_t>(m.step) * m.height);
}

boost::shared_ptr<const DisparityUncertainty> waitBundle(const std::string& ns,
                                                         const ros::Time& since) {
  return waitFresh<DisparityUncertainty>(ns + "/disparity_uncertainty", since);
}

// Diagnostics of the /stereo node published after `since`, satisfying `pred`.
boost::shared_ptr<const diagnostic_msgs::DiagnosticArray> waitDiag(
    const std::function<bool(const diagnostic_msgs::DiagnosticArray&)>& pred) {
  return diagnostics->waitFor(
      [&](const diagnostic_msgs::DiagnosticArray& a) {
        return !diagValue(a, kNode, "received").empty() && pred(a);
      },
      kTimeout);
}

bool setNumSamples(int t, int* in_effect) {
  dynamic_reconfigure::Reconfigure srv;
  dynamic_reconfigure::IntParameter p;
  p.name = "num_samples";
  p.value = t;
  srv.request.config.ints.push_back(p);
  if (!ros::service::waitForService("stereo/bayes_stereo/set_parameters", ros::Duration(kTimeout)))
    return false;
  if (!ros::service::call("stereo/bayes_stereo/set_parameters", srv)) return false;
  for (const auto& i : srv.response.config.ints)
    if (i.name == "num_samples") *in_effect = i.value;
  return true;
}

// Sets the stereo node's uncertainty_mode through dynamic_reconfigure; `in_effect` gets the
// mode the server reports back.
bool setUncertaintyMode(const std::string& mode, std::string* in_effect) {
  dynamic_reconfigure::Reconfigure srv;
  dynamic_reconfigure::StrParameter p;
  p.name = "uncertainty_mode";
  p.value = mode;
  srv.request.config.strs.push_back(p);
  if (!ros::service::waitForService("stereo/bayes_stereo/set_parameters", ros::Duration(kTimeout)))
    return false;
  if (!ros::service::call("stereo/bayes_stereo/set_parameters", srv)) return false;
  for (const auto& s : srv.response.config.strs)
    if (s.name == "uncertainty_mode") *in_effect = s.value;
  return true;
}

}  // namespace

// Runs first (gtest keeps declaration order): nothing subscribes to an output yet.
TEST(EndToEnd, LazySubscription) {
  ASSERT_TRUE(waitDiag([](const auto& a) { return diagValue(a, kNode, "subscribed") == "False"; }))
      << "the node is not up";
  EXPECT_EQ(camera->inputSubscribers(), 0u) << "inputs subscribed with no output subscriber";
  {
    const boost::function<void(const stereo_msgs::DisparityImageConstPtr&)> ignore =
        [](const stereo_msgs::DisparityImageConstPtr&) {};
    ros::Subscriber s = nh->subscribe<stereo_msgs::DisparityImage>("stereo/disparity", 1, ignore);
    EXPECT_TRUE(camera->waitForSubscribers(true, kTimeout)) << "an output subscriber appeared but "
                                                               "the inputs were not subscribed";
  }
  EXPECT_TRUE(camera->waitForSubscribers(false, kTimeout))
      << "the last output subscriber left but the inputs stay subscribed";
  // The depth outputs are lazy in the same way.
  for (const char* topic :
       {"stereo/depth/image_rect", "stereo/depth/variance", "stereo/viz/overview"}) {
    {
      const boost::function<void(const sensor_msgs::ImageConstPtr&)> ignore =
          [](const sensor_msgs::ImageConstPtr&) {};
      ros::Subscriber s = nh->subscribe<sensor_msgs::Image>(topic, 1, ignore);
      EXPECT_TRUE(camera->waitForSubscribers(true, kTimeout)) << topic;
    }
    EXPECT_TRUE(camera->waitForSubscribers(false, kTimeout)) << topic;
  }
}

TEST(EndToEnd, EveryOutputArrives) {
  Collector<DisparityUncertainty> keep(*nh, "stereo/disparity_uncertainty");  // keeps it running
  ASSERT_TRUE(camera->waitForSubscribers(true, kTimeout));
  const ros::Time since = camera->set(Scenario());

  auto d = waitFresh<stereo_msgs::DisparityImage>("stereo/disparity", since);
  ASSERT_TRUE(d) << "no disparity";
  expectHeader(d->header);
  expectImage(d->image, "32FC1");
  EXPECT_EQ(d->image.header.stamp, d->header.stamp);
  EXPECT_EQ(d->image.header.frame_id, d->header.frame_id);
  EXPECT_FLOAT_EQ(d->f, camera->camera().fx);
  EXPECT_FLOAT_EQ(d->T, camera->camera().baseline);
  EXPECT_FLOAT_EQ(d->min_disparity, 0.0f);
  EXPECT_FLOAT_EQ(d->max_disparity, 16.0f);  // tiny preset: D = 16 px, no scaling at 64x32
  EXPECT_GT(d->delta_d, 0.0f);
  EXPECT_EQ(d->valid_window.x_offset, 16u);
  EXPECT_EQ(d->valid_window.y_offset, 0u);
  EXPECT_EQ(d->valid_window.width, static_cast<uint32_t>(kW - 16));
  EXPECT_EQ(d->valid_window.height, static_cast<uint32_t>(kH));
  EXPECT_LE(d->valid_window.x_offset + d->valid_window.width, d->image.width);
  EXPECT_LE(d->valid_window.y_offset + d->valid_window.height, d->image.height);

  for (const char* topic :
       {"stereo/aleatoric_variance", "stereo/epistemic_variance", "stereo/variance"}) {
    auto v = waitFresh<sensor_msgs::Image>(topic, since);
    ASSERT_TRUE(v) << "no " << topic;
    expectImage(*v, "32FC1");
    double lo, hi;
    cv::minMaxLoc(mat32(*v), &lo, &hi);
    EXPECT_GE(lo, 0.0) << topic;
    EXPECT_TRUE(std::isfinite(hi)) << topic;
  }
  for (const char* topic :
       {"stereo/depth/image_rect", "stereo/depth/variance", "stereo/depth/image_rect_confident"}) {
    auto v = waitFresh<sensor_msgs::Image>(topic, since);
    ASSERT_TRUE(v) << "no " << topic;
    expectImage(*v, "32FC1");
  }
  for (const char* topic : {"stereo/viz/disparity", "stereo/viz/aleatoric_std",
                            "stereo/viz/epistemic_std", "stereo/viz/overview"}) {
    auto v = waitFresh<sensor_msgs::Image>(topic, since);
    ASSERT_TRUE(v) << "no " << topic;
    if (std::string(topic) != "stereo/viz/overview") {
      expectImage(*v, "bgr8");
    } else {
      EXPECT_EQ(v->encoding, "bgr8");
      EXPECT_EQ(v->width, 2u * kW) << "2x2 grid of input-sized tiles";
      EXPECT_EQ(v->height, 2u * kH);
    }
  }
  auto c = waitFresh<stereo_msgs::DisparityImage>("stereo/disparity_confident", since);
  ASSERT_TRUE(c) << "no disparity_confident";
  expectImage(c->image, "32FC1");
  EXPECT_FLOAT_EQ(c->f, d->f);

  auto p = waitFresh<sensor_msgs::PointCloud2>("stereo/points2", since);
  ASSERT_TRUE(p) << "no points2";
  expectHeader(p->header);
  EXPECT_EQ(p->width, static_cast<uint32_t>(kW));
  EXPECT_EQ(p->height, static_cast<uint32_t>(kH));
  std::vector<std::string> names;
  for (const auto& f : p->fields) names.push_back(f.name);
  EXPECT_EQ(names, (std::vector<std::string>{"x", "y", "z", "rgb", "sigma_d", "sigma_z"}));
  EXPECT_EQ(p->data.size(), static_cast<size_t>(p->row_step) * p->height);
  // Column 0 lies outside the valid window: NaN.
  float x0;
  std::memcpy(&x0, p->data.data(), sizeof(float));
  EXPECT_TRUE(std::isnan(x0));

  auto b = waitBundle("stereo", since);
  ASSERT_TRUE(b) << "no disparity_uncertainty";
  expectHeader(b->header);
  expectImage(b->disparity.image, "32FC1");
  expectImage(b->aleatoric_variance, "32FC1");
  expectImage(b->epistemic_variance, "32FC1");
  EXPECT_EQ(b->num_samples, 4u);
  EXPECT_EQ(b->num_samples_requested, 4u);
  EXPECT_EQ(b->model_name, "random:probabilistic:tiny");
  EXPECT_TRUE(b->random_weights);
  EXPECT_EQ(b->uncertainty_mode, "mc") << "end_to_end.test runs the node in MC mode";
  EXPECT_GT(b->inference_ms, 0.0);
  double lo, hi;
  cv::minMaxLoc(mat32(b->aleatoric_variance), &lo, &hi);
  EXPECT_GE(lo, 0.0);
  EXPECT_GT(hi, 0.0) << "the probabilistic model predicts an aleatoric variance";
  cv::minMaxLoc(mat32(b->epistemic_variance), &lo, &hi);
  EXPECT_GE(lo, 0.0);
  EXPECT_GT(hi, 0.0) << "T = 4 samples of a Bayesian network must disagree somewhere";
}

TEST(EndToEnd, ConfidentDisparityDropsUncertainPixels) {
  Collector<DisparityUncertainty> bundles(*nh, "stereo/disparity_uncertainty");
  Collector<stereo_msgs::DisparityImage> confident(*nh, "stereo/disparity_confident");
  const ros::Time since = camera->set(Scenario());
  // The same frame on both topics.
  boost::shared_ptr<const stereo_msgs::DisparityImage> c;
  auto b = bundles.waitFor(
      [&](const DisparityUncertainty& m) {
        if (m.header.stamp < since) return false;
        c = confident.waitFor([&](const auto& x) { return x.header.stamp == m.header.stamp; }, 0.0);
        return static_cast<bool>(c);
      },
      kTimeout);
  if (!b) {  // the confident image may come after the bundle's check: wait on it instead
    c = confident.waitFor([&](const auto& x) { return x.header.stamp >= since; }, kTimeout);
    ASSERT_TRUE(c);
    b = bundles.waitFor([&](const auto& m) { return m.header.stamp == c->header.stamp; }, kTimeout);
  }
  ASSERT_TRUE(b && c);
  const cv::Mat d = mat32(b->disparity.image), cd = mat32(c->image);
  const cv::Mat va = mat32(b->aleatoric_variance), ve = mat32(b->epistemic_variance);
  const double max_sigma = 2.0;  // default.yaml
  int invalid = 0;
  for (int y = 0; y < kH; ++y)
    for (int x = 0; x < kW; ++x) {
      const double sigma = std::sqrt(va.at<float>(y, x) + ve.at<float>(y, x));
      if (sigma > max_sigma * 1.0001) {
        EXPECT_LT(cd.at<float>(y, x), c->min_disparity) << x << "," << y;
        ++invalid;
      } else if (sigma < max_sigma * 0.9999) {
        EXPECT_EQ(cd.at<float>(y, x), d.at<float>(y, x)) << x << "," << y;
      }
    }
  RecordProperty("invalid_pixels", invalid);
}

TEST(EndToEnd, DeterministicModelHasZeroEpistemic) {
  FakeCamera det(*nh, "det");
  auto b = waitBundle("det", ros::Time(0));
  ASSERT_TRUE(b) << "no output from the nodelet in /det";
  EXPECT_EQ(b->num_samples, 1u) << "a deterministic network runs one prediction";
  EXPECT_EQ(b->uncertainty_mode, "mc");
  const cv::Mat e = mat32(b->epistemic_variance);
  EXPECT_EQ(cv::countNonZero(e), 0) << "epistemic variance must be exactly 0";
  double lo, hi;
  cv::minMaxLoc(mat32(b->aleatoric_variance), &lo, &hi);
  EXPECT_GE(lo, 0.0);
}

TEST(EndToEnd, ApproximateSync) {
  FakeCamera approx(*nh, "approx");
  Scenario s;
  s.right_stamp_offset = 0.002;
  const ros::Time since = approx.set(s);
  auto b = waitFresh<DisparityUncertainty>("approx/disparity_uncertainty", since);
  ASSERT_TRUE(b) << "approximate sync produced nothing from 2 ms apart stamps";
  EXPECT_TRUE(approx.published(b->header.stamp)) << "output stamp must be the left image's";

  // A set further apart than max_stamp_skew is logged and counted, not processed.
  Collector<DisparityUncertainty> keep(*nh, "approx/disparity_uncertainty");  // lazy node: listen
  ASSERT_TRUE(approx.waitForSubscribers(true, kTimeout));
  const char* node = "approx/bayes_stereo: disparity";
  const std::string key = "dropped: unsynchronised";
  // Each node publishes its own DiagnosticArray: wait on /approx's directly (not waitDiag).
  auto approxDiag = [&](const std::function<bool(long long)>& pred) {
    return diagnostics->waitFor(
        [&](const diagnostic_msgs::DiagnosticArray& a) {
          const long long n = diagInt(a, node, key);
          return n >= 0 && pred(n);
        },
        kTimeout);
  };
  auto before = approxDiag([](long long) { return true; });
  ASSERT_TRUE(before);
  const long long n0 = diagInt(*before, node, key);
  rosout->clear();
  s.right_stamp_offset = 0.012;
  approx.set(s);
  EXPECT_TRUE(rosout->waitFor(
      [](const rosgraph_msgs::Log& l) {
        return l.level >= rosgraph_msgs::Log::ERROR &&
               l.msg.find("s apart (max_stamp_skew 0.005 s)") != std::string::npos;
      },
      kTimeout))
      << "no error naming the stamp skew was logged";
  diagnostics->clear();
  EXPECT_TRUE(approxDiag([&](long long n) { return n > n0; }))
      << "counter '" << key << "' did not increase";
}

TEST(EndToEnd, EverySupportedEncodingIsProcessed) {
  Collector<DisparityUncertainty> keep(*nh, "stereo/disparity_uncertainty");
  for (const char* e : {"mono8", "mono16", "bgr8", "rgb8", "bgra8", "rgba8"}) {
    Scenario s;
    s.encoding = e;
    const ros::Time since = camera->set(s);
    auto b = keep.waitFor([&](const auto& m) { return m.header.stamp >= since; }, kTimeout);
    EXPECT_TRUE(b) << "no output for " << e;
  }
  camera->set(Scenario());
}

struct BadCase {
  const char* name;
  Scenario scenario;
  const char* reason;  // diagnostics key "dropped: <reason>"
  const char* log;     // substring of the logged error
};

TEST(EndToEnd, BadInputIsDroppedLoggedAndCounted) {
  Collector<DisparityUncertainty> keep(*nh, "stereo/disparity_uncertainty");
  std::vector<BadCase> cases;
  auto add = [&](const char* name, const char* reason, const char* log,
                 const std::function<void(Scenario&)>& f) {
    Scenario s;
    f(s);
    cases.push_back({name, s, reason, log});
  };
  add("32FC1", "unsupported_encoding", "'32FC1'", [](Scenario& s) { s.encoding = "32FC1"; });
  add("bayer", "unsupported_encoding", "'bayer_rggb8'",
      [](Scenario& s) { s.encoding = "bayer_rggb8"; });
  add("size mismatch", "size_mismatch", "right image is 32x16", [](Scenario& s) {
    s.right_width = 32;
    s.right_height = 16;
  });
  add("camera_info size", "bad_camera_info", "camera_info describes a 128x64 image",
      [](Scenario& s) {
        s.info_width = 128;
        s.info_height = 64;
      });
  add("not rectified", "bad_camera_info", "not rectified", [](Scenario& s) { s.zero_p = true; });
  add("NaN", "bad_camera_info", "NaN", [](Scenario& s) { s.nan_k = true; });
  add("empty", "empty_image", "left image is empty", [](Scenario& s) { s.empty = true; });
  // Exact sync never pairs them; the drop says how far apart the streams are.
  add("stamps 1 s apart", "unsynchronised", "the newest right/image_rect is +1.",
      [](Scenario& s) { s.right_stamp_offset = 1.0; });

  for (const BadCase& c : cases) {
    SCOPED_TRACE(c.name);
    const std::string key = std::string("dropped: ") + c.reason;
    auto before = waitDiag([](const auto&) { return true; });
    ASSERT_TRUE(before);
    const long long n0 = diagInt(*before, kNode, key);
    ASSERT_GE(n0, 0) << "no diagnostics key '" << key << "'";
    rosout->clear();
    camera->set(c.scenario);
    auto log = rosout->waitFor(
        [&](const rosgraph_msgs::Log& l) {
          return l.level >= rosgraph_msgs::Log::ERROR && l.msg.find(c.log) != std::string::npos;
        },
        kTimeout);
    EXPECT_TRUE(log) << "no error naming '" << c.log << "' was logged";
    diagnostics->clear();
    EXPECT_TRUE(waitDiag([&](const auto& a) { return diagInt(a, kNode, key) > n0; }))
        << "counter '" << key << "' did not increase";
    // Still alive: the next good frame is processed.
    const ros::Time good = camera->set(Scenario());
    EXPECT_TRUE(keep.waitFor([&](const auto& m) { return m.header.stamp >= good; }, kTimeout))
        << "no output after the bad input";
  }
  // The books balance: received = processed + dropped + pending.
  auto a = waitDiag([](const auto&) { return true; });
  ASSERT_TRUE(a);
  long long dropped = 0;
  for (const auto& s : a->status)
    if (s.name.find(kNode) != std::string::npos)
      for (const auto& kv : s.values)
        if (kv.key.rfind("dropped: ", 0) == 0) dropped += std::stoll(kv.value);
  EXPECT_EQ(diagInt(*a, kNode, "dropped"), dropped);
  EXPECT_EQ(diagInt(*a, kNode, "received"),
            diagInt(*a, kNode, "processed") + dropped + diagInt(*a, kNode, "pending"));
}

TEST(EndToEnd, ReconfiguredNumSamplesShowsInTheNextBundle) {
  Collector<DisparityUncertainty> keep(*nh, "stereo/disparity_uncertainty");
  ASSERT_TRUE(camera->waitForSubscribers(true, kTimeout));
  int in_effect = -1;
  ASSERT_TRUE(setNumSamples(3, &in_effect));
  EXPECT_EQ(in_effect, 3);
  const ros::Time since = camera->set(Scenario());
  auto b = keep.waitFor([&](const auto& m) { return m.header.stamp >= since; }, kTimeout);
  ASSERT_TRUE(b);
  EXPECT_EQ(b->num_samples, 3u);
  EXPECT_EQ(b->num_samples_requested, 3u);

  // An invalid value is rejected (not clamped) and the previous one stays in effect.
  rosout->clear();
  ASSERT_TRUE(setNumSamples(0, &in_effect));
  EXPECT_EQ(in_effect, 3);
  EXPECT_TRUE(rosout->waitFor(
      [](const auto& l) { return l.msg.find("num_samples = 0") != std::string::npos; }, kTimeout));
  ASSERT_TRUE(setNumSamples(4, &in_effect));
  EXPECT_EQ(in_effect, 4);
}

TEST(EndToEnd, BundleNamesTheUncertaintyModeOfItsFrame) {
  Collector<DisparityUncertainty> keep(*nh, "stereo/disparity_uncertainty");
  ASSERT_TRUE(camera->waitForSubscribers(true, kTimeout));
  std::string in_effect;
  ASSERT_TRUE(setUncertaintyMode("propagation", &in_effect));
  ASSERT_EQ(in_effect, "propagation");
  ros::Time since = camera->set(Scenario());
  auto b = keep.waitFor([&](const auto& m) { return m.header.stamp >= since; }, kTimeout);
  ASSERT_TRUE(b);
  EXPECT_EQ(b->uncertainty_mode, "propagation");
  EXPECT_EQ(b->num_samples, 1u) << "propagation draws no samples";

  ASSERT_TRUE(setUncertaintyMode("mc", &in_effect));
  ASSERT_EQ(in_effect, "mc");
  since = camera->set(Scenario());
  b = keep.waitFor([&](const auto& m) { return m.header.stamp >= since; }, kTimeout);
  ASSERT_TRUE(b);
  EXPECT_EQ(b->uncertainty_mode, "mc");
  EXPECT_GT(b->num_samples, 1u);
}

int main(int argc, char** argv) {
  testing::InitGoogleTest(&argc, argv);
  ros::init(argc, argv, "end_to_end_test");
  ros::NodeHandle n;
  nh = &n;
  ros::AsyncSpinner spinner(4);
  spinner.start();
  Collector<rosgraph_msgs::Log> logs(n, "/rosout", 500);
  Collector<diagnostic_msgs::DiagnosticArray> diags(n, "/diagnostics", 50);
  rosout = &logs;
  diagnostics = &diags;
  FakeCamera cam(n, "stereo");
  camera = &cam;
  const int rc = RUN_ALL_TESTS();
  spinner.stop();
  return rc;
}
