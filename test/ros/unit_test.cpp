// Plain gtests of the ROS layer's non-wiring parts (no master needed; run through
// test/ros/unit.test so scripts/test.sh picks them up): NodeOptions, the converter's encoding
// matrix and camera_info checks, the message builders' formulas.
#include <gtest/gtest.h>
#include <sensor_msgs/image_encodings.h>
#include <xmlrpcpp/XmlRpcValue.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <map>
#include <opencv2/imgproc.hpp>
#include <set>
#include <sstream>

#include "bayes_stereo/node_options.hpp"
#include "bayes_stereo/runtime/frame_counters.hpp"
#include "bayes_stereo/stereo_converter.hpp"

using namespace bayes_stereo;

namespace {

sensor_msgs::Image image(const std::string& encoding, int w, int h, int bytes_per_pixel,
                         uint8_t fill = 0) {
  sensor_msgs::Image m;
  m.encoding = encoding;
  m.width = w;
  m.height = h;
  m.step = w * bytes_per_pixel;
  m.data.assign(static_cast<size_t>(m.step) * h, fill);
  return m;
}

core::DropReason reasonOf(const sensor_msgs::Image& m, std::string* what = nullptr) {
  try {
    StereoConverter::toCoreImage(m, "left");
  } catch (const InputRejected& e) {
    if (what) *what = e.what();
    return e.reason();
  }
  return core::DropReason::kCount;
}

sensor_msgs::CameraInfo info(int w, int h, double fx, double cx, double cy, double tx) {
  sensor_msgs::CameraInfo i;
  i.width = w;
  i.height = h;
  i.K = {fx, 0, cx, 0, fx, cy, 0, 0, 1};
  i.R = {1, 0, 0, 0, 1, 0, 0, 0, 1};
  i.P = {fx, 0, cx, tx, 0, fx, cy, 0, 0, 0, 1, 0};
  i.D.assign(5, 0.0);
  return i;
}

std::string rejection(const std::function<void()>& f, core::DropReason* reason = nullptr) {
  try {
    f();
  } catch (const InputRejected& e) {
    if (reason) *reason = e.reason();
    return e.what();
  }
  return "";
}

std::string configError(NodeOptions o) {
  try {
    o.validate();
  } catch (const core::ConfigError& e) {
    return e.what();
  }
  return "";
}

}  // namespace

TEST(NodeOptions, DefaultsValidate) { EXPECT_NO_THROW(NodeOptions().validate()); }

TEST(NodeOptions, DefaultsEqualConfigDefaultYaml) {
  std::ifstream in(std::string(BAYES_STEREO_SOURCE_DIR) + "/config/default.yaml");
  ASSERT_TRUE(in);
  std::map<std::string, std::string> yaml;
  std::string line;
  while (std::getline(in, line)) {
    line = line.substr(0, line.find('#'));
    const auto colon = line.find(':');
    if (colon == std::string::npos) continue;
    std::istringstream v(line.substr(colon + 1));
    std::string value;
    v >> value;
    yaml[line.substr(0, colon)] = value;
  }
  const NodeOptions o;
  auto num = [&](const std::string& k) { return std::stod(yaml.at(k)); };
  EXPECT_EQ(yaml.at("model"), o.model);
  EXPECT_EQ(num("num_samples"), o.runtime.num_samples);
  EXPECT_EQ(yaml.at("uncertainty_mode"), o.runtime.uncertainty_mode);
  EXPECT_EQ(num("num_workers"), o.num_workers);
  EXPECT_EQ(num("threads_per_worker"), o.threads_per_worker);
  EXPECT_EQ(num("frames_in_flight"), o.frames_in_flight);
  EXPECT_EQ(num("seed"), o.seed);
  EXPECT_EQ(yaml.at("hints"), o.hints);
  EXPECT_EQ(yaml.at("mc_sampling"), o.mc_sampling);
  EXPECT_EQ(yaml.at("bf16_3d") == "true", o.bf16_3d);
  EXPECT_EQ(yaml.at("approximate_sync") == "true", o.approximate_sync);
  EXPECT_EQ(yaml.at("image_topic"), o.image_topic);
  EXPECT_EQ(num("queue_size"), o.queue_size);
  EXPECT_EQ(num("publish_queue_size"), o.publish_queue_size);
  EXPECT_EQ(num("max_pending"), o.max_pending);
  EXPECT_EQ(num("input_scale"), o.input_scale);
  EXPECT_EQ(num("max_input_pixels"), o.max_input_pixels);
  EXPECT_EQ(yaml.at("upsampling"), o.upsampling);
  EXPECT_EQ(num("softargmin_window"), o.softargmin_window);
  EXPECT_EQ(yaml.at("sgbm_fusion") == "true", o.sgbm_fusion);
  EXPECT_EQ(num("fusion_measurement_variance"), o.fusion_measurement_variance);
  EXPECT_EQ(num("max_sigma"), o.runtime.max_sigma);
  EXPECT_EQ(yaml.at("viz_auto_range") == "true", o.runtime.viz_auto_range);
  EXPECT_EQ(num("viz_disparity_min"), o.runtime.viz_disparity_min);
  EXPECT_EQ(num("viz_disparity_max"), o.runtime.viz_disparity_max);
  EXPECT_EQ(num("viz_aleatoric_std_max"), o.runtime.viz_aleatoric_std_max);
  EXPECT_EQ(num("viz_epistemic_std_max"), o.runtime.viz_epistemic_std_max);
  EXPECT_EQ(num("diagnostic_period"), o.diagnostic_period);
  EXPECT_EQ(num("error_throttle"), o.error_throttle);
  EXPECT_EQ(num("max_stamp_skew"), o.max_stamp_skew);
  EXPECT_EQ(yaml.at("online_adaptation") == "true", o.online_adaptation);
  EXPECT_EQ(num("adaptation_period"), o.adaptation_period);
  EXPECT_EQ(yaml.at("adapted_model_path"), "\"\"");  // the empty string
  EXPECT_EQ(o.adapted_model_path, "");
  EXPECT_EQ(yaml.size(), 33u) << "a key of default.yaml is not checked here";
}

