#include "bayes_stereo/core/pfm_io.hpp"

#include <cstring>
#include <fstream>
#include <sstream>

#include "bayes_stereo/core/error.hpp"

namespace bayes_stereo::core {

cv::Mat readPfm(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw InputError("cannot open PFM file '" + path + "'");
  std::string magic;
  int width = 0, height = 0;
  double scale = 0.0;
  in >> magic >> width >> height >> scale;
  if (!in || (magic != "Pf" && magic != "PF"))
    throw InputError("'" + path + "' is not a PFM file (bad header)");
  if (width <= 0 || height <= 0 || width > 65536 || height > 65536 || scale == 0.0)
    throw InputError("'" + path + "' has an invalid PFM header (size " + std::to_string(width) +
                     "x" + std::to_string(height) + ", scale " + std::to_string(scale) + ")");
  in.get();  // the single whitespace byte after the scale
  const int channels = magic == "PF" ? 3 : 1;
  cv::Mat img(height, width, CV_32FC(channels));
  const size_t row_bytes = static_cast<size_t>(width) * channels * sizeof(float);
  const bool swap = scale > 0.0;  // positive scale = big-endian; this host is little-endian
  for (int r = height - 1; r >= 0; --r) {
    in.read(reinterpret_cast<char*>(img.ptr(r)), static_cast<std::streamsize>(row_bytes));
    if (!in)
      throw InputError("PFM file '" + path + "' is truncated (expected " +
                       std::to_string(row_bytes * height) + " bytes of data)");
    if (swap) {
      auto* p = reinterpret_cast<unsigned char*>(img.ptr(r));
      for (size_t i = 0; i < row_bytes; i += 4) {
        std::swap(p[i], p[i + 3]);
        std::swap(p[i + 1], p[i + 2]);
      }
    }
  }
  return img;
}

void writePfm(const std::string& path, const cv::Mat& image) {
  if (image.type() != CV_32FC1)
    throw InputError("writePfm('" + path + "'): expected CV_32FC1, got " +
                     cv::typeToString(image.type()));
  std::ofstream out(path, std::ios::binary);
  if (!out) throw InputError("cannot write PFM file '" + path + "'");
  out << "Pf\n" << image.cols << " " << image.rows << "\n-1\n";
  for (int r = image.rows - 1; r >= 0; --r)
    out.write(reinterpret_cast<const char*>(image.ptr(r)),
              static_cast<std::streamsize>(image.cols * sizeof(float)));
  if (!out) throw InputError("failed writing PFM file '" + path + "'");
}

}  // namespace bayes_stereo::core
