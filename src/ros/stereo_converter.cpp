#include "bayes_stereo/stereo_converter.hpp"

#include <cv_bridge/cv_bridge.h>
#include <image_geometry/pinhole_camera_model.h>
#include <sensor_msgs/image_encodings.h>
#include <sensor_msgs/point_cloud2_iterator.h>

#include <algorithm>
#include <boost/make_shared.hpp>
#include <cmath>
#include <cstring>
#include <limits>
#include <opencv2/imgproc.hpp>

namespace bayes_stereo {

namespace enc = sensor_msgs::image_encodings;

namespace {

bool hostIsBigEndian() {
  const std::uint16_t one = 1;
  unsigned char first;
  std::memcpy(&first, &one, 1);
  return first == 0;
}

std::string sizeText(std::uint32_t w, std::uint32_t h) {
  return std::to_string(w) + "x" + std::to_string(h);
}

template <typename Array>
bool allFinite(const Array& a) {
  return std::all_of(a.begin(), a.end(), [](double v) { return std::isfinite(v); });
}

}  // namespace

bool StereoConverter::isSupportedEncoding(const std::string& e) {
  // 16UC1: the generic name some drivers publish 16-bit mono images under.
  return e == enc::MONO8 || e == enc::MONO16 || e == enc::TYPE_16UC1 || e == enc::BGR8 ||
         e == enc::RGB8 || e == enc::BGRA8 || e == enc::RGBA8;
}

cv::Mat StereoConverter::toCoreImage(const sensor_msgs::Image& msg, const std::string& side) {
  if (msg.width == 0 || msg.height == 0 || msg.data.empty())
    throw InputRejected(core::DropReason::kEmptyImage,
                        side + " image is empty (" + sizeText(msg.width, msg.height) + ", " +
                            std::to_string(msg.data.size()) + " bytes)");
  if (!isSupportedEncoding(msg.encoding))
    throw InputRejected(core::DropReason::kEncoding,
                        side + " image has unsupported encoding '" + msg.encoding +
                            "' (expected mono8, mono16, 16UC1, bgr8, rgb8, bgra8 or rgba8)");
  const int channels = enc::numChannels(msg.encoding);
  const int bytes = enc::bitDepth(msg.encoding) / 8;
  const std::size_t row_bytes = static_cast<std::size_t>(msg.width) * channels * bytes;
  if (msg.step < row_bytes || static_cast<std::size_t>(msg.step) * msg.height > msg.data.size())
    throw InputRejected(core::DropReason::kMalformedImage,
                        side + " image " + sizeText(msg.width, msg.height) + " " + msg.encoding +
                            " is malformed: step " + std::to_string(msg.step) + ", " +
                            std::to_string(msg.data.size()) + " data bytes");
  // cv_bridge does the encoding work (stereo_image_proc's way). It is given only messages checked
  // above, and its own exceptions become InputRejected all the same.
  cv::Mat out;
  try {
    if (msg.encoding == enc::MONO16 || msg.encoding == enc::TYPE_16UC1) {
      cv::Mat v16;
      if (static_cast<bool>(msg.is_bigendian) != hostIsBigEndian()) {
        // cv_bridge takes the host's byte order for granted.
        sensor_msgs::Image swapped = msg;
        for (std::size_t i = 0; i + 1 < swapped.data.size(); i += 2)
          std::swap(swapped.data[i], swapped.data[i + 1]);
        swapped.is_bigendian = hostIsBigEndian();
        v16 = cv_bridge::toCvCopy(swapped)->image;
      } else {
        v16 = cv_bridge::toCvCopy(msg)->image;
      }
      // cv_bridge's mono16 -> mono8 is >> 8: 16 grey levels for a 12-bit camera. Stretch the
      // image's own range instead (the network standardises every image anyway).
      double lo = 0, hi = 0;
      cv::minMaxLoc(v16, &lo, &hi);
      const double gain = hi > lo ? 255.0 / (hi - lo) : 0.0;
      v16.convertTo(out, CV_8U, gain, -lo * gain);
    } else if (channels == 1) {
      out = cv_bridge::toCvCopy(msg, enc::MONO8)->image;
    } else if (channels == 3) {
      out = cv_bridge::toCvCopy(msg, enc::BGR8)->image;
    } else {
      out = cv_bridge::toCvCopy(msg, enc::BGRA8)->image;
    }
  } catch (const cv_bridge::Exception& e) {
    throw InputRejected(core::DropReason::kMalformedImage,
                        side + " image " + sizeText(msg.width, msg.height) + " " + msg.encoding +
                            ": cv_bridge: " + e.what());
  }
  return out;
}

cv::Size StereoConverter::expectedImageSize(const sensor_msgs::CameraInfo& info) {
  const std::uint32_t bx = info.binning_x ? info.binning_x : 1;
  const std::uint32_t by = info.binning_y ? info.binning_y : 1;
  const auto& roi = info.roi;
  const bool full = roi.x_offset == 0 && roi.y_offset == 0 && roi.width == 0 && roi.height == 0;
  const std::uint32_t w = full ? info.width : roi.width;
  const std::uint32_t h = full ? info.height : roi.height;
  return {static_cast<int>(w / bx), static_cast<int>(h / by)};
}

void StereoConverter::checkCameraInfo(const sensor_msgs::CameraInfo& info,
                                      const sensor_msgs::Image& image, const std::string& side) {
  const auto& roi = info.roi;
  const bool full = roi.x_offset == 0 && roi.y_offset == 0 && roi.width == 0 && roi.height == 0;
  if (!full && (roi.width == 0 || roi.height == 0 ||
                static_cast<std::uint64_t>(roi.x_offset) + roi.width > info.width ||
                static_cast<std::uint64_t>(roi.y_offset) + roi.height > info.height))
    throw InputRejected(core::DropReason::kCameraInfo,
                        side + " camera_info roi (x_offset " + std::to_string(roi.x_offset) +
                            ", y_offset " + std::to_string(roi.y_offset) + ", width " +
                            std::to_string(roi.width) + ", height " + std::to_string(roi.height) +
                            ") does not lie inside width x height " +
                            sizeText(info.width, info.height));
  const cv::Size want = expectedImageSize(info);
  if (want.width != static_cast<int>(image.width) || want.height != static_cast<int>(image.height))
    throw InputRejected(
        core::DropReason::kCameraInfo,
        side + " camera_info describes a " + sizeText(want.width, want.height) +
            " image (width x height " + sizeText(info.width, info.height) + ", binning_x " +
            std::to_string(info.binning_x) + ", binning_y " + std::to_string(info.binning_y) +
            ", roi " +
            (full ? std::string("full")
                  : "x_offset " + std::to_string(roi.x_offset) + " y_offset " +
                        std::to_string(roi.y_offset) + " " + sizeText(roi.width, roi.height)) +
            ") but the image is " + sizeText(image.width, image.height));
  if (!allFinite(info.K) || !allFinite(info.R) || !allFinite(info.P) || !allFinite(info.D))
    throw InputRejected(core::DropReason::kCameraInfo, side + " camera_info contains NaN or Inf");
  if (!(info.P[0] > 0.0) || !(info.P[5] > 0.0))
    throw InputRejected(core::DropReason::kCameraInfo,
                        side + " camera_info is not rectified: P has fx = " +
                            std::to_string(info.P[0]) + ", fy = " + std::to_string(info.P[5]) +
                            " (a calibrated, rectified camera has P with fx, fy > 0)");
}

StereoGeometry StereoConverter::geometry(const sensor_msgs::CameraInfo& left,
                                         const sensor_msgs::CameraInfo& right) {
  // image_geometry's pinhole model of each side (binning and ROI applied to K and P, as
  // stereo_image_proc sees them). Not StereoCameraModel::fromCameraInfo itself: it assert()s
  // (aborts the whole nodelet manager in Debian's build) on different frame_ids, fx, fy or cy,
  // which a misconfigured rig sends; the same checks below reject the frame instead.
  image_geometry::PinholeCameraModel l, r;
  try {
    l.fromCameraInfo(left);
    r.fromCameraInfo(right);
  } catch (const std::exception& e) {
    throw InputRejected(core::DropReason::kCameraInfo,
                        std::string("camera_info pair not usable by image_geometry: ") + e.what());
  }
  const std::string which = "left camera_info (frame_id '" + left.header.frame_id +
                            "') and right camera_info (frame_id '" + right.header.frame_id + "')";
  if (std::abs(l.fx() - r.fx()) > 1e-6 * std::abs(l.fx()))
    throw InputRejected(core::DropReason::kCameraInfo,
                        which + " have different fx in P (" + std::to_string(l.fx()) + " vs " +
                            std::to_string(r.fx()) + ", after binning): not a rectified pair");
  if (std::abs(l.cy() - r.cy()) > 1e-3)
    throw InputRejected(core::DropReason::kCameraInfo,
                        which + " have different cy in P (" + std::to_string(l.cy()) + " vs " +
                            std::to_string(r.cy()) +
                            ", after binning and roi y_offset): rows do not correspond");
  StereoGeometry g;
  g.fx = l.fx();
  g.fy = l.fy();
  g.cx = l.cx();
  g.cy = l.cy();
  g.cx_right = r.cx();
  // P_right[3] = Tx = -fx * T (REP-104): T = -Tx / fx, positive when the right camera is right
  // (StereoCameraModel::baseline()).
  g.baseline = -r.Tx() / r.fx();
  if (!(g.baseline > 0.0))
    throw InputRejected(
        core::DropReason::kCameraInfo,
        "baseline T = -P[3] / P[0] of the right camera_info (frame_id '" + right.header.frame_id +
            "', on right/camera_info) is " + std::to_string(g.baseline) +
            " m (P[3] = " + std::to_string(right.P[3]) +
            "): it must be > 0, with the left camera_info (frame_id '" + left.header.frame_id +
            "', on left/camera_info) the camera on the left. " +
            (g.baseline < 0.0 ? "A positive P[3] usually means left and right are swapped."
                              : "P[3] = 0: no baseline, depth is undefined."));
  return g;
}

DisparityRange StereoConverter::disparityRange(const cv::Size& size, const StereoGeometry& g,
                                               int max_disparity_px, double input_scale) {
  DisparityRange r;
  const double d_max = max_disparity_px / input_scale;  // x_l - x_r, px of the input image
  r.min_disparity = static_cast<float>(-g.cxOffset());
  r.max_disparity = static_cast<float>(d_max - g.cxOffset());
  // The soft-argmin estimate is continuous; 1/16 px as stereo_image_proc, for consumers that
  // divide by it.
  r.delta_d = 1.0f / 16.0f;
  // A pixel at x can only be matched over its whole range when x - d_max >= 0 (x_r inside).
  const int x0 = std::min(size.width, static_cast<int>(std::ceil(d_max)));
  r.valid_window = cv::Rect(x0, 0, size.width - x0, size.height);
  return r;
}

sensor_msgs::ImagePtr StereoConverter::toImage(const cv::Mat& f32, const std_msgs::Header& header) {
  CV_Assert(f32.type() == CV_32FC1);
  auto msg = boost::make_shared<sensor_msgs::Image>();
  msg->header = header;
  msg->height = f32.rows;
  msg->width = f32.cols;
  msg->encoding = enc::TYPE_32FC1;
  msg->is_bigendian = hostIsBigEndian();
  msg->step = f32.cols * sizeof(float);
  msg->data.resize(static_cast<std::size_t>(msg->step) * f32.rows);
  for (int y = 0; y < f32.rows; ++y)
    std::memcpy(&msg->data[static_cast<std::size_t>(y) * msg->step], f32.ptr(y), msg->step);
  return msg;
}

stereo_msgs::DisparityImagePtr StereoConverter::toDisparity(const cv::Mat& disparity,
                                                            const std_msgs::Header& header,
                                                            const StereoGeometry& g,
                                                            const DisparityRange& range) {
  CV_Assert(disparity.type() == CV_32FC1);
  cv::Mat d = disparity - g.cxOffset();
  const float invalid = range.invalidValue();
  for (int y = 0; y < d.rows; ++y) {
    float* p = d.ptr<float>(y);
    for (int x = 0; x < d.cols; ++x)
      if (!std::isfinite(p[x])) p[x] = invalid;
  }
  auto msg = boost::make_shared<stereo_msgs::DisparityImage>();
  msg->header = header;
  msg->image = *toImage(d, header);
  msg->f = static_cast<float>(g.fx);
  msg->T = static_cast<float>(g.baseline);
  msg->min_disparity = range.min_disparity;
  msg->max_disparity = range.max_disparity;
  msg->delta_d = range.delta_d;
  msg->valid_window.x_offset = range.valid_window.x;
  msg->valid_window.y_offset = range.valid_window.y;
  msg->valid_window.width = range.valid_window.width;
  msg->valid_window.height = range.valid_window.height;
  return msg;
}

namespace {
cv::Mat disparityView(const stereo_msgs::DisparityImage& d) {
  return cv::Mat(static_cast<int>(d.image.height), static_cast<int>(d.image.width), CV_32FC1,
                 const_cast<std::uint8_t*>(d.image.data.data()), d.image.step);
}
}  // namespace

stereo_msgs::DisparityImagePtr StereoConverter::confident(
    const stereo_msgs::DisparityImage& disparity, const cv::Mat& variance, double max_sigma,
    const DisparityRange& range) {
  auto msg = boost::make_shared<stereo_msgs::DisparityImage>(disparity);
  cv::Mat d = disparityView(*msg);
  CV_Assert(variance.type() == CV_32FC1 && variance.size() == d.size());
  const float max_var = static_cast<float>(max_sigma * max_sigma);
  const float invalid = range.invalidValue();
  for (int y = 0; y < d.rows; ++y) {
    float* p = d.ptr<float>(y);
    const float* v = variance.ptr<float>(y);
    for (int x = 0; x < d.cols; ++x)
      if (!(v[x] <= max_var)) p[x] = invalid;  // NaN variance counts as not confident
  }
  return msg;
}

sensor_msgs::PointCloud2Ptr StereoConverter::toPointCloud(
    const stereo_msgs::DisparityImage& disparity, const cv::Mat& variance, const cv::Mat& left,
    const StereoGeometry& g, const DisparityRange& range) {
  const cv::Mat d = disparityView(disparity);
  CV_Assert(variance.type() == CV_32FC1 && variance.size() == d.size() && left.size() == d.size());
  auto cloud = boost::make_shared<sensor_msgs::PointCloud2>();
  cloud->header = disparity.header;
  cloud->height = d.rows;
  cloud->width = d.cols;
  cloud->is_dense = false;
  cloud->is_bigendian = hostIsBigEndian();
  sensor_msgs::PointCloud2Modifier mod(*cloud);
  mod.setPointCloud2Fields(
      6, "x", 1, sensor_msgs::PointField::FLOAT32, "y", 1, sensor_msgs::PointField::FLOAT32, "z", 1,
      sensor_msgs::PointField::FLOAT32, "rgb", 1, sensor_msgs::PointField::FLOAT32, "sigma_d", 1,
      sensor_msgs::PointField::FLOAT32, "sigma_z", 1, sensor_msgs::PointField::FLOAT32);
  const float nan = std::numeric_limits<float>::quiet_NaN();
  const double ft = g.fx * g.baseline;
  float* out = reinterpret_cast<float*>(cloud->data.data());
  const int stride = static_cast<int>(cloud->point_step / sizeof(float));
  for (int y = 0; y < d.rows; ++y) {
    const float* dp = d.ptr<float>(y);
    const float* vp = variance.ptr<float>(y);
    const std::uint8_t* lp = left.ptr<std::uint8_t>(y);
    for (int x = 0; x < d.cols; ++x, out += stride) {
      std::uint8_t b, gr, r;
      if (left.channels() == 1) {
        b = gr = r = lp[x];
      } else {
        const std::uint8_t* px = lp + x * left.channels();
        b = px[0];
        gr = px[1];
        r = px[2];
      }
      const std::uint32_t rgb = (std::uint32_t(r) << 16) | (std::uint32_t(gr) << 8) | b;
      std::memcpy(&out[3], &rgb, sizeof(float));
      const float disp = dp[x];
      if (!isValid(disp, x, y, range)) {
        out[0] = out[1] = out[2] = out[4] = out[5] = nan;
        continue;
      }
      // d = fT / Z; image_geometry's projection with the principal point of the left camera.
      const double z = ft / disp;
      out[0] = static_cast<float>((x - g.cx) * z / g.fx);
      out[1] = static_cast<float>((y - g.cy) * z / g.fy);
      out[2] = static_cast<float>(z);
      const double sigma_d = std::sqrt(std::max(0.0f, vp[x]));
      out[4] = static_cast<float>(sigma_d);
      // First-order propagation: |dZ/dd| = fT / d^2 = Z^2 / (fT).
      out[5] = static_cast<float>(z * z / std::abs(ft) * sigma_d);
    }
  }
  return cloud;
}

void StereoConverter::toDepth(const stereo_msgs::DisparityImage& disparity, const cv::Mat& variance,
                              const DisparityRange& range, double max_sigma, cv::Mat& depth,
                              cv::Mat& depth_variance) {
  const cv::Mat d = disparityView(disparity);
  CV_Assert(variance.type() == CV_32FC1 && variance.size() == d.size());
  const double ft = static_cast<double>(disparity.f) * disparity.T;
  const float nan = std::numeric_limits<float>::quiet_NaN();
  const double max_var =
      max_sigma > 0.0 ? max_sigma * max_sigma : std::numeric_limits<double>::infinity();
  depth.create(d.size(), CV_32FC1);
  depth_variance.create(d.size(), CV_32FC1);
  for (int y = 0; y < d.rows; ++y) {
    const float* dp = d.ptr<float>(y);
    const float* vp = variance.ptr<float>(y);
    float* zp = depth.ptr<float>(y);
    float* zv = depth_variance.ptr<float>(y);
    for (int x = 0; x < d.cols; ++x) {
      const double var_d = vp[x];
      if (!isValid(dp[x], x, y, range) || !(ft > 0.0) || !(var_d <= max_var)) {
        zp[x] = zv[x] = nan;
        continue;
      }
      const double z = ft / dp[x];
      const double dz_dd = z * z / ft;  // |dZ/dd| = fT / d^2 = Z^2 / (fT), m per px
      zp[x] = static_cast<float>(z);
      zv[x] = static_cast<float>(dz_dd * dz_dd * std::max(0.0, var_d));
    }
  }
}

void StereoConverter::autoRange(const cv::Mat& values, const cv::Mat& valid, double& lo,
                                double& hi) {
  lo = std::numeric_limits<double>::infinity();
  hi = -lo;
  for (int y = 0; y < values.rows; ++y) {
    const float* v = values.ptr<float>(y);
    const std::uint8_t* m = valid.empty() ? nullptr : valid.ptr<std::uint8_t>(y);
    for (int x = 0; x < values.cols; ++x) {
      if ((m && !m[x]) || !std::isfinite(v[x])) continue;
      lo = std::min(lo, static_cast<double>(v[x]));
      hi = std::max(hi, static_cast<double>(v[x]));
    }
  }
  if (!std::isfinite(lo)) lo = hi = 0.0;
  if (!(hi > lo)) hi = lo + 1.0;
}

sensor_msgs::ImagePtr StereoConverter::colorize(const cv::Mat& values, double lo, double hi,
                                                const cv::Mat& valid, int colormap,
                                                const std_msgs::Header& header) {
  CV_Assert(values.type() == CV_32FC1 && hi > lo);
  cv::Mat u8;
  values.convertTo(u8, CV_8U, 255.0 / (hi - lo), -lo * 255.0 / (hi - lo));  // saturates
  cv::Mat bgr;
  cv::applyColorMap(u8, bgr, colormap);
  for (int y = 0; y < values.rows; ++y) {
    const float* v = values.ptr<float>(y);
    const std::uint8_t* m = valid.empty() ? nullptr : valid.ptr<std::uint8_t>(y);
    cv::Vec3b* o = bgr.ptr<cv::Vec3b>(y);
    for (int x = 0; x < values.cols; ++x)
      if ((m && !m[x]) || !std::isfinite(v[x])) o[x] = cv::Vec3b(0, 0, 0);
  }
  auto msg = boost::make_shared<sensor_msgs::Image>();
  msg->header = header;
  msg->height = bgr.rows;
  msg->width = bgr.cols;
  msg->encoding = enc::BGR8;
  msg->is_bigendian = false;
  msg->step = bgr.cols * 3;
  msg->data.resize(static_cast<std::size_t>(msg->step) * bgr.rows);
  for (int y = 0; y < bgr.rows; ++y)
    std::memcpy(&msg->data[static_cast<std::size_t>(y) * msg->step], bgr.ptr(y), msg->step);
  return msg;
}

}  // namespace bayes_stereo