// A private namespace as bayes_stereo.launch writes it: some node parameters, plus the keys the
// launch file sets for image_transport and for the nodelet's process-wide settings.
XmlRpc::XmlRpcValue launchParams() {
  XmlRpc::XmlRpcValue p;
  p["model"] = std::string("random:probabilistic:tiny");
  p["num_samples"] = 4;
  p["max_sigma"] = 2.5;
  p["image_transport"] = std::string("raw");  // written by bayes_stereo.launch for image_transport
  p["process_wide_cpu_settings"] = true;      // written by bayes_stereo.launch, read by the nodelet
  return p;
}

TEST(NodeOptions, ProcessWideCpuSettingsIsAKnownParameter) {
  std::vector<std::string> unknown{"stale"};
  const NodeOptions o = nodeOptionsFromParams(launchParams(), "/stereo/bayes_stereo", &unknown);
  EXPECT_TRUE(unknown.empty()) << "first unknown: " << unknown.front();
  EXPECT_TRUE(o.process_wide_cpu_settings);
  EXPECT_EQ(o.runtime.num_samples, 4);
  EXPECT_EQ(o.runtime.max_sigma, 2.5);
  EXPECT_FALSE(NodeOptions().process_wide_cpu_settings) << "opt-in only";
}

TEST(NodeOptions, MisspelledParameterIsReportedUnknown) {
  XmlRpc::XmlRpcValue p = launchParams();
  p["num_sample"] = 3;                   // a typo of num_samples
  p["process_wide_cpu_setting"] = true;  // and of the launch-only key
  p["bayes_stereo_viz"]["x"] = 1;        // a nested namespace is somebody else's
  std::vector<std::string> unknown;
  const NodeOptions o = nodeOptionsFromParams(p, "/stereo/bayes_stereo", &unknown);
  std::sort(unknown.begin(), unknown.end());
  EXPECT_EQ(unknown, (std::vector<std::string>{"num_sample", "process_wide_cpu_setting"}));
  EXPECT_EQ(o.runtime.num_samples, 4) << "a typo must not change the value read";
}

TEST(NodeOptions, WrongTypeFromParamsNamesTheParameter) {
  XmlRpc::XmlRpcValue p = launchParams();
  p["process_wide_cpu_settings"] = std::string("yes");
  try {
    nodeOptionsFromParams(p, "/stereo/bayes_stereo");
    FAIL() << "a string for a bool was accepted";
  } catch (const core::ConfigError& e) {
    EXPECT_NE(std::string(e.what()).find("/stereo/bayes_stereo/process_wide_cpu_settings has type "
                                         "string, expected bool"),
              std::string::npos)
        << e.what();
  }
}

TEST(NodeOptions, EmptyNamespaceGivesTheDefaults) {
  std::vector<std::string> unknown{"stale"};
  const NodeOptions o = nodeOptionsFromParams(XmlRpc::XmlRpcValue(), "/x", &unknown);
  EXPECT_TRUE(unknown.empty());
  EXPECT_EQ(o.model, NodeOptions().model);
}

TEST(NodeOptions, EveryBadValueNamesTheParameter) {
  auto bad = [](const std::function<void(NodeOptions&)>& f) {
    NodeOptions o;
    f(o);
    return configError(o);
  };
  EXPECT_NE(bad([](auto& o) { o.runtime.num_samples = 0; }).find("~num_samples = 0"),
            std::string::npos);
  EXPECT_NE(bad([](auto& o) {
              o.runtime.uncertainty_mode = "sampling";
            }).find("~uncertainty_mode = sampling"),
            std::string::npos);
  EXPECT_NE(bad([](auto& o) { o.num_workers = 65; }).find("~num_workers = 65"), std::string::npos);
  EXPECT_NE(bad([](auto& o) { o.threads_per_worker = 0; }).find("~threads_per_worker"),
            std::string::npos);
  EXPECT_NE(bad([](auto& o) { o.frames_in_flight = 0; }).find("~frames_in_flight = 0"),
            std::string::npos);
  EXPECT_NE(bad([](auto& o) { o.frames_in_flight = 9; }).find("~frames_in_flight = 9"),
            std::string::npos);
  EXPECT_NE(bad([](auto& o) { o.seed = -1; }).find("~seed = -1"), std::string::npos);
  EXPECT_NE(bad([](auto& o) { o.mc_sampling = "sobol"; }).find("~mc_sampling = 'sobol'"),
            std::string::npos);
  NodeOptions anti;
  anti.mc_sampling = "antithetic";
  EXPECT_TRUE(anti.samplerOptions().antithetic);
  EXPECT_FALSE(NodeOptions().samplerOptions().antithetic);
  EXPECT_NE(bad([](auto& o) { o.queue_size = 0; }).find("~queue_size"), std::string::npos);
  for (const char* topic : {"", "/stereo/left/image_rect", "image_rect/", "a//b", "2image", "a b"})
    EXPECT_NE(bad([&](auto& o) { o.image_topic = topic; }).find("~image_topic"), std::string::npos)
        << "'" << topic << "'";
  EXPECT_NE(bad([](auto& o) { o.publish_queue_size = 0; }).find("~publish_queue_size = 0"),
            std::string::npos);
  EXPECT_NE(bad([](auto& o) { o.max_pending = 0; }).find("~max_pending = 0"), std::string::npos);
  EXPECT_NE(bad([](auto& o) { o.input_scale = 0.0; }).find("~input_scale = 0"), std::string::npos);
  EXPECT_NE(bad([](auto& o) { o.max_input_pixels = 10; }).find("~max_input_pixels = 10"),
            std::string::npos);
  EXPECT_NE(bad([](auto& o) { o.upsampling = "cubic"; }).find("~upsampling = 'cubic'"),
            std::string::npos);
  EXPECT_NE(bad([](auto& o) {
              o.fusion_measurement_variance = 0.0;
            }).find("~fusion_measurement_variance = 0"),
            std::string::npos);
  EXPECT_NE(bad([](auto& o) { o.softargmin_window = -2; }).find("~softargmin_window = -2"),
            std::string::npos);
  EXPECT_NE(bad([](auto& o) { o.runtime.max_sigma = NAN; }).find("~max_sigma"), std::string::npos);
  EXPECT_NE(
      bad([](auto& o) { o.runtime.viz_aleatoric_std_max = 0; }).find("~viz_aleatoric_std_max"),
      std::string::npos);
  EXPECT_NE(bad([](auto& o) { o.model = ""; }).find("~model"), std::string::npos);
  EXPECT_NE(bad([](auto& o) { o.diagnostic_period = 0; }).find("~diagnostic_period"),
            std::string::npos);
}

