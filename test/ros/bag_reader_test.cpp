// The bag reader behind `bag_pairs` and `adapt --bag` (no master needed; run through
// test/ros/bag_reader.test): rectified bags as the node subscribes them, a raw driver's bag
// (make_bag --euroc) rectified with its camera_info, the bags it refuses, and `adapt --bag` on
// both kinds.
#include "bag_reader.hpp"

#include <gtest/gtest.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <sstream>

#include "bag_writer.hpp"
#include "bayes_stereo/lab/adaptation.hpp"
#include "bayes_stereo/runtime/error.hpp"

namespace fs = std::filesystem;
using namespace bayes_stereo;

namespace {

const std::string kModel = BAYES_STEREO_SOURCE_DIR "/models/fast_probabilistic_guided_window3.pt";

std::string sharedData() {
  if (const char* env = std::getenv("BAYES_STEREO_DATA")) return env;
  const std::string beside = BAYES_STEREO_SOURCE_DIR "/../shared/data";
  return fs::is_directory(beside) ? beside : std::string("/work/shared/data");
}

std::string scratch(const std::string& name) {
  const fs::path dir = fs::path(BAYES_STEREO_SOURCE_DIR) / "build" / "test_data" / "bag_reader";
  fs::create_directories(dir);
  return (dir / name).string();
}

cv::Mat noise(int w, int h, int seed) {
  cv::Mat m(h, w, CV_8UC3);
  cv::RNG rng(static_cast<std::uint64_t>(seed) + 1);
  rng.fill(m, cv::RNG::UNIFORM, 0, 256);
  return m;
}

double maxAbsDiff(const cv::Mat& a, const cv::Mat& b) {
  cv::Mat d;
  cv::absdiff(a, b, d);
  double m = 0;
  cv::minMaxLoc(d.reshape(1), nullptr, &m);
  return m;
}

// A bag with one image on a topic that is no stereo pair's.
std::string writeNoStereoBag(const std::string& path) {
  rosbag::Bag b(path, rosbag::bagmode::Write);
  sensor_msgs::Image m = makeImage(noise(8, 8, 1), "x");
  m.header.stamp = ros::Time(1e9);
  b.write("/camera/image", ros::Time(1e9), m);
  return path;
}

// `n` rectified pairs of `size` (distinct random images) written as the node's input topics.
std::vector<std::pair<cv::Mat, cv::Mat>> writeRectifiedBag(const std::string& path, int n,
                                                           cv::Size size = {40, 24}) {
  std::vector<std::pair<cv::Mat, cv::Mat>> pairs;
  StereoBagWriter w(path, "/stereo", "stereo_optical", 10.0, ros::Time(1e9));
  core::StereoCamera cam;
  cam.fx = 1.25 * size.width;
  cam.cx = 0.5 * size.width;
  cam.cy = 0.5 * size.height;
  cam.baseline = 0.1;
  for (int i = 0; i < n; ++i) {
    pairs.emplace_back(noise(size.width, size.height, 2 * i),
                       noise(size.width, size.height, 2 * i + 1));
    w.write(pairs.back().first, pairs.back().second, cam);
  }
  w.close();
  return pairs;
}

std::vector<BagStereoPair> readAll(const std::string& path, const BagPairOptions& o,
                                   BagTopics* used = nullptr) {
  std::vector<BagStereoPair> out;
  forEachBagPair(
      path, o,
      [&](const BagStereoPair& p) {
        out.push_back(p);
        return true;
      },
      used);
  return out;
}

std::string inputError(const std::string& path, const BagPairOptions& o = {}) {
  try {
    readAll(path, o);
  } catch (const core::InputError& e) {
    return e.what();
  }
  return "";
}

int run(const std::string& cmd) { return std::system((cmd + " >/dev/null 2>&1").c_str()); }

std::string slurp(const std::string& path) {
  std::ifstream f(path);
  std::stringstream s;
  s << f.rdbuf();
  return s.str();
}

}  // namespace

