#include "bayes_stereo/lab/pfm_io.hpp"

#include <gtest/gtest.h>
#include <unistd.h>

#include <cmath>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>

#include "bayes_stereo/runtime/error.hpp"
#include "test_support.hpp"

namespace bayes_stereo::core {
namespace {

using test::expectInputError;

namespace fs = std::filesystem;

class PfmIo : public ::testing::Test {
 protected:
  void SetUp() override {
    const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
    dir_ = fs::temp_directory_path() /
           ("bayes_stereo_pfm_" + std::string(info->name()) + "_" + std::to_string(::getpid()));
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }

  // Writes `header` then `values` (already in file order) with the given byte order.
  std::string writeRaw(const std::string& name, const std::string& header,
                       const std::vector<float>& values, bool big_endian) {
    const std::string path = (dir_ / name).string();
    std::ofstream out(path, std::ios::binary);
    out << header;
    for (float v : values) {
      std::uint32_t u;
      std::memcpy(&u, &v, 4);
      unsigned char b[4];
      for (int i = 0; i < 4; ++i) {
        const int shift = big_endian ? 24 - 8 * i : 8 * i;
        b[i] = static_cast<unsigned char>((u >> shift) & 0xFF);
      }
      out.write(reinterpret_cast<const char*>(b), 4);
    }
    return path;
  }

  fs::path dir_;
};

TEST_F(PfmIo, RoundTripKeepsEveryValueIncludingInfinity) {
  cv::Mat m(5, 7, CV_32FC1);
  cv::RNG(3).fill(m, cv::RNG::UNIFORM, -50.0, 250.0);
  m.at<float>(0, 0) = std::numeric_limits<float>::infinity();
  m.at<float>(4, 6) = -0.0f;
  m.at<float>(2, 3) = 1e-30f;
  const std::string path = (dir_ / "a.pfm").string();
  writePfm(path, m);
  const cv::Mat r = readPfm(path);
  ASSERT_EQ(r.type(), CV_32FC1);
  ASSERT_EQ(r.size(), m.size());
  EXPECT_EQ(std::memcmp(r.data, m.data, m.total() * sizeof(float)), 0);
  EXPECT_TRUE(std::isinf(r.at<float>(0, 0)));
  // Header: grey, little-endian (negative scale); 5*7 floats of data.
  EXPECT_EQ(fs::file_size(path), std::string("Pf\n7 5\n-1\n").size() + 35 * 4);
}

TEST_F(PfmIo, ReadsBigEndianRowsBottomToTop) {
  // 3x2 image, top row {1, 2, 3}, bottom row {4, 5, 6}; the file stores the bottom row first.
  const std::string path = writeRaw("be.pfm", "Pf\n3 2\n1.0\n", {4, 5, 6, 1, 2, 3}, true);
  const cv::Mat r = readPfm(path);
  ASSERT_EQ(r.type(), CV_32FC1);
  ASSERT_EQ(r.size(), cv::Size(3, 2));
  const float expected[2][3] = {{1, 2, 3}, {4, 5, 6}};
  for (int y = 0; y < 2; ++y)
    for (int x = 0; x < 3; ++x) EXPECT_EQ(r.at<float>(y, x), expected[y][x]);
}

TEST_F(PfmIo, ReadsLittleEndianAndColour) {
  const std::string le = writeRaw("le.pfm", "Pf\n2 2\n-1.0\n", {0.5f, -7.25f, 3e6f, 0.0f}, false);
  const cv::Mat g = readPfm(le);
  EXPECT_EQ(g.at<float>(1, 0), 0.5f);
  EXPECT_EQ(g.at<float>(1, 1), -7.25f);
  EXPECT_EQ(g.at<float>(0, 0), 3e6f);
  const std::string pf = writeRaw("c.pfm", "PF\n2 1\n-1\n", {1, 2, 3, 4, 5, 6}, false);
  const cv::Mat c = readPfm(pf);
  ASSERT_EQ(c.type(), CV_32FC3);
  EXPECT_EQ(c.at<cv::Vec3f>(0, 1), cv::Vec3f(4, 5, 6));
}

TEST_F(PfmIo, TruncatedAndMalformedFilesThrowNamingTheFile) {
  const std::string truncated = writeRaw("t.pfm", "Pf\n4 3\n-1\n", {1, 2, 3, 4, 5}, false);
  expectInputError([&] { readPfm(truncated); }, truncated);
  expectInputError([&] { readPfm(truncated); }, "truncated");
  const std::string magic = writeRaw("m.pfm", "P6\n2 2\n255\n", {1, 2, 3, 4}, false);
  expectInputError([&] { readPfm(magic); }, magic);
  const std::string zero = writeRaw("z.pfm", "Pf\n0 2\n-1\n", {}, false);
  expectInputError([&] { readPfm(zero); }, zero);
  const std::string missing = (dir_ / "missing.pfm").string();
  expectInputError([&] { readPfm(missing); }, missing);
  const std::string out = (dir_ / "w.pfm").string();
  expectInputError([&] { writePfm(out, cv::Mat(2, 2, CV_8UC1)); }, out);
  expectInputError([&] { writePfm((dir_ / "no" / "dir.pfm").string(), cv::Mat(2, 2, CV_32FC1)); },
                   "dir.pfm");
}

}  // namespace
}  // namespace bayes_stereo::core