TEST(NodeOptions, ImageTopicPrefersColourUnderAuto) {
  NodeOptions o;
  EXPECT_EQ(o.image_topic, "auto");
  EXPECT_EQ(o.imageTopicFor(true), "image_rect_color");
  EXPECT_EQ(o.imageTopicFor(false), "image_rect");
  o.image_topic = "image_rect";
  EXPECT_NO_THROW(o.validate());
  EXPECT_EQ(o.imageTopicFor(true), "image_rect") << "an explicit topic is kept";
  o.image_topic = "rect/mono_8";
  EXPECT_NO_THROW(o.validate());
  EXPECT_EQ(o.imageTopicFor(false), "rect/mono_8");
}

TEST(NodeOptions, ScaleKeepsThePixelBudget) {
  NodeOptions o;
  o.max_input_pixels = 320 * 240;
  EXPECT_DOUBLE_EQ(o.scaleFor(320, 240), 1.0);
  EXPECT_DOUBLE_EQ(o.scaleFor(640, 480), 0.5);
  o.input_scale = 0.25;
  EXPECT_DOUBLE_EQ(o.scaleFor(640, 480), 0.25);
  o.input_scale = 1.0;
  o.max_input_pixels = 0;
  EXPECT_DOUBLE_EQ(o.scaleFor(4000, 3000), 1.0);
}

// Online by default: the default budget puts every input from 320x240 to 1280x720 at
// <= 130,000 network pixels, i.e. <= ~177 ms per frame at T = 8 on 2 workers (>= 5 Hz) by the
// reference machine's constant.
TEST(NodeOptions, DefaultBudgetKeepsTheNodeOnline) {
  const NodeOptions o;
  EXPECT_EQ(o.max_input_pixels, 130000);
  EXPECT_EQ(o.networkSize(320, 240), cv::Size(320, 240));
  EXPECT_EQ(o.networkSize(640, 480), cv::Size(416, 312));
  EXPECT_EQ(o.networkSize(752, 480), cv::Size(451, 288));
  EXPECT_EQ(o.networkSize(1280, 720), cv::Size(481, 270));
  for (const cv::Size in :
       {cv::Size(320, 240), cv::Size(640, 480), cv::Size(752, 480), cv::Size(1280, 720)}) {
    const cv::Size net = o.networkSize(in.width, in.height);
    EXPECT_LE(net.area(), 130000 + 500) << in;
    const double ms = NodeOptions::expectedFrameMs(net, 8, 2);
    EXPECT_LT(ms, 1000.0 / 5.0) << in;
  }
  // ceil(T / W) rounds of one forward: 8 samples on 2 workers = 4 rounds of 0.0768 Mpx.
  EXPECT_NEAR(NodeOptions::expectedFrameMs({320, 240}, 8, 2),
              4 * NodeOptions::kMsPerMegapixelForward * 0.0768, 1e-9);
  EXPECT_NEAR(NodeOptions::expectedFrameMs({320, 240}, 7, 2),
              NodeOptions::expectedFrameMs({320, 240}, 8, 2), 1e-9);
}

