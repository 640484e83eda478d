#pragma once

#include <filesystem>
#include <opencv2/core.hpp>
#include <string>
#include <vector>

namespace bayes_stereo::core {

/// \brief One polyline of a line plot.
struct PlotSeries {
  std::string label;                       ///< legend text
  std::vector<double> x, y;                ///< same length (>= 1); data units
  cv::Scalar color = cv::Scalar(0, 0, 0);  ///< BGR
  bool dashed = false;                     ///< draw dashed (e.g. a reference curve)
};

/// \brief Frame of a plot: titles, axis labels, canvas size.
struct PlotAxes {
  std::string title;
  std::string x_label;
  std::string y_label;
  bool log_x = false;          ///< log2 x axis with ticks at the x values of the first series
  cv::Size size = {560, 380};  ///< whole canvas (px)
};

/// \brief A distinct BGR colour for series `index` (cycles through 8).
cv::Scalar plotColor(int index);

/// \brief Line plot (BGR CV_8UC3 of axes.size) with ticks, axis labels and a legend, drawn with
/// OpenCV only. The y range starts at 0 (or the data minimum when it is negative); x spans the
/// data. Throws InputError when there is no series, a series is empty, x/y lengths differ, or log_x
/// is set and an x is <= 0.
cv::Mat linePlot(const std::vector<PlotSeries>& series, const PlotAxes& axes);

/// \brief 2D histogram of error (y, px) against sigma (x, px) with a logarithmic colour scale
/// (the paper's Fig. 3): empty cells white, counts from 1 up colour-mapped on log10, a colour bar
/// in counts, and the line error = sigma dashed. Pixels beyond max_sigma / max_error go to the
/// last bin. Returns BGR CV_8UC3 of `size`. Throws InputError when the lengths differ or the
/// maxima are not > 0, ConfigError when bins < 2.
cv::Mat errorSigmaHistogram(const std::vector<float>& abs_error, const std::vector<float>& sigma,
                            double max_sigma, double max_error, const std::string& title,
                            int bins = 60, cv::Size size = {520, 440});

/// \brief Qualitative 2x2 panel of one pair (Figs. 1, 6, 7): left image; |error| map (px, grey
/// where `gt_valid` is 0); aleatoric sigma; combined sigma (both px, on one colour scale). All
/// inputs at one size: left CV_8UC3/CV_8UC1, the maps CV_32FC1, gt_valid CV_8UC1. Each tile is
/// shrunk so the panel is at most `max_width` px wide. Throws InputError on a size/type mismatch.
cv::Mat qualitativePanel(const cv::Mat& left, const cv::Mat& abs_error, const cv::Mat& gt_valid,
                         const cv::Mat& sigma_aleatoric, const cv::Mat& sigma_combined,
                         const std::string& title, int max_width = 900);

/// \brief Writes `img` to `path` as a PNG at the strongest compression (the plots go into the
/// repository). Throws InputError naming the path when it cannot be written.
void writePng(const std::filesystem::path& path, const cv::Mat& img);

}  // namespace bayes_stereo::core