TEST(BagReader, RectifiedBagAsTheNodeSubscribesIt) {
  const std::string bag = scratch("rectified.bag");
  const auto written = writeRectifiedBag(bag, 6);
  BagTopics used;
  const auto pairs = readAll(bag, {}, &used);
  EXPECT_EQ(used.left, "/stereo/left/image_rect");
  EXPECT_EQ(used.right, "/stereo/right/image_rect");
  EXPECT_FALSE(used.raw);
  ASSERT_EQ(pairs.size(), 6u);
  for (size_t i = 0; i < pairs.size(); ++i) {
    EXPECT_EQ(pairs[i].index, static_cast<long long>(i));
    EXPECT_EQ(maxAbsDiff(pairs[i].left, written[i].first), 0.0) << i;
    EXPECT_EQ(maxAbsDiff(pairs[i].right, written[i].second), 0.0) << i;
  }
  // every / max: pairs 0, 2, 4, then at most 2 of them.
  BagPairOptions o;
  o.every = 2;
  const auto every = readAll(bag, o);
  ASSERT_EQ(every.size(), 3u);
  EXPECT_EQ(maxAbsDiff(every[1].left, written[2].first), 0.0);
  o.max_pairs = 2;
  EXPECT_EQ(readAll(bag, o).size(), 2u);
  // a visitor that stops
  long long seen = 0;
  EXPECT_EQ(forEachBagPair(bag, {}, [&](const BagStereoPair&) { return ++seen < 3; }), 3);
}

TEST(BagReader, RawEurocBagIsRectifiedWithItsCameraInfo) {
  const std::string euroc = sharedData() + "/euroc_micro";
  ASSERT_TRUE(fs::is_directory(euroc)) << euroc << " is absent (set BAYES_STEREO_DATA)";
  const std::string bag = scratch("euroc_raw.bag");
  ASSERT_EQ(run(std::string(BAYES_STEREO_BIN_DIR) + "/make_bag --euroc " + euroc +
                " --frames 3 --out " + bag),
            0);
  BagTopics used;
  const auto pairs = readAll(bag, {}, &used);
  EXPECT_EQ(used.left, "/stereo/left/image_raw");
  EXPECT_TRUE(used.raw);
  ASSERT_EQ(pairs.size(), 3u);
  // The lab's own rectification of the same frames from sensor.yaml (cv::remap of the same
  // cv::stereoRectify): the reader must give the same images, not the raw ones.
  const auto lab = core::readEuroc(euroc + "/mav0", core::eurocRectification(euroc + "/mav0"));
  ASSERT_GE(lab.size(), 3u);
  for (int i = 0; i < 3; ++i) {
    ASSERT_EQ(pairs[i].left.size(), lab[i].left.size());
    cv::Mat dl, dr;
    cv::absdiff(pairs[i].left, lab[i].left, dl);
    cv::absdiff(pairs[i].right, lab[i].right, dr);
    EXPECT_LT(cv::mean(dl)[0], 0.01) << "left " << i;  // measured ~1e-4: remap rounding
    EXPECT_LT(cv::mean(dr)[0], 0.01) << "right " << i;
  }
  // The comparison can fail: the raw view differs from the rectified one by far more.
  const auto rig = loadEurocRig(euroc, "stereo_optical");
  const cv::Mat raw = cv::imread(rig.frames[0].left, cv::IMREAD_COLOR);
  cv::Mat d;
  cv::absdiff(raw, lab[0].left, d);
  EXPECT_GT(cv::mean(d)[0], 5.0);
}