TEST(Converter, EncodingMatrix) {
  namespace enc = sensor_msgs::image_encodings;
  // mono8
  auto m8 = image(enc::MONO8, 4, 2, 1, 77);
  cv::Mat out = StereoConverter::toCoreImage(m8, "left");
  EXPECT_EQ(out.type(), CV_8UC1);
  EXPECT_EQ(out.at<uint8_t>(1, 3), 77);
  EXPECT_NE(out.data, m8.data.data()) << "must copy";
  // mono16, little and big endian: the image's range maps to [0, 255] (full range, not >> 8).
  for (bool big : {false, true}) {
    auto m16 = image(enc::MONO16, 4, 2, 2);
    m16.is_bigendian = big;
    const uint16_t values[8] = {100, 4095, 2000, 0x1234 & 0x0fff, 100, 101, 102, 3000};
    for (size_t i = 0; i < 8; ++i) {
      m16.data[2 * i] = big ? values[i] >> 8 : values[i] & 0xff;
      m16.data[2 * i + 1] = big ? values[i] & 0xff : values[i] >> 8;
    }
    out = StereoConverter::toCoreImage(m16, "left");
    EXPECT_EQ(out.type(), CV_8UC1);
    EXPECT_EQ(out.at<uint8_t>(0, 0), 0) << "big endian " << big;
    EXPECT_EQ(out.at<uint8_t>(0, 1), 255) << "big endian " << big;
    EXPECT_EQ(out.at<uint8_t>(0, 2), std::lround((2000 - 100) * 255.0 / 3995)) << big;
  }
  // bgr8 / rgb8 -> BGR; bgra8 / rgba8 -> BGRA
  auto px = [](const std::string& e, int c) {
    auto m = image(e, 2, 2, c);
    for (size_t i = 0; i < m.data.size(); i += c) {
      m.data[i] = 10;
      m.data[i + 1] = 20;
      m.data[i + 2] = 30;
      if (c == 4) m.data[i + 3] = 40;
    }
    return StereoConverter::toCoreImage(m, "left");
  };
  out = px(enc::BGR8, 3);
  EXPECT_EQ(out.type(), CV_8UC3);
  EXPECT_EQ(out.at<cv::Vec3b>(1, 1), cv::Vec3b(10, 20, 30));
  out = px(enc::RGB8, 3);
  EXPECT_EQ(out.at<cv::Vec3b>(1, 1), cv::Vec3b(30, 20, 10));
  out = px(enc::BGRA8, 4);
  EXPECT_EQ(out.type(), CV_8UC4);
  EXPECT_EQ(out.at<cv::Vec4b>(1, 1), cv::Vec4b(10, 20, 30, 40));
  out = px(enc::RGBA8, 4);
  EXPECT_EQ(out.at<cv::Vec4b>(1, 1), cv::Vec4b(30, 20, 10, 40));
  // Padded rows (step > width * channels) are honoured.
  auto padded = image(enc::MONO8, 3, 2, 1);
  padded.step = 5;
  padded.data.assign(10, 0);
  padded.data[5 + 2] = 99;
  EXPECT_EQ(StereoConverter::toCoreImage(padded, "left").at<uint8_t>(1, 2), 99);
}

TEST(Converter, RejectsWithReasonAndName) {
  namespace enc = sensor_msgs::image_encodings;
  std::string what;
  for (const char* e : {"32FC1", "bayer_rggb8", "yuv422", "16UC3", "mono32"}) {
    EXPECT_EQ(reasonOf(image(e, 4, 2, 4), &what), core::DropReason::kEncoding) << e;
    EXPECT_NE(what.find(e), std::string::npos) << what;
  }
  EXPECT_EQ(reasonOf(image(enc::MONO8, 0, 0, 1), &what), core::DropReason::kEmptyImage);
  EXPECT_NE(what.find("left image is empty"), std::string::npos);
  auto short_data = image(enc::BGR8, 4, 2, 3);
  short_data.data.resize(5);
  EXPECT_EQ(reasonOf(short_data, &what), core::DropReason::kMalformedImage);
  auto short_step = image(enc::BGR8, 4, 2, 3);
  short_step.step = 4;
  EXPECT_EQ(reasonOf(short_step), core::DropReason::kMalformedImage);
}

TEST(Converter, CameraInfoChecks) {
  auto img = image("mono8", 64, 32, 1);
  core::DropReason r = core::DropReason::kCount;
  EXPECT_EQ(rejection([&] {
              StereoConverter::checkCameraInfo(info(64, 32, 50, 32, 16, 0), img, "left");
            }),
            "");
  std::string what = rejection(
      [&] { StereoConverter::checkCameraInfo(info(128, 64, 50, 32, 16, 0), img, "left"); }, &r);
  EXPECT_EQ(r, core::DropReason::kCameraInfo);
  EXPECT_NE(what.find("left camera_info describes a 128x64 image"), std::string::npos) << what;
  EXPECT_NE(what.find("but the image is 64x32"), std::string::npos) << what;
  auto zero = info(64, 32, 50, 32, 16, 0);
  zero.P.fill(0.0);
  what = rejection([&] { StereoConverter::checkCameraInfo(zero, img, "right"); });
  EXPECT_NE(what.find("right camera_info is not rectified"), std::string::npos) << what;
  auto nan = info(64, 32, 50, 32, 16, 0);
  nan.K[4] = NAN;
  what = rejection([&] { StereoConverter::checkCameraInfo(nan, img, "left"); });
  EXPECT_NE(what.find("NaN"), std::string::npos) << what;
  // Geometry: T = -Tx / fx; no baseline or different fx is rejected.
  const auto g =
      StereoConverter::geometry(info(64, 32, 50, 32, 16, 0), info(64, 32, 50, 30, 16, -5));
  EXPECT_DOUBLE_EQ(g.baseline, 0.1);
  EXPECT_DOUBLE_EQ(g.cxOffset(), 2.0);
  EXPECT_NE(rejection([&] {
              StereoConverter::geometry(info(64, 32, 50, 32, 16, 0), info(64, 32, 50, 32, 16, 0));
            }).find("no baseline"),
            std::string::npos);
  EXPECT_NE(rejection([&] {
              StereoConverter::geometry(info(64, 32, 50, 32, 16, 0), info(64, 32, 60, 32, 16, -6));
            }).find("different fx"),
            std::string::npos);
}

// A 12-bit camera delivering mono16: >> 8 would leave 16 grey levels; the full-range
// conversion keeps every one of 256 distinct levels of a 0..4095 ramp.
TEST(Converter, Mono16KeepsTheFullRangeOfA12BitCamera) {
  auto m16 = image(sensor_msgs::image_encodings::MONO16, 256, 1, 2);
  for (int x = 0; x < 256; ++x) {
    const uint16_t v = static_cast<uint16_t>(x * 4095 / 255);
    std::memcpy(&m16.data[2 * x], &v, 2);  // host order (is_bigendian false on x86)
  }
  const cv::Mat out = StereoConverter::toCoreImage(m16, "left");
  std::set<int> levels;
  for (int x = 0; x < 256; ++x) levels.insert(out.at<uint8_t>(0, x));
  EXPECT_EQ(levels.size(), 256u);
  EXPECT_EQ(out.at<uint8_t>(0, 0), 0);
  EXPECT_EQ(out.at<uint8_t>(0, 255), 255);
  // 16UC1 (the same bytes, the generic name) converts exactly like mono16.
  auto u16 = m16;
  u16.encoding = sensor_msgs::image_encodings::TYPE_16UC1;
  EXPECT_TRUE(StereoConverter::isSupportedEncoding(u16.encoding));
  const cv::Mat out_u16 = StereoConverter::toCoreImage(u16, "left");
  EXPECT_EQ(cv::countNonZero(out_u16 != out), 0);
}

