#include "bayes_stereo/lab/plots.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "bayes_stereo/lab/colormap.hpp"
#include "bayes_stereo/runtime/error.hpp"

namespace bayes_stereo::core {

namespace {
constexpr int kFont = cv::FONT_HERSHEY_SIMPLEX;
constexpr double kTextScale = 0.45;
const cv::Scalar kBlack(0, 0, 0), kGrid(225, 225, 225), kWhite(255, 255, 255);

std::string fmt(double v) {
  char buf[32];
  if (v != 0.0 && (std::abs(v) < 1e-3 || std::abs(v) >= 1e5))
    std::snprintf(buf, sizeof(buf), "%.0e", v);
  else
    std::snprintf(buf, sizeof(buf), "%.4g", v);
  return buf;
}

double niceStep(double range, int target) {
  const double raw = range / std::max(1, target);
  const double mag = std::pow(10.0, std::floor(std::log10(raw)));
  const double n = raw / mag;
  return (n < 1.5 ? 1.0 : n < 3.0 ? 2.0 : n < 7.0 ? 5.0 : 10.0) * mag;
}

void text(cv::Mat& img, const std::string& s, cv::Point p, double scale = kTextScale,
          const cv::Scalar& c = kBlack) {
  cv::putText(img, s, p, kFont, scale, c, 1, cv::LINE_AA);
}

int textWidth(const std::string& s, double scale = kTextScale) {
  int base = 0;
  return cv::getTextSize(s, kFont, scale, 1, &base).width;
}

void centredText(cv::Mat& img, const std::string& s, int cx, int y, double scale = kTextScale) {
  text(img, s, cv::Point(cx - textWidth(s, scale) / 2, y), scale);
}

// Vertical label: rendered horizontally, rotated 90 degrees counter-clockwise.
void verticalText(cv::Mat& img, const std::string& s, int x, int cy) {
  const int w = textWidth(s) + 4, h = 18;
  cv::Mat strip(h, w, CV_8UC3, kWhite);
  text(strip, s, cv::Point(2, 13));
  cv::Mat rot;
  cv::rotate(strip, rot, cv::ROTATE_90_COUNTERCLOCKWISE);
  const int y0 = std::clamp(cy - rot.rows / 2, 0, std::max(0, img.rows - rot.rows));
  const cv::Rect r(x, y0, std::min(rot.cols, img.cols - x), std::min(rot.rows, img.rows - y0));
  rot(cv::Rect(0, 0, r.width, r.height)).copyTo(img(r));
}

// Dashes of 6 px on, 6 px off along the whole polyline (the phase carries over vertices, so a
// curve of many short segments still reads as dashed).
void dashedPolyline(cv::Mat& img, const std::vector<cv::Point2d>& p, const cv::Scalar& c,
                    int thickness) {
  constexpr double kDash = 6.0;
  double phase = 0.0;  // arc length travelled, px
  for (size_t i = 0; i + 1 < p.size(); ++i) {
    const double len = std::hypot(p[i + 1].x - p[i].x, p[i + 1].y - p[i].y);
    double t = 0.0;
    while (t < len) {
      const double in_period = std::fmod(phase + t, 2 * kDash);
      const double step = std::min(len - t, (in_period < kDash ? kDash : 2 * kDash) - in_period);
      if (in_period < kDash) {
        const cv::Point2d a = p[i] + (p[i + 1] - p[i]) * (t / len);
        const cv::Point2d b = p[i] + (p[i + 1] - p[i]) * ((t + step) / len);
        cv::line(img, cv::Point(cvRound(a.x), cvRound(a.y)), cv::Point(cvRound(b.x), cvRound(b.y)),
                 c, thickness, cv::LINE_AA);
      }
      t += std::max(step, 1e-6);
    }
    phase += len;
  }
}

void dashedLine(cv::Mat& img, cv::Point2d a, cv::Point2d b, const cv::Scalar& c, int thickness) {
  dashedPolyline(img, {a, b}, c, thickness);
}

// Maps data coordinates into a plot rectangle.
struct Frame {
  cv::Rect area;
  double x0, x1, y0, y1;
  cv::Point2d map(double x, double y) const {
    return {area.x + (x - x0) / (x1 - x0) * area.width,
            area.y + area.height - (y - y0) / (y1 - y0) * area.height};
  }
};

void drawYTicks(cv::Mat& img, const Frame& f, bool grid) {
  const double step = niceStep(f.y1 - f.y0, 5);
  for (double v = std::ceil(f.y0 / step) * step; v <= f.y1 + 1e-9 * step; v += step) {
    const int y = cvRound(f.map(f.x0, v).y);
    if (grid) cv::line(img, {f.area.x, y}, {f.area.x + f.area.width, y}, kGrid, 1);
    cv::line(img, {f.area.x - 4, y}, {f.area.x, y}, kBlack, 1);
    const std::string s = fmt(std::abs(v) < 1e-12 * step ? 0.0 : v);
    text(img, s, cv::Point(f.area.x - 7 - textWidth(s), y + 5));
  }
}

void drawXTick(cv::Mat& img, const Frame& f, double v, const std::string& label, bool grid) {
  const int x = cvRound(f.map(v, f.y0).x), yb = f.area.y + f.area.height;
  if (grid) cv::line(img, {x, f.area.y}, {x, yb}, kGrid, 1);
  cv::line(img, {x, yb}, {x, yb + 4}, kBlack, 1);
  centredText(img, label, x, yb + 18);
}

void drawLinearXTicks(cv::Mat& img, const Frame& f, bool grid) {
  const double step = niceStep(f.x1 - f.x0, 6);
  for (double v = std::ceil(f.x0 / step) * step; v <= f.x1 + 1e-9 * step; v += step)
    drawXTick(img, f, v, fmt(std::abs(v) < 1e-12 * step ? 0.0 : v), grid);
}

void drawFrameLabels(cv::Mat& img, const Frame& f, const PlotAxes& axes) {
  cv::rectangle(img, f.area, kBlack, 1);
  centredText(img, axes.title, img.cols / 2, 22, 0.55);
  centredText(img, axes.x_label, f.area.x + f.area.width / 2, img.rows - 8);
  verticalText(img, axes.y_label, 2, f.area.y + f.area.height / 2);
}

void requireSameLength(size_t a, size_t b, const char* what) {
  if (a != b)
    throw InputError(std::string(what) + ": lengths differ (" + std::to_string(a) + " vs " +
                     std::to_string(b) + ")");
}
// linePlot's x in plot coordinates: log2 x on a log x axis.
double plotX(const PlotAxes& axes, double x) { return axes.log_x ? std::log2(x) : x; }

// linePlot's data range (every x, the finite y and 0, 5% headroom above) in its plot rectangle;
// refuses empty series, x and y of different lengths and x <= 0 on a log axis.
Frame lineFrame(const std::vector<PlotSeries>& series, const PlotAxes& axes) {
  double xmin = std::numeric_limits<double>::infinity(), xmax = -xmin, ymin = 0.0, ymax = -xmin;
  for (const auto& s : series) {
    if (s.x.empty()) throw InputError("linePlot: series '" + s.label + "' is empty");
    requireSameLength(s.x.size(), s.y.size(), ("linePlot series '" + s.label + "'").c_str());
    for (size_t i = 0; i < s.x.size(); ++i) {
      if (axes.log_x && !(s.x[i] > 0))
        throw InputError("linePlot: log x axis needs x > 0, series '" + s.label + "' has " +
                         fmt(s.x[i]));
      xmin = std::min(xmin, plotX(axes, s.x[i]));
      xmax = std::max(xmax, plotX(axes, s.x[i]));
      if (std::isfinite(s.y[i])) ymin = std::min(ymin, s.y[i]), ymax = std::max(ymax, s.y[i]);
    }
  }
  if (!(xmax > xmin)) xmin -= 0.5, xmax += 0.5;
  if (!(ymax > ymin)) ymax = ymin + 1.0;
  ymax += 0.05 * (ymax - ymin);
  return Frame{cv::Rect(70, 34, axes.size.width - 70 - 16, axes.size.height - 34 - 50), xmin, xmax,
               ymin, ymax};
}

// Each series as a line (solid or dashed) through its finite points, with dots when it has
// at most 20.
void drawSeries(cv::Mat& img, const Frame& f, const std::vector<PlotSeries>& series,
                const PlotAxes& axes) {
  for (const auto& s : series) {
    std::vector<cv::Point2d> p;
    for (size_t i = 0; i < s.x.size(); ++i)
      if (std::isfinite(s.y[i])) p.push_back(f.map(plotX(axes, s.x[i]), s.y[i]));
    if (s.dashed) dashedPolyline(img, p, s.color, 2);
    for (size_t i = 0; !s.dashed && i + 1 < p.size(); ++i) {
      cv::line(img, cv::Point(cvRound(p[i].x), cvRound(p[i].y)),
               cv::Point(cvRound(p[i + 1].x), cvRound(p[i + 1].y)), s.color, 2, cv::LINE_AA);
    }
    if (p.size() <= 20)
      for (const auto& q : p)
        cv::circle(img, cv::Point(cvRound(q.x), cvRound(q.y)), 3, s.color, -1, cv::LINE_AA);
  }
}

// How many of the series' samples (8 along every segment, not just its vertices) fall in r.
int samplesIn(const cv::Rect& r, const Frame& f, const std::vector<PlotSeries>& series,
              const PlotAxes& axes) {
  int n = 0;
  for (const auto& s : series)
    for (size_t i = 0; i < s.x.size(); ++i) {
      const size_t j = std::min(i + 1, s.x.size() - 1);
      for (int k = 0; k < 8; ++k) {
        const double t = k / 8.0;
        const cv::Point2d q = f.map(plotX(axes, s.x[i]) * (1 - t) + plotX(axes, s.x[j]) * t,
                                    s.y[i] * (1 - t) + s.y[j] * t);
        n += r.contains(cv::Point(cvRound(q.x), cvRound(q.y)));
      }
    }
  return n;
}

// The legend, in the corner of the plot rectangle that covers the fewest data points.
void drawLegend(cv::Mat& img, const Frame& f, const std::vector<PlotSeries>& series,
                const PlotAxes& axes) {
  int lw = 0;
  for (const auto& s : series) lw = std::max(lw, textWidth(s.label));
  const int lh = 18 * static_cast<int>(series.size()) + 8;
  lw += 44;
  const int xr = f.area.x + f.area.width - lw - 6, yb = f.area.y + f.area.height - lh - 6;
  const cv::Rect corners[4] = {{xr, f.area.y + 6, lw, lh},
                               {f.area.x + 6, f.area.y + 6, lw, lh},
                               {xr, yb, lw, lh},
                               {f.area.x + 6, yb, lw, lh}};
  cv::Rect box = corners[0];
  int best = samplesIn(box, f, series, axes);
  for (const cv::Rect& r : corners)
    if (const int c = samplesIn(r, f, series, axes); c < best) best = c, box = r;
  cv::rectangle(img, box, kWhite, -1);
  cv::rectangle(img, box, cv::Scalar(150, 150, 150), 1);
  for (size_t i = 0; i < series.size(); ++i) {
    const int y = box.y + 15 + 18 * static_cast<int>(i);
    const cv::Point2d a(box.x + 6, y - 4), b(box.x + 34, y - 4);
    if (series[i].dashed)
      dashedLine(img, a, b, series[i].color, 2);
    else
      cv::line(img, a, b, series[i].color, 2, cv::LINE_AA);
    text(img, series[i].label, cv::Point(box.x + 40, y));
  }
}
}  // namespace

cv::Scalar plotColor(int index) {
  static const cv::Scalar k[] = {{180, 80, 20},  {20, 120, 240}, {40, 160, 40},   {40, 40, 210},
                                 {170, 90, 150}, {60, 90, 140},  {200, 120, 220}, {120, 120, 120}};
  return k[((index % 8) + 8) % 8];
}

cv::Mat linePlot(const std::vector<PlotSeries>& series, const PlotAxes& axes) {
  if (series.empty()) throw InputError("linePlot: no series to draw");
  const Frame f = lineFrame(series, axes);
  cv::Mat img(axes.size, CV_8UC3, kWhite);
  drawYTicks(img, f, true);
  if (axes.log_x) {
    for (double x : series.front().x) drawXTick(img, f, std::log2(x), fmt(x), true);
  } else {
    drawLinearXTicks(img, f, true);
  }
  drawSeries(img, f, series, axes);
  drawFrameLabels(img, f, axes);
  drawLegend(img, f, series, axes);
  return img;
}

cv::Mat errorSigmaHistogram(const std::vector<float>& abs_error, const std::vector<float>& sigma,
                            double max_sigma, double max_error, const std::string& title, int bins,
                            cv::Size size) {
  requireSameLength(abs_error.size(), sigma.size(), "errorSigmaHistogram");
  if (!(max_sigma > 0) || !(max_error > 0))
    throw InputError("errorSigmaHistogram: max_sigma and max_error must be > 0, got " +
                     fmt(max_sigma) + " and " + fmt(max_error));
  if (bins < 2) throw ConfigError("errorSigmaHistogram: bins must be >= 2, got " + fmt(bins));
  cv::Mat counts(bins, bins, CV_64FC1, cv::Scalar(0));  // row = error bin, col = sigma bin
  for (size_t i = 0; i < sigma.size(); ++i) {
    if (!std::isfinite(sigma[i]) || !std::isfinite(abs_error[i])) continue;
    const int c = std::clamp(static_cast<int>(sigma[i] / max_sigma * bins), 0, bins - 1);
    const int r = std::clamp(static_cast<int>(abs_error[i] / max_error * bins), 0, bins - 1);
    counts.at<double>(r, c) += 1.0;
  }
  double max_count = 0;
  cv::minMaxLoc(counts, nullptr, &max_count);
  const double hi = std::max(1.0, std::log10(std::max(1.0, max_count)));
  cv::Mat logc(bins, bins, CV_32FC1), empty(bins, bins, CV_8UC1);
  for (int r = 0; r < bins; ++r)
    for (int c = 0; c < bins; ++c) {
      const double n = counts.at<double>(bins - 1 - r, c);  // row 0 at the top = largest error
      logc.at<float>(r, c) = n > 0 ? static_cast<float>(std::log10(n)) : 0.0f;
      empty.at<uchar>(r, c) = n > 0 ? 0 : 255;
    }
  cv::Mat cells = colorize(logc, 0.0, hi);
  cells.setTo(kWhite, empty);
  cv::Mat img(size, CV_8UC3, kWhite);
  Frame f{cv::Rect(70, 34, size.width - 70 - 100, size.height - 34 - 50), 0.0, max_sigma, 0.0,
          max_error};
  cv::Mat scaled;
  cv::resize(cells, scaled, f.area.size(), 0, 0, cv::INTER_NEAREST);
  scaled.copyTo(img(f.area));
  drawYTicks(img, f, false);
  drawLinearXTicks(img, f, false);
  const double m = std::min(max_sigma, max_error);
  dashedLine(img, f.map(0, 0), f.map(m, m), kBlack, 1);
  text(img, "error = sigma", cv::Point(cvRound(f.map(m, m).x) - 110, cvRound(f.map(m, m).y) + 16),
       0.4);
  drawFrameLabels(img, f, PlotAxes{title, "predicted sigma (px)", "|error| (px)"});
  // Colour bar: log10 of the count per cell.
  const cv::Rect bar(f.area.x + f.area.width + 14, f.area.y, 16, f.area.height);
  cv::Mat ramp(bar.height, 1, CV_32FC1);
  for (int y = 0; y < bar.height; ++y)
    ramp.at<float>(y) = static_cast<float>(hi * (1.0 - y / (bar.height - 1.0)));
  cv::Mat ramp_bgr = colorize(ramp, 0.0, hi);
  cv::resize(ramp_bgr, ramp_bgr, bar.size(), 0, 0, cv::INTER_NEAREST);
  ramp_bgr.copyTo(img(bar));
  for (int k = 0; k <= static_cast<int>(std::floor(hi)); ++k) {
    const int y = bar.y + cvRound(bar.height * (1.0 - k / hi));
    cv::line(img, {bar.x + bar.width, y}, {bar.x + bar.width + 4, y}, kBlack, 1);
    text(img, k == 0 ? "1" : "1e" + std::to_string(k), cv::Point(bar.x + bar.width + 6, y + 5),
         0.4);
  }
  text(img, "pixels", cv::Point(bar.x - 6, bar.y - 8), 0.4);
  return img;
}

cv::Mat qualitativePanel(const cv::Mat& left, const cv::Mat& abs_error, const cv::Mat& gt_valid,
                         const cv::Mat& sigma_aleatoric, const cv::Mat& sigma_combined,
                         const std::string& title, int max_width) {
  const cv::Size size = left.size();
  for (const cv::Mat* m : {&abs_error, &sigma_aleatoric, &sigma_combined})
    if (m->type() != CV_32FC1 || m->size() != size)
      throw InputError("qualitativePanel: maps must be CV_32FC1 of the left image's size");
  if (gt_valid.type() != CV_8UC1 || gt_valid.size() != size || left.empty() ||
      (left.type() != CV_8UC3 && left.type() != CV_8UC1))
    throw InputError(
        "qualitativePanel: left must be CV_8UC3/CV_8UC1 and gt_valid CV_8UC1 of its "
        "size");
  constexpr int kBar = 86, kStrip = 22;  // colorizeWithBar's bar + labels; tile title strip (px)
  const double s = std::min(1.0, (max_width / 2.0 - kBar) / size.width);
  const cv::Size ts(std::max(1, cvRound(size.width * s)), std::max(1, cvRound(size.height * s)));
  auto shrink = [&](const cv::Mat& m) {
    cv::Mat r;
    cv::resize(m, r, ts, 0, 0, m.type() == CV_8UC1 ? cv::INTER_NEAREST : cv::INTER_AREA);
    return r;
  };
  cv::Mat l = shrink(left), err = shrink(abs_error), valid = shrink(gt_valid);
  cv::Mat sa = shrink(sigma_aleatoric), sc = shrink(sigma_combined);
  if (l.channels() == 1) cv::cvtColor(l, l, cv::COLOR_GRAY2BGR);
  cv::Mat err_gt = err.clone();
  err_gt.setTo(std::numeric_limits<float>::quiet_NaN(), valid == 0);
  const double err_hi = std::max(3.0, upperPercentile(err_gt, 98.0));
  cv::Mat e = colorizeWithBar(err_gt, 0.0, err_hi, "px");
  e(cv::Rect(0, 0, ts.width, ts.height)).setTo(cv::Scalar(128, 128, 128), valid == 0);
  const double sig_hi = std::max(0.1, upperPercentile(sc, 99.0));
  const cv::Mat a = colorizeWithBar(sa, 0.0, sig_hi, "px");
  const cv::Mat c = colorizeWithBar(sc, 0.0, sig_hi, "px");
  const int tw = ts.width + kBar, th = ts.height + kStrip;
  cv::Mat panel(2 * th + 30, 2 * tw + 10, CV_8UC3, kWhite);
  const cv::Mat tiles[4] = {l, e, a, c};
  const char* names[4] = {"left image", "|error| (grey: no GT)", "aleatoric sigma",
                          "combined sigma (ale + epi)"};
  for (int i = 0; i < 4; ++i) {
    const int x = (i % 2) * (tw + 10), y = 30 + (i / 2) * th;
    const cv::Mat& t = tiles[i];
    t(cv::Rect(0, 0, std::min(t.cols, tw), t.rows))
        .copyTo(panel(cv::Rect(x, y + kStrip, std::min(t.cols, tw), t.rows)));
    text(panel, names[i], cv::Point(x + 2, y + 16));
  }
  text(panel, title, cv::Point(4, 20), 0.55);
  return panel;
}

void writePng(const std::filesystem::path& path, const cv::Mat& img) {
  if (!cv::imwrite(path.string(), img, {cv::IMWRITE_PNG_COMPRESSION, 9}))
    throw InputError("cannot write '" + path.string() + "'");
}

}  // namespace bayes_stereo::core
