#include "bayes_stereo/lab/pfm_io.hpp"

#include <algorithm>
#include <cstring>
#include <fstream>
#include <sstream>

#include "bayes_stereo/runtime/error.hpp"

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
  // One whitespace byte ends the header; writers on Windows end it with "\r\n" (reading only
  // the '\r' put every pixel one byte off).
  if (in.peek() == '\r') in.get();
  const int ws = in.get();
  if (ws != '\n' && ws != ' ' && ws != '\t')
    throw InputError("'" + path + "' has an invalid PFM header (no line end after the scale)");
  const int channels = magic == "PF" ? 3 : 1;
  const size_t row_bytes = static_cast<size_t>(width) * channels * sizeof(float);
  // The header is untrusted: the file must hold the data it declares before anything is
  // allocated for it (a 65536x65536 colour header once asked OpenCV for 51.5 GB).
  const auto header_end = static_cast<std::streamoff>(in.tellg());
  in.seekg(0, std::ios::end);
  const auto file_size = static_cast<std::streamoff>(in.tellg());
  in.seekg(header_end);
  const auto data_bytes = static_cast<unsigned long long>(row_bytes) * height;
  if (header_end < 0 || file_size < header_end ||
      static_cast<unsigned long long>(file_size - header_end) < data_bytes)
    throw InputError("PFM file '" + path + "' is truncated (header says " + std::to_string(width) +
                     "x" + std::to_string(height) + "x" + std::to_string(channels) + ": " +
                     std::to_string(data_bytes) + " bytes of data, the file has " +
                     std::to_string(file_size - std::max<std::streamoff>(0, header_end)) + ")");
  cv::Mat img(height, width, CV_32FC(channels));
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