// Binned / ROI camera_info (REP-104) is supported: the expected image is roi / binning and the
// geometry is image_geometry's (fx / binning, cx - x_offset). Inconsistent ones name the fields.
TEST(Converter, BinningAndRoiCameraInfo) {
  auto full_l = info(752, 480, 460, 370, 250, 0);
  auto full_r = info(752, 480, 460, 360, 250, -460 * 0.11);
  auto binned_l = full_l, binned_r = full_r;
  binned_l.binning_x = binned_l.binning_y = binned_r.binning_x = binned_r.binning_y = 2;
  EXPECT_EQ(StereoConverter::expectedImageSize(binned_l), cv::Size(376, 240));
  EXPECT_EQ(rejection([&] {
              StereoConverter::checkCameraInfo(binned_l, image("mono8", 376, 240, 1), "left");
            }),
            "");
  std::string what = rejection(
      [&] { StereoConverter::checkCameraInfo(binned_l, image("mono8", 752, 480, 1), "left"); });
  EXPECT_NE(what.find("describes a 376x240 image"), std::string::npos) << what;
  EXPECT_NE(what.find("binning_x 2"), std::string::npos) << what;
  EXPECT_NE(what.find("binning_y 2"), std::string::npos) << what;
  auto g = StereoConverter::geometry(binned_l, binned_r);
  EXPECT_DOUBLE_EQ(g.fx, 230.0);
  EXPECT_DOUBLE_EQ(g.cx, 185.0);
  EXPECT_NEAR(g.baseline, 0.11, 1e-12) << "binning does not change T";
  // ROI: 400x300 at (100, 50), binned by 2 -> a 200x150 image, cx = (370 - 100) / 2.
  auto roi_l = binned_l, roi_r = binned_r;
  for (auto* i : {&roi_l, &roi_r}) {
    i->roi.x_offset = 100;
    i->roi.y_offset = 50;
    i->roi.width = 400;
    i->roi.height = 300;
  }
  EXPECT_EQ(StereoConverter::expectedImageSize(roi_l), cv::Size(200, 150));
  EXPECT_EQ(rejection([&] {
              StereoConverter::checkCameraInfo(roi_l, image("mono8", 200, 150, 1), "left");
            }),
            "");
  g = StereoConverter::geometry(roi_l, roi_r);
  EXPECT_DOUBLE_EQ(g.cx, 135.0);
  EXPECT_DOUBLE_EQ(g.cy, 100.0);
  EXPECT_DOUBLE_EQ(g.cxOffset(), 5.0);
  what = rejection(
      [&] { StereoConverter::checkCameraInfo(roi_l, image("mono8", 400, 300, 1), "right"); });
  EXPECT_NE(what.find("right camera_info describes a 200x150 image"), std::string::npos) << what;
  EXPECT_NE(what.find("x_offset 100 y_offset 50 400x300"), std::string::npos) << what;
  // An ROI outside the sensor, and left/right ROIs whose rows do not correspond.
  auto outside = roi_l;
  outside.roi.x_offset = 500;
  what = rejection(
      [&] { StereoConverter::checkCameraInfo(outside, image("mono8", 200, 150, 1), "left"); });
  EXPECT_NE(what.find("does not lie inside width x height 752x480"), std::string::npos) << what;
  auto shifted_r = roi_r;
  shifted_r.roi.y_offset = 60;
  what = rejection([&] { StereoConverter::geometry(roi_l, shifted_r); });
  EXPECT_NE(what.find("different cy"), std::string::npos) << what;
}

// Swapped cameras once gave negative Z; a baseline <= 0 is now rejected, naming which
// camera_info is the left and which the right.
TEST(Converter, NonPositiveBaselineIsRejectedNamingTheCameras) {
  auto l = info(64, 32, 50, 32, 16, 0), r = info(64, 32, 50, 32, 16, +5);
  l.header.frame_id = "cam_a";
  r.header.frame_id = "cam_b";
  core::DropReason reason = core::DropReason::kCount;
  const std::string what = rejection([&] { StereoConverter::geometry(l, r); }, &reason);
  EXPECT_EQ(reason, core::DropReason::kCameraInfo);
  EXPECT_NE(what.find("-0.1"), std::string::npos) << what;
  EXPECT_NE(what.find("right camera_info (frame_id 'cam_b'"), std::string::npos) << what;
  EXPECT_NE(what.find("left camera_info (frame_id 'cam_a'"), std::string::npos) << what;
  EXPECT_NE(what.find("swapped"), std::string::npos) << what;
}

