#include "bayes_stereo/lab/dataset.hpp"

#include <gtest/gtest.h>
#include <unistd.h>

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <limits>
#include <map>
#include <opencv2/imgcodecs.hpp>

#include "bayes_stereo/lab/pfm_io.hpp"
#include "bayes_stereo/runtime/error.hpp"
#include "test_support.hpp"

namespace bayes_stereo::core {
namespace {

using test::expectInputError;

namespace fs = std::filesystem;

// The shared validation sets are part of the project's environment (CI has them): the tests
// fail, naming the folder, when they are missing. BAYES_STEREO_DATA overrides the location.
const std::string kSharedData = [] {
  if (const char* env = std::getenv("BAYES_STEREO_DATA")) return std::string(env);
  const std::string beside = BAYES_STEREO_SOURCE_DIR "/../shared/data";
  return fs::is_directory(beside) ? beside : std::string("/work/shared/data");
}();
constexpr float kInf = std::numeric_limits<float>::infinity();

using test::sameBytes;

// A fresh temp folder per test, removed at the end.
class DatasetFixture : public ::testing::Test {
 protected:
  void SetUp() override {
    const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
    root_ = fs::temp_directory_path() / ("bayes_stereo_dataset_" + std::string(info->name()) + "_" +
                                         std::to_string(::getpid()));
    fs::remove_all(root_);
    fs::create_directories(root_);
  }
  void TearDown() override { fs::remove_all(root_); }

  static cv::Mat randomImage(int w, int h, int seed) {
    cv::Mat m(h, w, CV_8UC3);
    cv::RNG(seed).fill(m, cv::RNG::UNIFORM, 0, 256);
    return m;
  }
  static void write(const fs::path& p, const cv::Mat& m) {
    fs::create_directories(p.parent_path());
    ASSERT_TRUE(cv::imwrite(p.string(), m)) << p;
  }
  static void writeText(const fs::path& p, const std::string& text) {
    fs::create_directories(p.parent_path());
    std::ofstream(p) << text;
  }