TEST(BagReader, RefusesWhatItCannotRead) {
  // no stereo topics
  const std::string empty = writeNoStereoBag(scratch("no_stereo.bag"));
  EXPECT_NE(inputError(empty).find("no stereo pair of topics under '/stereo'"), std::string::npos)
      << inputError(empty);
  // not a bag
  const std::string text = scratch("not_a_bag.bag");
  std::ofstream(text) << "hello\n";
  EXPECT_NE(inputError(text).find("bag '" + text + "'"), std::string::npos);
  EXPECT_NE(inputError(scratch("absent.bag")).find("absent.bag"), std::string::npos);
  // raw images without camera_info, and a camera_info of another size
  const auto rig = loadEurocRig(sharedData() + "/euroc_micro", "stereo_optical");
  const cv::Mat img = noise(rig.left_info.width, rig.left_info.height, 3);
  const std::string no_info = scratch("raw_no_info.bag");
  {
    rosbag::Bag b(no_info, rosbag::bagmode::Write);
    for (const char* side : {"left", "right"}) {
      sensor_msgs::Image m = makeImage(img, "x");
      m.header.stamp = ros::Time(1e9);
      b.write(std::string("/stereo/") + side + "/image_raw", ros::Time(1e9), m);
    }
  }
  EXPECT_NE(inputError(no_info).find("/stereo/left/camera_info holds no camera_info"),
            std::string::npos)
      << inputError(no_info);
  const std::string wrong_size = scratch("raw_wrong_size.bag");
  {
    StereoBagWriter w(wrong_size, "/stereo", "stereo_optical", 10.0, ros::Time(1e9));
    cv::Mat small;
    cv::resize(img, small, cv::Size(img.cols / 2, img.rows / 2));
    w.writeRaw(small, small, rig.left_info, rig.right_info, ros::Time(1e9));
    w.close();
  }
  EXPECT_NE(inputError(wrong_size).find("describes"), std::string::npos) << inputError(wrong_size);
  auto uncalibrated = rig.left_info;
  uncalibrated.K = {};
  const std::string zero_k = scratch("raw_zero_k.bag");
  {
    StereoBagWriter w(zero_k, "/stereo", "stereo_optical", 10.0, ros::Time(1e9));
    w.writeRaw(img, img, uncalibrated, rig.right_info, ros::Time(1e9));
    w.close();
  }
  EXPECT_NE(inputError(zero_k).find("uncalibrated"), std::string::npos) << inputError(zero_k);
  // stereo topics whose stamps never match
  const std::string unmatched = scratch("unmatched_stamps.bag");
  {
    rosbag::Bag b(unmatched, rosbag::bagmode::Write);
    for (const auto& [side, secs] : {std::pair{"left", 1e9}, std::pair{"right", 1e9 + 1}}) {
      sensor_msgs::Image m = makeImage(noise(8, 8, 2), "x");
      m.header.stamp = ros::Time(secs);
      b.write(std::string("/stereo/") + side + "/image_rect", ros::Time(secs), m);
    }
  }
  EXPECT_NE(inputError(unmatched).find("no left/right pair with equal stamps"), std::string::npos)
      << inputError(unmatched);
  // one explicit topic without the other
  BagPairOptions o;
  o.left_topic = "/stereo/left/image_rect";
  EXPECT_NE(inputError(empty, o).find("both"), std::string::npos);
}

// adapt --bag on a rectified bag and on a raw one made by make_bag --euroc: one step each of the
// shipped model on small crops; the checkpoint's state.json names the pairs it read.
TEST(BagReader, AdaptReadsRectifiedAndRawBags) {
  const std::string rectified = scratch("adapt_rectified.bag");
  writeRectifiedBag(rectified, 3, {320, 160});
  const std::string raw = scratch("adapt_euroc_raw.bag");
  ASSERT_EQ(run(std::string(BAYES_STEREO_BIN_DIR) + "/make_bag --euroc " + sharedData() +
                "/euroc_micro --frames 2 --out " + raw),
            0);
  for (const auto& [bag, expect] :
       {std::pair{rectified, std::string("3 pairs of /stereo/left/image_rect")},
        std::pair{raw, std::string("2 pairs of /stereo/left/image_raw, /stereo/right/image_raw, "
                                   "rectified with camera_info")}}) {
    const std::string out = scratch("adapt_out_" + fs::path(bag).stem().string());
    fs::remove_all(out);
    const std::string cmd =
        std::string(BAYES_STEREO_BIN_DIR) + "/adapt --model " + kModel + " --bag " + bag +
        " --out " + out + " --steps 1 --synthetic-every 0 --crop 128x64 --threads 1 --no-progress";
    ASSERT_EQ(run(cmd), 0) << cmd;
    const std::string state = slurp(out + "/state.json");
    EXPECT_NE(state.find(expect), std::string::npos) << state;
    EXPECT_TRUE(fs::is_regular_file(out + "/checkpoint.pt"));
  }
  // a bag with no pair is refused with exit 2, naming it
  const std::string empty = writeNoStereoBag(scratch("adapt_no_stereo.bag"));
  EXPECT_EQ(WEXITSTATUS(run(std::string(BAYES_STEREO_BIN_DIR) + "/adapt --model " + kModel +
                            " --out " + scratch("adapt_out_none") + " --bag " + empty)),
            2);
}

int main(int argc, char** argv) {
  testing::InitGoogleTest(&argc, argv);
  return RUN_ALL_TESTS();
}