// REP-118 depth and its variance by hand: fx = 100 px, T = 0.1 m (fT = 10 px m).
// d = 10 px -> Z = 1 m; var_d = 4 px^2 -> sigma_z = Z^2 / (fT) sigma_d = 0.2 m -> 0.04 m^2.
// d = 4 px -> Z = 2.5 m; var_d = 1 px^2 -> sigma_z = 6.25 / 10 * 1 = 0.625 m -> 0.390625 m^2.
TEST(Converter, DepthAndDepthVarianceByHand) {
  StereoGeometry g;
  g.fx = g.fy = 100;
  g.cx = g.cx_right = 4;
  g.baseline = 0.1;
  const cv::Size size(24, 5);
  const auto range = StereoConverter::disparityRange(size, g, 8, 1.0);
  cv::Mat disp(size, CV_32FC1, cv::Scalar(10.0f)), var(size, CV_32FC1, cv::Scalar(4.0f));
  disp.at<float>(1, 15) = 4.0f;
  var.at<float>(1, 15) = 1.0f;
  disp.at<float>(3, 20) = NAN;
  disp.at<float>(4, 20) = -1.0f;
  var.at<float>(2, 12) = 9.0f;  // sigma 3 px
  const auto d = StereoConverter::toDisparity(disp, std_msgs::Header(), g, range);
  cv::Mat z, zv;
  StereoConverter::toDepth(*d, var, range, 0.0, z, zv);
  ASSERT_EQ(z.type(), CV_32FC1);
  ASSERT_EQ(z.size(), size);
  EXPECT_NEAR(z.at<float>(0, 10), 1.0, 1e-6);
  EXPECT_NEAR(zv.at<float>(0, 10), 0.04, 1e-7);
  EXPECT_NEAR(z.at<float>(1, 15), 2.5, 1e-6);
  EXPECT_NEAR(zv.at<float>(1, 15), 0.390625, 1e-6);
  EXPECT_NEAR(zv.at<float>(2, 12), 0.09, 1e-7);  // (Z^2/fT)^2 * 9 = 0.01 * 9
  // Z d = f T on every valid pixel (the DisparityImage's own d, f and T).
  const cv::Mat dm(size, CV_32FC1, d->image.data.data());
  int valid = 0;
  for (int y = 0; y < size.height; ++y)
    for (int x = 0; x < size.width; ++x)
      if (std::isfinite(z.at<float>(y, x))) {
        ++valid;
        EXPECT_NEAR(z.at<float>(y, x) * dm.at<float>(y, x), d->f * d->T, 1e-5);
        EXPECT_GE(zv.at<float>(y, x), 0.0f);
      }
  EXPECT_EQ(valid, (24 - 8) * 5 - 2);
  EXPECT_TRUE(std::isnan(z.at<float>(0, 2))) << "outside the valid window: NaN (REP-118)";
  EXPECT_TRUE(std::isnan(zv.at<float>(0, 2)));
  EXPECT_TRUE(std::isnan(z.at<float>(3, 20))) << "invalid disparity";
  EXPECT_TRUE(std::isnan(z.at<float>(4, 20))) << "negative disparity";
  // depth_confident: the same sigma rule as disparity_confident.
  StereoConverter::toDepth(*d, var, range, 2.5, z, zv);
  EXPECT_TRUE(std::isnan(z.at<float>(2, 12)));
  EXPECT_NEAR(z.at<float>(2, 11), 1.0, 1e-6);
}

TEST(Converter, DisparityRangeAndValidWindow) {
  StereoGeometry g;
  g.fx = 50;
  g.baseline = 0.1;
  auto r = StereoConverter::disparityRange({64, 32}, g, 16, 1.0);
  EXPECT_EQ(r.valid_window, cv::Rect(16, 0, 48, 32));
  EXPECT_FLOAT_EQ(r.min_disparity, 0.0f);
  EXPECT_FLOAT_EQ(r.max_disparity, 16.0f);
  EXPECT_LT(r.invalidValue(), r.min_disparity);
  r = StereoConverter::disparityRange({64, 32}, g, 16, 0.5);  // network at half size: D = 32 px
  EXPECT_FLOAT_EQ(r.max_disparity, 32.0f);
  EXPECT_EQ(r.valid_window, cv::Rect(32, 0, 32, 32));
  r = StereoConverter::disparityRange({64, 32}, g, 96, 1.0);  // range wider than the image
  EXPECT_EQ(r.valid_window.width, 0);
  EXPECT_LE(r.valid_window.x + r.valid_window.width, 64);
  g.cx = 33;
  g.cx_right = 31;  // verged: d = x_l - x_r - 2
  r = StereoConverter::disparityRange({64, 32}, g, 16, 1.0);
  EXPECT_FLOAT_EQ(r.min_disparity, -2.0f);
  EXPECT_FLOAT_EQ(r.max_disparity, 14.0f);
}

