#pragma once

#include <opencv2/core.hpp>
#include <string>

namespace bayes_stereo::core {

/// \brief Reads a PFM file ("Pf" grey or "PF" colour, either endianness, rows stored
/// bottom-to-top) into a CV_32FC1 / CV_32FC3 image with row 0 at the top. +inf values are kept.
/// Throws InputError naming the file and the problem.
cv::Mat readPfm(const std::string& path);

/// \brief Writes a CV_32FC1 image as little-endian grey PFM (scale -1, rows bottom-to-top).
/// Throws InputError naming the file when the type is wrong or the file cannot be written.
void writePfm(const std::string& path, const cv::Mat& image);

}  // namespace bayes_stereo::core