  fs::path root_;
};

// ---------------------------------------------------------------------------------------------
// Middlebury 2014 (MiddEval3 trainingQ) fixture
// ---------------------------------------------------------------------------------------------

constexpr int kW = 12, kH = 8;

// calib.txt with tabs, blanks around '=', CRLF and trailing blanks, plus keys we ignore.
const char* kCalib =
    "cam0=[1758.23 0 953.34; 0 1758.23 552.29; 0 0 1]\r\n"
    "  cam1 = [ 1758.23 0 953.34 ;0 1758.23 552.29;  0 0 1 ]  \r\n"
    "doffs=0\n"
    "\n"
    "baseline\t=\t97.99\n"
    "width=  12\n"
    "height =8   \n"
    "ndisp=  290 \n"
    "isint=0\nvmin=23\nvmax=270\ndyavg=0\ndymax=0\n";

class DatasetMiddlebury2014 : public DatasetFixture {
 protected:
  void SetUp() override {
    DatasetFixture::SetUp();
    for (int k = 0; k < 2; ++k) {
      const fs::path dir = root_ / "trainingQ" / (k == 0 ? "Adirondack" : "Motorcycle");
      write(dir / "im0.png", randomImage(kW, kH, 10 + k));
      write(dir / "im1.png", randomImage(kW, kH, 20 + k));
      writeText(dir / "calib.txt", kCalib);
      cv::Mat gt(kH, kW, CV_32FC1), mask(kH, kW, CV_8UC1);
      for (int y = 0; y < kH; ++y)
        for (int x = 0; x < kW; ++x) {
          const bool unknown = (x + y) % 5 == 0;
          gt.at<float>(y, x) = unknown ? kInf : 0.25f * x + 1.5f * y + 10.0f * k + 0.125f;
          mask.at<uchar>(y, x) = unknown ? 0 : (x < 3 ? 128 : 255);
        }
      writePfm((dir / "disp0GT.pfm").string(), gt);
      write(dir / "mask0nocc.png", mask);
      gt_.push_back(gt);
      mask_.push_back(mask);
    }
  }
  std::vector<cv::Mat> gt_, mask_;
};

TEST_F(DatasetMiddlebury2014, ReadsValuesBack) {
  const auto ds = openDataset("middlebury2014", (root_ / "trainingQ").string());
  ASSERT_EQ(ds->size(), 2u);
  EXPECT_EQ(ds->kind(), "middlebury2014");
  EXPECT_EQ(ds->name(0), "Adirondack");
  EXPECT_EQ(ds->name(1), "Motorcycle");
  for (size_t k = 0; k < 2; ++k) {
    const DatasetSample s = ds->load(k);
    EXPECT_EQ(s.name, ds->name(k));
    EXPECT_EQ(s.ndisp, 290);
    EXPECT_TRUE(sameBytes(s.left, randomImage(kW, kH, 10 + static_cast<int>(k))));
    EXPECT_TRUE(sameBytes(s.right, randomImage(kW, kH, 20 + static_cast<int>(k))));
    ASSERT_EQ(s.disparity.type(), CV_32FC1);
    ASSERT_EQ(s.valid.type(), CV_8UC1);
    ASSERT_EQ(s.nonoccluded.type(), CV_8UC1);
    int unknown = 0;
    for (int y = 0; y < kH; ++y)
      for (int x = 0; x < kW; ++x) {
        const float g = gt_[k].at<float>(y, x);
        const bool known = std::isfinite(g);
        unknown += !known;
        EXPECT_EQ(s.valid.at<uchar>(y, x), known ? 255 : 0);
        EXPECT_EQ(s.disparity.at<float>(y, x), known ? g : 0.0f);  // exact: PFM is float32
        EXPECT_EQ(s.nonoccluded.at<uchar>(y, x), mask_[k].at<uchar>(y, x) == 255 ? 255 : 0);
      }
    EXPECT_EQ(unknown, 19);  // (x + y) % 5 == 0 on 12x8: sums 0, 5, 10, 15 -> 1 + 6 + 8 + 4
  }
}

TEST_F(DatasetMiddlebury2014, FindsScenesTwoLevelsDown) {
  const auto ds = openDataset("middlebury2014", root_.string());
  ASSERT_EQ(ds->size(), 2u);
  EXPECT_EQ(ds->name(0), "trainingQ/Adirondack");
  EXPECT_EQ(ds->load(1).name, "trainingQ/Motorcycle");
}

TEST_F(DatasetMiddlebury2014, ParsesCalibWithOddWhitespace) {
  const MiddleburyCalib c =
      readMiddleburyCalib((root_ / "trainingQ" / "Adirondack" / "calib.txt").string());
  EXPECT_DOUBLE_EQ(c.cam0(0, 0), 1758.23);
  EXPECT_DOUBLE_EQ(c.cam0(0, 2), 953.34);
  EXPECT_DOUBLE_EQ(c.cam0(1, 2), 552.29);
  EXPECT_DOUBLE_EQ(c.cam0(2, 2), 1.0);
  EXPECT_DOUBLE_EQ(c.cam1(1, 1), 1758.23);
  EXPECT_DOUBLE_EQ(c.cam1(2, 0), 0.0);
  EXPECT_DOUBLE_EQ(c.doffs, 0.0);
  EXPECT_DOUBLE_EQ(c.baseline, 97.99);
  EXPECT_EQ(c.width, 12);
  EXPECT_EQ(c.height, 8);
  EXPECT_EQ(c.ndisp, 290);
}

TEST_F(DatasetMiddlebury2014, MalformedFilesThrowNamingTheFile) {
  const fs::path a = root_ / "trainingQ" / "Adirondack";
  const auto ds = openDataset("middlebury2014", (root_ / "trainingQ").string());
  // Truncated PFM.
  fs::resize_file(a / "disp0GT.pfm", fs::file_size(a / "disp0GT.pfm") / 2);
  expectInputError([&] { ds->load(0); }, (a / "disp0GT.pfm").string());
  // Missing calib key.
  writePfm((a / "disp0GT.pfm").string(), gt_[0]);
  std::string calib = kCalib;
  calib.replace(calib.find("ndisp"), 5, "ndisq");
  writeText(a / "calib.txt", calib);
  expectInputError([&] { ds->load(0); }, (a / "calib.txt").string());
  expectInputError([&] { ds->load(0); }, "ndisp");
  // Malformed matrix and a calib size that disagrees with the image.
  writeText(a / "calib.txt", std::string(kCalib).replace(0, 4, "cam0=[1 2 3; 4 5 6]\ncamX"));
  expectInputError([&] { ds->load(0); }, "cam0");
  writeText(a / "calib.txt", std::string(kCalib).replace(std::string(kCalib).find("12"), 2, "13"));
  expectInputError([&] { ds->load(0); }, "width=13");
  // Missing right image.
  writeText(a / "calib.txt", kCalib);
  EXPECT_NO_THROW(ds->load(0));
  fs::remove(a / "im1.png");
  expectInputError([&] { ds->load(0); }, (a / "im1.png").string());
  // Ground truth of the wrong size.
  write(a / "im1.png", randomImage(kW, kH, 20));
  writePfm((a / "disp0GT.pfm").string(), cv::Mat(kH, kW + 1, CV_32FC1, cv::Scalar(1)));
  expectInputError([&] { ds->load(0); }, (a / "disp0GT.pfm").string());
  // Index out of range.
  expectInputError([&] { ds->load(2); }, "index 2");
}

TEST_F(DatasetFixture, DatasetFactoryRejectsBadKindAndRoots) {
  EXPECT_THROW(openDataset("middlebury2022", root_.string()), ConfigError);
  expectInputError([&] { openDataset("kitti2012", (root_ / "nope").string()); },
                   (root_ / "nope").string());
  expectInputError([&] { openDataset("synthetic", root_.string()); }, root_.string());
  expectInputError([&] { openDataset("middlebury2014", root_.string()); }, root_.string());
  EXPECT_EQ(datasetKinds().size(), 6u);
}

// ---------------------------------------------------------------------------------------------
// Middlebury 2001-2006, KITTI, SceneFlow, synthetic fixtures (every layout, known scales)
// ---------------------------------------------------------------------------------------------

TEST_F(DatasetFixture, DatasetMiddlebury2001DetectsEachLayoutAndScale) {
  // Every scene has d = 10 px where the GT is non-zero; the raw values differ by the layout's
  // scale (x3, x16, x4, x8). The first column is unknown (0).
  struct Layout {
    const char* scene;
    const char *left, *right, *gt;
    int raw;
  };
  const Layout layouts[] = {{"Art", "view1.png", "view5.png", "disp1.png", 30},
                            {"Tsukuba", "imL.png", "imR.png", "truedisp.pgm", 160},
                            {"Cones", "imL.png", "imR.png", "disp2.png", 40},
                            {"Venus", "im2.ppm", "im6.ppm", "disp2.pgm", 80},
                            {"bull", "im2.jpg", "im6.ppm", "disp2.pgm", 80}};
  for (const Layout& l : layouts) {
    const fs::path dir = root_ / l.scene;
    write(dir / l.left, randomImage(kW, kH, 1));
    write(dir / l.right, randomImage(kW, kH, 2));
    cv::Mat gt(kH, kW, CV_8UC1, cv::Scalar(l.raw));
    gt.col(0).setTo(0);
    write(dir / l.gt, gt);
  }
  cv::Mat nonocc(kH, kW, CV_8UC1, cv::Scalar(255));
  nonocc.row(2).setTo(0);
  write(root_ / "Tsukuba" / "nonocc.png", nonocc);
  const auto ds = openDataset("middlebury2001", root_.string());
  ASSERT_EQ(ds->size(), 5u);
  for (size_t i = 0; i < ds->size(); ++i) {
    const DatasetSample s = ds->load(i);
    for (int y = 0; y < kH; ++y)
      for (int x = 0; x < kW; ++x) {
        EXPECT_FLOAT_EQ(s.disparity.at<float>(y, x), x == 0 ? 0.0f : 10.0f) << s.name;
        EXPECT_EQ(s.valid.at<uchar>(y, x), x == 0 ? 0 : 255) << s.name;
      }
    if (s.name == "Tsukuba") {
      ASSERT_FALSE(s.nonoccluded.empty());
      EXPECT_EQ(cv::countNonZero(s.nonoccluded), (kW - 1) * (kH - 1));  // col 0 and row 2 out
    } else {
      EXPECT_TRUE(s.nonoccluded.empty()) << s.name;
    }
    if (s.name == "Art") {
      EXPECT_TRUE(sameBytes(s.left, randomImage(kW, kH, 1)));
    }
  }
  // A folder of another layout is an error naming it.
  write(root_ / "Mystery" / "left.png", randomImage(kW, kH, 1));
  expectInputError([&] { openDataset("middlebury2001", root_.string()); }, "Mystery");
}

TEST_F(DatasetFixture, DatasetKittiReads16BitDisparity) {
  for (bool y2015 : {false, true}) {
    const fs::path base = root_ / (y2015 ? "k15" : "k12") / "training";
    const std::string l = y2015 ? "image_2" : "colored_0", r = y2015 ? "image_3" : "colored_1";
    const std::string occ = y2015 ? "disp_occ_0" : "disp_occ";
    const std::string noc = y2015 ? "disp_noc_0" : "disp_noc";
    cv::Mat raw(kH, kW, CV_16UC1, cv::Scalar(0)), raw_noc;
    for (int x = 2; x < kW; ++x) raw.col(x).setTo(256 * x + 128);  // d = x + 0.5
    raw.copyTo(raw_noc);
    raw_noc.col(5).setTo(0);
    for (const char* frame : {"000000_10.png", "000001_10.png"}) {
      write(base / l / frame, randomImage(kW, kH, 3));
      write(base / r / frame, randomImage(kW, kH, 4));
      write(base / occ / frame, raw);
      write(base / noc / frame, raw_noc);
    }
    write(base / l / "000000_11.png", randomImage(kW, kH, 5));  // no GT: not listed
    const auto ds = openDataset(y2015 ? "kitti2015" : "kitti2012", base.parent_path().string());
    ASSERT_EQ(ds->size(), 2u);
    EXPECT_EQ(ds->name(0), "000000_10");
    const DatasetSample s = ds->load(1);
    for (int x = 0; x < kW; ++x) {
      EXPECT_FLOAT_EQ(s.disparity.at<float>(3, x), x < 2 ? 0.0f : x + 0.5f);
      EXPECT_EQ(s.valid.at<uchar>(3, x), x < 2 ? 0 : 255);
      EXPECT_EQ(s.nonoccluded.at<uchar>(3, x), x < 2 || x == 5 ? 0 : 255);
    }
    // An 8-bit GT is rejected (an 8-bit read would have truncated it).
    write(base / occ / "000001_10.png", cv::Mat(kH, kW, CV_8UC1, cv::Scalar(9)));
    expectInputError([&] { ds->load(1); }, (base / occ / "000001_10.png").string());
  }
}

TEST_F(DatasetFixture, DatasetSceneFlowKeepsZeroToOneNinetyTwo) {
  const fs::path rel = fs::path("TRAIN") / "A" / "0001";
  write(root_ / "frames_cleanpass" / rel / "left" / "0006.png", randomImage(kW, kH, 6));
  write(root_ / "frames_cleanpass" / rel / "right" / "0006.png", randomImage(kW, kH, 7));
  cv::Mat d(kH, kW, CV_32FC1, cv::Scalar(5.5));
  d.at<float>(0, 0) = 192.0f;
  d.at<float>(0, 1) = 250.0f;
  d.at<float>(0, 2) = -1.0f;
  d.at<float>(0, 3) = 0.0f;
  d.at<float>(0, 4) = 191.5f;
  fs::create_directories(root_ / "disparity" / rel / "left");
  writePfm((root_ / "disparity" / rel / "left" / "0006.pfm").string(), d);
  const auto ds = openDataset("sceneflow", root_.string());
  ASSERT_EQ(ds->size(), 1u);
  EXPECT_EQ(ds->name(0), "TRAIN/A/0001/0006");
  const DatasetSample s = ds->load(0);
  EXPECT_EQ(cv::countNonZero(s.valid), kW * kH - 4);
  for (int x = 0; x < 4; ++x) {
    EXPECT_EQ(s.valid.at<uchar>(0, x), 0);
    EXPECT_EQ(s.disparity.at<float>(0, x), 0.0f);
  }
  EXPECT_EQ(s.disparity.at<float>(0, 4), 191.5f);
  EXPECT_EQ(s.disparity.at<float>(5, 5), 5.5f);
  EXPECT_TRUE(s.nonoccluded.empty());
  fs::remove(root_ / "frames_cleanpass" / rel / "right" / "0006.png");
  expectInputError([&] { ds->load(0); }, "right/0006.png");
}

TEST_F(DatasetFixture, DatasetSyntheticRoundTripsGeneratorOutput) {
  SyntheticOptions o;
  o.width = 64;
  o.height = 48;
  o.max_disparity = 16.0f;
  o.natural_textures = false;  // decoding OpenCV's sample photos would dominate this test
  const SyntheticGenerator gen(o);
  const StereoSample a = gen.generate(1), b = gen.generate(2);
  writeSyntheticSample((root_ / "000001").string(), a);
  writeSyntheticSample((root_ / "000002").string(), b);
  const auto ds = openDataset("synthetic", root_.string());
  ASSERT_EQ(ds->size(), 2u);
  const DatasetSample s = ds->load(0);
  EXPECT_EQ(s.name, "000001");
  EXPECT_TRUE(sameBytes(s.left, a.left));
  EXPECT_TRUE(sameBytes(s.right, a.right));
  EXPECT_TRUE(sameBytes(s.disparity, a.disparity));
  EXPECT_EQ(cv::countNonZero(s.valid), o.width * o.height);  // dense
  cv::Mat expected_nonocc = a.occlusion == 0;
  EXPECT_TRUE(sameBytes(s.nonoccluded, expected_nonocc));
  EXPECT_GT(cv::countNonZero(a.occlusion), 0);
  fs::remove(root_ / "000002" / "occlusion.png");
  expectInputError([&] { ds->load(1); }, "occlusion.png");
}

// ---------------------------------------------------------------------------------------------
// The real validation sets (../shared/data; facts from its README)
// ---------------------------------------------------------------------------------------------

double density(const DatasetSample& s) {
  return 100.0 * cv::countNonZero(s.valid) / static_cast<double>(s.valid.total());
}
void range(const DatasetSample& s, double& lo, double& hi) {
  cv::minMaxLoc(s.disparity, &lo, &hi, nullptr, nullptr, s.valid);
}

TEST(DatasetSharedData, Middlebury2001MatchesReadmeTable) {
  ASSERT_TRUE(fs::is_directory(kSharedData)) << kSharedData << " is absent (set BAYES_STEREO_DATA)";
  // name, width, height, GT density (%, 0.1), max disparity (px, 0.1) from the README table.
  struct Fact {
    const char* name;
    int w, h;
    double density, max_disp;
  };
  const Fact facts[] = {{"Aloe", 427, 370, 97.1, 70.3},       {"Art", 463, 370, 99.9, 74.7},
                        {"Baby1", 413, 370, 99.8, 45.3},      {"Baby2", 413, 370, 97.9, 51.7},
                        {"Baby3", 437, 370, 93.8, 51.0},      {"barn1", 432, 381, 100.0, 16.4},
                        {"barn2", 430, 381, 100.0, 16.5},     {"Books", 463, 370, 99.7, 73.7},
                        {"Bowling1", 417, 370, 97.9, 76.7},   {"Bowling2", 443, 370, 95.0, 66.0},
                        {"bull", 433, 381, 100.0, 19.1},      {"Cloth1", 417, 370, 100.0, 57.3},
                        {"Cloth2", 433, 370, 99.4, 76.0},     {"Cloth3", 417, 370, 99.3, 55.3},
                        {"Cloth4", 433, 370, 99.4, 67.0},     {"Cones", 450, 375, 96.8, 55.0},
                        {"Dolls", 463, 370, 99.6, 73.7},      {"Flowerpots", 437, 370, 85.6, 60.3},
                        {"Lampshade1", 433, 370, 97.0, 64.7}, {"Lampshade2", 433, 370, 97.9, 65.3},
                        {"Laundry", 447, 370, 99.8, 77.3},    {"Midd1", 465, 370, 93.1, 69.0},
                        {"Midd2", 455, 370, 92.0, 61.7},      {"Moebius", 463, 370, 99.5, 72.7},
                        {"Monopoly", 443, 370, 99.3, 53.3},   {"poster", 435, 383, 100.0, 20.1},
                        {"Reindeer", 447, 370, 99.5, 67.0},   {"Rocks1", 425, 370, 95.6, 56.7},
                        {"Rocks2", 425, 370, 95.6, 56.0},     {"sawtooth", 434, 380, 100.0, 17.9},
                        {"Teddy", 450, 375, 98.0, 52.8},      {"Tsukuba", 384, 288, 79.3, 14.0},
                        {"Venus", 434, 383, 100.0, 19.8},     {"Wood1", 457, 370, 99.2, 71.7},
                        {"Wood2", 435, 370, 98.2, 72.3}};
  const auto ds = openDataset("middlebury2001", kSharedData + "/middlebury_v2");
  ASSERT_EQ(ds->size(), 35u);
  std::map<std::string, size_t> index;
  for (size_t i = 0; i < ds->size(); ++i) index[ds->name(i)] = i;
  for (const Fact& f : facts) {
    ASSERT_EQ(index.count(f.name), 1u) << f.name;
    const DatasetSample s = ds->load(index[f.name]);
    EXPECT_EQ(s.left.size(), cv::Size(f.w, f.h)) << f.name;
    EXPECT_EQ(s.right.size(), cv::Size(f.w, f.h)) << f.name;
    EXPECT_NEAR(density(s), f.density, 0.051) << f.name;
    double lo, hi;
    range(s, lo, hi);
    EXPECT_NEAR(hi, f.max_disp, 0.051) << f.name;
    EXPECT_GT(lo, 0.0) << f.name;
    EXPECT_EQ(s.nonoccluded.empty(), std::string(f.name) != "Tsukuba") << f.name;
    if (!s.nonoccluded.empty()) {  // the v2 mask lies inside the GT and excludes occlusions
      EXPECT_EQ(cv::countNonZero(s.nonoccluded & ~s.valid), 0);
      EXPECT_GT(cv::countNonZero(s.nonoccluded), s.valid.total() / 2);
      EXPECT_LT(cv::countNonZero(s.nonoccluded), cv::countNonZero(s.valid));
    }
  }
}

TEST(DatasetSharedData, Kitti2012MatchesReadme) {
  ASSERT_TRUE(fs::is_directory(kSharedData)) << kSharedData << " is absent (set BAYES_STEREO_DATA)";
  const auto ds = openDataset("kitti2012", kSharedData + "/kitti2012");
  ASSERT_EQ(ds->size(), 2u);
  const double facts[2][2] = {{35.8, 69.82}, {24.2, 124.07}};  // density %, max disp px
  for (size_t i = 0; i < 2; ++i) {
    const DatasetSample s = ds->load(i);
    EXPECT_EQ(s.name, i == 0 ? "000000_10" : "000001_10");
    EXPECT_EQ(s.left.size(), cv::Size(1226, 370));
    EXPECT_NEAR(density(s), facts[i][0], 0.051) << s.name;
    double lo, hi;
    range(s, lo, hi);
    EXPECT_NEAR(hi, facts[i][1], 0.0051) << s.name;
    EXPECT_TRUE(s.nonoccluded.empty());  // no disp_noc in the shared copy
  }
}

TEST(DatasetSharedData, FlyingThingsMatchesReadme) {
  ASSERT_TRUE(fs::is_directory(kSharedData)) << kSharedData << " is absent (set BAYES_STEREO_DATA)";
  const auto ds = openDataset("sceneflow", kSharedData + "/flyingthings3d");
  ASSERT_EQ(ds->size(), 4u);
  const std::map<std::string, std::pair<double, double>> facts = {
      {"TEST/A/0000/0006", {1.17, 99.39}},
      {"TEST/B/0149/0015", {1.24, 70.72}},
      {"TRAIN/A/0000/0006", {1.21, 152.12}},
      {"TRAIN/B/0749/0015", {1.25, 94.88}}};
  for (size_t i = 0; i < ds->size(); ++i) {
    const DatasetSample s = ds->load(i);
    ASSERT_EQ(facts.count(s.name), 1u) << s.name;
    EXPECT_EQ(s.left.size(), cv::Size(960, 540));
    EXPECT_EQ(density(s), 100.0) << s.name;
    double lo, hi;
    range(s, lo, hi);
    EXPECT_NEAR(lo, facts.at(s.name).first, 0.0051) << s.name;
    EXPECT_NEAR(hi, facts.at(s.name).second, 0.0051) << s.name;
  }
}

}  // namespace
}  // namespace bayes_stereo::core