TEST(Converter, DisparityPointCloudAndConfidentByHand) {
  // fx = 100 px, T = 0.1 m, d = 10 px everywhere -> Z = fT/d = 1 m; var = 4 px^2 -> sigma_d = 2 px,
  // sigma_z = Z^2 / (fT) sigma_d = 1 / 10 * 2 = 0.2 m; at u = cx + 10: X = 10 * 1 / 100 = 0.1 m.
  StereoGeometry g;
  g.fx = g.fy = 100;
  g.cx = 4;
  g.cy = 2;
  g.cx_right = 4;
  g.baseline = 0.1;
  const cv::Size size(24, 5);
  const auto range = StereoConverter::disparityRange(size, g, 8, 1.0);
  cv::Mat disp(size, CV_32FC1, cv::Scalar(10.0f)), var(size, CV_32FC1, cv::Scalar(4.0f));
  disp.at<float>(3, 20) = NAN;
  var.at<float>(2, 12) = 9.0f;  // sigma 3 > max_sigma 2.5
  std_msgs::Header h;
  h.frame_id = "f";
  const auto d = StereoConverter::toDisparity(disp, h, g, range);
  EXPECT_EQ(d->header.frame_id, "f");
  EXPECT_FLOAT_EQ(d->f, 100.0f);
  EXPECT_FLOAT_EQ(d->T, 0.1f);
  const cv::Mat dm(size, CV_32FC1, d->image.data.data());
  EXPECT_FLOAT_EQ(dm.at<float>(0, 0), 10.0f);
  EXPECT_LT(dm.at<float>(3, 20), d->min_disparity) << "NaN becomes the invalid value";

  const auto c = StereoConverter::confident(*d, var, 2.5, range);
  const cv::Mat cm(size, CV_32FC1, c->image.data.data());
  EXPECT_LT(cm.at<float>(2, 12), c->min_disparity);
  EXPECT_FLOAT_EQ(cm.at<float>(2, 11), 10.0f);

  cv::Mat left(size, CV_8UC3, cv::Scalar(1, 2, 3));  // B, G, R
  const auto pc = StereoConverter::toPointCloud(*d, var, left, g, range);
  ASSERT_EQ(pc->point_step, 24u);
  auto at = [&](int x, int y, int field) {
    float v;
    std::memcpy(&v, &pc->data[y * pc->row_step + x * pc->point_step + field * 4], 4);
    return v;
  };
  EXPECT_NEAR(at(14, 2, 0), 0.1, 1e-6);  // X
  EXPECT_NEAR(at(14, 2, 1), 0.0, 1e-6);  // Y (v = cy)
  EXPECT_NEAR(at(14, 2, 2), 1.0, 1e-6);  // Z
  EXPECT_NEAR(at(14, 2, 4), 2.0, 1e-6);  // sigma_d
  EXPECT_NEAR(at(14, 2, 5), 0.2, 1e-6);  // sigma_z
  float rgb = at(14, 2, 3);
  uint32_t packed;
  std::memcpy(&packed, &rgb, 4);
  EXPECT_EQ(packed, (3u << 16) | (2u << 8) | 1u);
  EXPECT_TRUE(std::isnan(at(2, 2, 2))) << "outside the valid window (x < 8)";
  EXPECT_TRUE(std::isnan(at(20, 3, 2))) << "invalid disparity";
}

TEST(Converter, ColorizeAndAutoRange) {
  cv::Mat v = (cv::Mat_<float>(1, 4) << 0.0f, 1.0f, 2.0f, NAN);
  cv::Mat valid = (cv::Mat_<uint8_t>(1, 4) << 255, 255, 0, 255);
  double lo, hi;
  StereoConverter::autoRange(v, valid, lo, hi);
  EXPECT_EQ(lo, 0.0);
  EXPECT_EQ(hi, 1.0);
  const auto m =
      StereoConverter::colorize(v, lo, hi, valid, cv::COLORMAP_TURBO, std_msgs::Header());
  EXPECT_EQ(m->encoding, "bgr8");
  EXPECT_EQ(m->width, 4u);
  EXPECT_EQ(m->data[2 * 3] + m->data[2 * 3 + 1] + m->data[2 * 3 + 2], 0) << "masked pixel black";
  EXPECT_EQ(m->data[3 * 3] + m->data[3 * 3 + 1] + m->data[3 * 3 + 2], 0) << "NaN pixel black";
}

int main(int argc, char** argv) {
  testing::InitGoogleTest(&argc, argv);
  return RUN_ALL_TESTS();
}

namespace {

// A warm-up model of 1 ms per 1,000 network px and nothing else, T = 8 on 2 workers.
core::FrameTimeModel linearModel() {
  core::FrameTimeModel m;
  m.ms_per_network_px = 1e-3;
  m.samples = 8;
  m.workers = 2;
  return m;
}

// The node's defaults with a 130,000 px budget and that warm-up model for MC mode.
struct FrameSizeLogCase {
  NodeOptions o;
  RuntimeOptions rt;
  WarmTimings warm;
  FrameSizeLogCase() {
    o.max_input_pixels = 130000;
    warm.mc = linearModel();
  }
  std::vector<std::string> lines(const cv::Size& in, const FrameSizeTiming& timed) const {
    return frameSizeLog(o, rt, in, o.scaleFor(in.width, in.height), warm, timed);
  }
};

}  // namespace

TEST(FrameSizeLog, TheFirstSizeReportsItsTimedFramesAndBothModes) {
  FrameSizeLogCase c;
  FrameSizeTiming timed;
  timed.own_ms = 250.0;
  timed.other_ms = 120.0;
  const auto lines = c.lines({752, 480}, timed);
  ASSERT_EQ(lines.size(), 2u);
  const cv::Size net = c.o.networkSize(752, 480);
  EXPECT_NE(lines[0].find("input 752x480 -> network " + std::to_string(net.width) + "x" +
                          std::to_string(net.height)),
            std::string::npos)
      << lines[0];
  EXPECT_NE(lines[0].find("expected ~250 ms per frame (timed on this frame at its own size; "
                          "propagation mode: 120 ms)"),
            std::string::npos)
      << lines[0];
}

TEST(FrameSizeLog, TheBudgetsThatHoldARateCarryTheWarmUpModelsErrorAtTheTimedSize) {
  FrameSizeLogCase c;
  const cv::Size in(752, 480), net = c.o.networkSize(752, 480);
  const double modelled = c.warm.mc->predict(net, in, 8, 2);  // ~130 ms
  FrameSizeTiming timed;
  timed.own_ms = modelled / 2.0;  // the machine is twice as fast as the model says here...
  auto lines = c.lines(in, timed);
  ASSERT_EQ(lines.size(), 1u);    // ... and a frame takes under 100 ms: no budget line
  timed.own_ms = modelled * 2.0;  // twice as slow: 10 Hz needs half the model's pixels
  lines = c.lines(in, timed);
  ASSERT_EQ(lines.size(), 2u);
  char want[160];
  std::snprintf(want, sizeof want,
                "max_input_pixels <= %.0f holds 10 Hz, max_input_pixels <= %.0f holds 5 Hz",
                c.warm.mc->networkPixelsFor(50.0, in, 8, 2),
                c.warm.mc->networkPixelsFor(100.0, in, 8, 2));
  EXPECT_NE(lines[1].find(want), std::string::npos) << lines[1] << "\nwant: " << want;
  EXPECT_NEAR(c.warm.mc->networkPixelsFor(50.0, in, 8, 2), 50000.0, 1e-6);
  // Not timed (a later size): the model's own figure and budgets.
  lines = c.lines({1280, 720}, {});
  ASSERT_EQ(lines.size(), 2u);
  EXPECT_NE(lines[0].find("(from this machine's warm-up frames)"), std::string::npos) << lines[0];
  EXPECT_NE(lines[1].find("<= 100000 holds 10 Hz, max_input_pixels <= 200000 holds 5 Hz"),
            std::string::npos)
      << lines[1];
}

TEST(FrameSizeLog, WhenNoBudgetHoldsFiveHertzItSaysSoAndWhatRunsFaster) {
  FrameSizeLogCase c;
  c.warm.mc->fixed_ms = 250.0;  // more than a 5 Hz frame before any network pixel
  const auto lines = c.lines({752, 480}, {});
  ASSERT_EQ(lines.size(), 2u);
  EXPECT_NE(lines[1].find("no max_input_pixels holds 5 Hz in mc mode, T = 8"), std::string::npos)
      << lines[1];
  EXPECT_EQ(lines[1].find("SGBM fusion"), std::string::npos) << lines[1];  // it has none
  EXPECT_EQ(lines[1].find("<= 0"), std::string::npos) << lines[1];
  EXPECT_NE(lines[1].find("uncertainty_mode: propagation run faster"), std::string::npos);
  // In propagation mode it does not suggest the mode it is in.
  c.rt.uncertainty_mode = "propagation";
  c.warm.propagation = c.warm.mc;
  c.warm.propagation->propagation = true;
  const auto prop = c.lines({752, 480}, {});
  ASSERT_EQ(prop.size(), 2u);
  EXPECT_NE(prop[1].find("in propagation mode"), std::string::npos) << prop[1];
  EXPECT_NE(prop[1].find("sgbm_fusion: false runs faster"), std::string::npos) << prop[1];
}

TEST(FrameSizeLog, WithTheFusionTimedTheBudgetsAddItsPartGrowingAsTheScaleFalls) {
  const FrameSizeLogCase c;  // the warm-up model has no fusion part of its own
  const cv::Size in(752, 480), net = c.o.networkSize(752, 480);
  const double p0 = net.area();
  FrameSizeTiming timed;
  timed.own_ms = 300.0;
  timed.fusion_ms = 60.0;
  // The frame without the fusion is 240 ms where the model says p0 / 1000 ms, so the model's
  // network part is scaled by 240 / (p0 / 1000); the fusion's 60 ms grow as sqrt(p0 / px).
  auto frame_ms = [&](double px) { return 240.0 / p0 * px + 60.0 * std::sqrt(p0 / px); };
  auto solve = [&](double target) {  // bisection: the largest px with frame_ms(px) <= target
    double lo = 1000.0, hi = p0;     // frame_ms falls, then rises; its minimum is below p0 here
    for (int i = 0; i < 200; ++i) {
      const double mid = 0.5 * (lo + hi);
      (frame_ms(mid) <= target ? lo : hi) = mid;
    }
    return lo;
  };
  const auto lines = c.lines(in, timed);
  ASSERT_EQ(lines.size(), 2u);
  // By hand: frame_ms is least at px = p0 / 4 (240 / p0 = 30 p0^0.5 px^-1.5), 60 + 120 = 180 ms:
  // no budget holds 10 Hz, and 5 Hz holds up to the larger root of frame_ms = 200.
  EXPECT_NE(lines[1].find("none holds 10 Hz"), std::string::npos) << lines[1];
  double px5 = 0;
  const auto at = lines[1].find("max_input_pixels <= ");
  ASSERT_NE(at, std::string::npos) << lines[1];
  ASSERT_EQ(std::sscanf(lines[1].c_str() + at, "max_input_pixels <= %lf holds 5 Hz", &px5), 1)
      << lines[1];
  // The scan steps by 2%: within 3% below the exact budget, never above it.
  EXPECT_LE(px5, solve(200.0));
  EXPECT_GE(px5, 0.97 * solve(200.0));
  EXPECT_GT(solve(200.0), p0 / 4);
  EXPECT_NE(lines[1].find("the fusion as timed here, 60 ms"), std::string::npos) << lines[1];
  // Without the fusion's growth (the model's own scaling by 300 / modelled) 5 Hz would hold at
  // 2/3 of p0; with it, fewer pixels.
  EXPECT_LT(px5, 200.0 / 300.0 * p0);
}

TEST(FrameSizeLog, TheStartupTimingIsTheMeanOfTheTwoTimedFramesAndTheFusionTheirExcess) {
  core::PrimedTimes primed;
  EXPECT_EQ(startupTiming(primed, 300.0).own_ms, 0.0);  // not primed: nothing timed
  primed.own_ms = 280.0;
  primed.other_ms = 130.0;
  FrameSizeTiming t = startupTiming(primed, 320.0);
  EXPECT_DOUBLE_EQ(t.own_ms, 300.0);
  EXPECT_DOUBLE_EQ(t.other_ms, 130.0);
  EXPECT_LT(t.fusion_ms, 0.0);  // no frame without the fusion: not measured
  primed.without_fusion_ms = 240.0;
  EXPECT_DOUBLE_EQ(startupTiming(primed, 320.0).fusion_ms, 60.0);
  primed.without_fusion_ms = 350.0;  // a noisy frame without it: a part of 0, never below
  EXPECT_DOUBLE_EQ(startupTiming(primed, 320.0).fusion_ms, 0.0);
}
