#include "bayes_stereo/node_options.hpp"

#include <ros/console.h>
#include <ros/node_handle.h>
#include <ros/package.h>
#include <xmlrpcpp/XmlRpcValue.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <set>
#include <sstream>

#include "bayes_stereo/runtime/error.hpp"
#include "bayes_stereo/runtime/stereo_model.hpp"

namespace bayes_stereo {

namespace {

std::string num(double v) {
  std::ostringstream s;
  s << v;
  return s.str();
}

void require(bool ok, const std::string& field, const std::string& value, const char* rule) {
  if (!ok) throw core::ConfigError("parameter ~" + field + " = " + value + ": " + rule);
}

// A relative topic name: [A-Za-z][A-Za-z0-9_]* segments joined by single '/'.
bool validImageTopic(const std::string& t) {
  if (t.empty() || t.size() > 256) return false;
  bool segment_start = true;
  for (char c : t) {
    const bool alpha = (c >= 'A' && c <= 'Z') || (c >= 'a' && c <= 'z');
    const bool digit = c >= '0' && c <= '9';
    if (c == '/') {
      if (segment_start) return false;  // leading '/' or "//"
      segment_start = true;
    } else if (segment_start ? alpha : (alpha || digit || c == '_')) {
      segment_start = false;
    } else {
      return false;
    }
  }
  return !segment_start;  // no trailing '/'
}

}  // namespace

void RuntimeOptions::validate() const {
  require(num_samples >= 1 && num_samples <= 1024, "num_samples", std::to_string(num_samples),
          "must be in [1, 1024]");
  require(uncertainty_mode == "mc" || uncertainty_mode == "propagation", "uncertainty_mode",
          uncertainty_mode, "must be mc or propagation");
  require(std::isfinite(max_sigma) && max_sigma > 0.0, "max_sigma", num(max_sigma),
          "must be > 0 px");
  require(std::isfinite(viz_disparity_min) && viz_disparity_min >= 0.0, "viz_disparity_min",
          num(viz_disparity_min), "must be >= 0 px");
  require(std::isfinite(viz_disparity_max) &&
              (viz_disparity_max == 0.0 || viz_disparity_max > viz_disparity_min),
          "viz_disparity_max", num(viz_disparity_max),
          "must be 0 (the model's range) or > viz_disparity_min");
  require(std::isfinite(viz_aleatoric_std_max) && viz_aleatoric_std_max > 0.0,
          "viz_aleatoric_std_max", num(viz_aleatoric_std_max), "must be > 0 px");
  require(std::isfinite(viz_epistemic_std_max) && viz_epistemic_std_max > 0.0,
          "viz_epistemic_std_max", num(viz_epistemic_std_max), "must be > 0 px");
}

bool RuntimeOptions::operator==(const RuntimeOptions& o) const {
  return num_samples == o.num_samples && max_sigma == o.max_sigma &&
         viz_auto_range == o.viz_auto_range && viz_disparity_min == o.viz_disparity_min &&
         viz_disparity_max == o.viz_disparity_max &&
         viz_aleatoric_std_max == o.viz_aleatoric_std_max &&
         viz_epistemic_std_max == o.viz_epistemic_std_max && uncertainty_mode == o.uncertainty_mode;
}

void NodeOptions::validate() const {
  require(!model.empty(), "model", "''", "must name a checkpoint or random:<variant>:<preset>");
  require(num_workers >= 1 && num_workers <= 64, "num_workers", std::to_string(num_workers),
          "must be in [1, 64]");
  require(threads_per_worker >= 1 && threads_per_worker <= 64, "threads_per_worker",
          std::to_string(threads_per_worker), "must be in [1, 64]");
  require(frames_in_flight >= 1 && frames_in_flight <= 8, "frames_in_flight",
          std::to_string(frames_in_flight), "must be in [1, 8]");
  require(seed >= 0, "seed", std::to_string(seed), "must be >= 0");
  require(hints == "sgbm" || hints == "none", "hints", "'" + hints + "'", "must be sgbm or none");
  require(mc_sampling == "independent" || mc_sampling == "antithetic", "mc_sampling",
          "'" + mc_sampling + "'", "must be independent or antithetic");
  require(validImageTopic(image_topic), "image_topic", "'" + image_topic + "'",
          "must be auto or a relative topic name such as image_rect_color");
  require(queue_size >= 1 && queue_size <= 1000, "queue_size", std::to_string(queue_size),
          "must be in [1, 1000]");
  require(publish_queue_size >= 1 && publish_queue_size <= 1000, "publish_queue_size",
          std::to_string(publish_queue_size), "must be in [1, 1000]");
  require(std::isfinite(max_stamp_skew) && max_stamp_skew >= 0.0, "max_stamp_skew",
          num(max_stamp_skew), "must be >= 0 s (0 = no limit)");
  require(max_pending >= 1 && max_pending <= 100, "max_pending", std::to_string(max_pending),
          "must be in [1, 100]");
  require(std::isfinite(input_scale) && input_scale > 0.0 && input_scale <= 1.0, "input_scale",
          num(input_scale), "must be in (0, 1]");
  require(max_input_pixels == 0 || max_input_pixels >= 1024, "max_input_pixels",
          std::to_string(max_input_pixels), "must be 0 (no budget) or >= 1024 px");
  require(upsampling == "joint_bilateral" || upsampling == "bilinear", "upsampling",
          "'" + upsampling + "'", "must be joint_bilateral or bilinear");
  require(softargmin_window >= -1 && softargmin_window <= core::kMaxSoftArgminWindow,
          "softargmin_window", std::to_string(softargmin_window),
          "must be -1 (the checkpoint's), 0 (off) or up to 1024 head levels");
  require(std::isfinite(fusion_measurement_variance) && fusion_measurement_variance > 0.0 &&
              fusion_measurement_variance <= 100.0,
          "fusion_measurement_variance", num(fusion_measurement_variance),
          "must be in (0, 100] px^2");
  require(adaptation_period >= 1 && adaptation_period <= 1'000'000, "adaptation_period",
          std::to_string(adaptation_period), "must be in [1, 1000000] frames per step");
  require(adapted_model_path.size() <= 4096, "adapted_model_path", "(a long path)",
          "must be at most 4096 characters");
  require(std::isfinite(diagnostic_period) && diagnostic_period > 0.0, "diagnostic_period",
          num(diagnostic_period), "must be > 0 s");
  require(std::isfinite(error_throttle) && error_throttle >= 0.0, "error_throttle",
          num(error_throttle), "must be >= 0 s");
  runtime.validate();
  samplerOptions().validate();
}

core::SamplerOptions NodeOptions::samplerOptions() const {
  core::SamplerOptions s;
  s.num_samples = runtime.num_samples;
  s.uncertainty_mode = core::parseUncertaintyMode(runtime.uncertainty_mode);
  s.num_workers = num_workers;
  s.threads_per_worker = threads_per_worker;
  s.seed = static_cast<std::uint64_t>(seed);
  s.antithetic = mc_sampling == "antithetic";
  s.input_scale = input_scale;
  s.upsampling = core::parseUpsampleMethod(upsampling);
  s.sgbm_fusion.enabled = sgbm_fusion;
  s.sgbm_fusion.measurement_variance = fusion_measurement_variance;
  return s;
}

std::string NodeOptions::imageTopicFor(bool colour_advertised) const {
  if (image_topic != "auto") return image_topic;
  return colour_advertised ? "image_rect_color" : "image_rect";
}

double NodeOptions::scaleFor(int width, int height) const {
  return core::budgetScale(width, height, input_scale, max_input_pixels);
}

cv::Size NodeOptions::networkSize(int width, int height) const {
  return core::scaledSize({width, height}, scaleFor(width, height));
}

double NodeOptions::expectedFrameMs(const cv::Size& net, int samples, int workers) {
  const int rounds = (std::max(1, samples) + std::max(1, workers) - 1) / std::max(1, workers);
  return rounds * kMsPerMegapixelForward * net.area() / 1e6;
}

namespace {

const char* typeName(XmlRpc::XmlRpcValue::Type t) {
  switch (t) {
    case XmlRpc::XmlRpcValue::TypeBoolean:
      return "bool";
    case XmlRpc::XmlRpcValue::TypeInt:
      return "int";
    case XmlRpc::XmlRpcValue::TypeDouble:
      return "double";
    case XmlRpc::XmlRpcValue::TypeString:
      return "string";
    case XmlRpc::XmlRpcValue::TypeArray:
      return "list";
    case XmlRpc::XmlRpcValue::TypeStruct:
      return "dict";
    default:
      return "other";
  }
}

// Reads typed values out of the private namespace's parameters, fetched once as a struct.
class Reader {
 public:
  Reader(const XmlRpc::XmlRpcValue& params, const std::string& ns) : params_(params), ns_(ns) {}

  template <typename T>
  void read(const std::string& name, T& value) {
    known_.insert(name);
    if (params_.getType() != XmlRpc::XmlRpcValue::TypeStruct || !params_.hasMember(name)) return;
    // operator[] of a const XmlRpcValue is not const-correct in xmlrpcpp: copy the member.
    XmlRpc::XmlRpcValue v = const_cast<XmlRpc::XmlRpcValue&>(params_)[name];
    using Type = XmlRpc::XmlRpcValue::Type;
    const Type t = v.getType();
    if constexpr (std::is_same_v<T, bool>) {
      if (t != Type::TypeBoolean) fail(name, t, "bool");
      value = static_cast<bool>(v);
    } else if constexpr (std::is_same_v<T, int>) {
      if (t != Type::TypeInt) fail(name, t, "int");
      value = static_cast<int>(v);
    } else if constexpr (std::is_same_v<T, double>) {
      // An integer written for a double (max_sigma: 3) is exact; accept it.
      if (t == Type::TypeInt)
        value = static_cast<int>(v);
      else if (t == Type::TypeDouble)
        value = static_cast<double>(v);
      else
        fail(name, t, "double");
    } else {
      if (t != Type::TypeString) fail(name, t, "string");
      value = static_cast<std::string>(v);
    }
  }

  /// Names in the namespace that nobody reads (typos, stale launch files).
  std::vector<std::string> unknown() const {
    // Written by image_transport, dynamic_reconfigure and nodelet themselves.
    static const std::set<std::string> others = {"image_transport", "num_worker_threads"};
    std::vector<std::string> out;
    if (params_.getType() != XmlRpc::XmlRpcValue::TypeStruct) return out;
    auto& all = const_cast<XmlRpc::XmlRpcValue&>(params_);
    for (auto it = all.begin(); it != all.end(); ++it)
      if (!known_.count(it->first) && !others.count(it->first) &&
          it->second.getType() != XmlRpc::XmlRpcValue::TypeStruct)
        out.push_back(it->first);
    return out;
  }

 private:
  [[noreturn]] void fail(const std::string& name, XmlRpc::XmlRpcValue::Type t, const char* want) {
    throw core::ConfigError("parameter " + ns_ + "/" + name + " has type " + typeName(t) +
                            ", expected " + want);
  }
  const XmlRpc::XmlRpcValue& params_;
  const std::string ns_;
  std::set<std::string> known_;
};

}  // namespace

NodeOptions nodeOptionsFromParams(const XmlRpc::XmlRpcValue& params, const std::string& ns,
                                  std::vector<std::string>* unknown) {
  NodeOptions o;
  Reader r(params, ns);
  r.read("model", o.model);
  r.read("num_samples", o.runtime.num_samples);
  r.read("uncertainty_mode", o.runtime.uncertainty_mode);
  r.read("num_workers", o.num_workers);
  r.read("threads_per_worker", o.threads_per_worker);
  r.read("frames_in_flight", o.frames_in_flight);
  r.read("seed", o.seed);
  r.read("hints", o.hints);
  r.read("mc_sampling", o.mc_sampling);
  r.read("bf16_3d", o.bf16_3d);
  r.read("approximate_sync", o.approximate_sync);
  r.read("image_topic", o.image_topic);
  r.read("queue_size", o.queue_size);
  r.read("publish_queue_size", o.publish_queue_size);
  r.read("max_stamp_skew", o.max_stamp_skew);
  r.read("max_pending", o.max_pending);
  r.read("input_scale", o.input_scale);
  r.read("max_input_pixels", o.max_input_pixels);
  r.read("upsampling", o.upsampling);
  r.read("softargmin_window", o.softargmin_window);
  r.read("sgbm_fusion", o.sgbm_fusion);
  r.read("fusion_measurement_variance", o.fusion_measurement_variance);
  r.read("online_adaptation", o.online_adaptation);
  r.read("adaptation_period", o.adaptation_period);
  r.read("adapted_model_path", o.adapted_model_path);
  r.read("diagnostic_period", o.diagnostic_period);
  r.read("error_throttle", o.error_throttle);
  r.read("max_sigma", o.runtime.max_sigma);
  r.read("viz_auto_range", o.runtime.viz_auto_range);
  r.read("viz_disparity_min", o.runtime.viz_disparity_min);
  r.read("viz_disparity_max", o.runtime.viz_disparity_max);
  r.read("viz_aleatoric_std_max", o.runtime.viz_aleatoric_std_max);
  r.read("viz_epistemic_std_max", o.runtime.viz_epistemic_std_max);
  r.read("process_wide_cpu_settings", o.process_wide_cpu_settings);
  if (unknown) *unknown = r.unknown();
  return o;
}

NodeOptions loadNodeOptions(const ros::NodeHandle& nh) {
  XmlRpc::XmlRpcValue params;  // an empty namespace has no struct: every default stays
  if (!nh.getParam("", params)) params = XmlRpc::XmlRpcValue();
  std::vector<std::string> unknown;
  NodeOptions o = nodeOptionsFromParams(params, nh.getNamespace(), &unknown);
  // Logged before validate() can throw: a typo shows beside the fatal message it may explain.
  for (const auto& name : unknown)
    ROS_WARN("bayes_stereo: unknown parameter %s (ignored; a typo?)", nh.resolveName(name).c_str());
  o.validate();
  return o;
}

std::string resolveModelSpec(const std::string& model) {
  if (model.rfind("random:", 0) == 0 || model.empty() || model[0] == '/') return model;
  const std::string pkg = ros::package::getPath("bayes_stereo");
  if (pkg.empty()) return model;  // not in a ROS environment: relative to the working directory
  return pkg + "/" + model;
}

namespace {

// printf into a string of whatever length the line needs.
template <typename... Args>
std::string format(const char* f, Args... args) {
  const int n = std::snprintf(nullptr, 0, f, args...);
  if (n <= 0) return std::string();
  std::string out(static_cast<std::size_t>(n), '\0');
  std::snprintf(out.data(), out.size() + 1, f, args...);
  return out;
}

/// A frame's ms at a network of `px` pixels for one camera size: the warm-up model's frame
/// without its fusion part, scaled to the timed frame without the fusion, plus the fusion's part
/// as timed, its SGBM levels (the network's range over the scale) growing as 1 / scale.
class FusedFrameTime {
 public:
  FusedFrameTime(const core::FrameTimeModel& m, const cv::Size& input, const cv::Size& net, int t,
                 int w, const FrameSizeTiming& timed)
      : m_(m), input_(input), net_px_(net.area()), t_(t), w_(w), fusion_ms_(timed.fusion_ms) {
    const double rest_model = rest(net_px_);
    rest_k_ = rest_model > 0.0 ? std::max(1.0, timed.own_ms - fusion_ms_) / rest_model : 1.0;
  }
  double ms(double px) const {
    const bool native = px >= input_.area();
    const double fusion = native ? (m_.fusion_free_at_scale_1 ? 0.0 : fusion_ms_)
                                 : fusion_ms_ * std::sqrt(net_px_ / px);
    return rest_k_ * rest(px) + fusion;
  }
  /// The most pixels (at most the input's) whose frame takes at most `ms`; 0: none from 1,000.
  double largestPixelsWithin(double target_ms) const {
    for (double px = input_.area(); px >= 1000.0; px *= 0.98)
      if (ms(px) <= target_ms) return std::floor(px);
    return 0.0;
  }

 private:
  double rest(double px) const {
    const cv::Size n = core::scaledSize(input_, std::min(1.0, std::sqrt(px / input_.area())));
    return m_.predict(n, input_, t_, w_) - m_.fusionMs(n.area(), input_);
  }
  const core::FrameTimeModel& m_;
  cv::Size input_;
  double net_px_;
  int t_, w_;
  double fusion_ms_, rest_k_ = 1.0;
};

}  // namespace

FrameSizeTiming startupTiming(const core::PrimedTimes& primed, double frame_ms) {
  FrameSizeTiming t;
  if (primed.own_ms <= 0.0) return t;  // not primed: the warm-up model's figures
  t.own_ms = (primed.own_ms + frame_ms) / 2.0;
  t.other_ms = primed.other_ms;
  if (primed.without_fusion_ms > 0.0)
    t.fusion_ms = std::max(0.0, t.own_ms - primed.without_fusion_ms);
  return t;
}

std::vector<std::string> frameSizeLog(const NodeOptions& options, const RuntimeOptions& rt,
                                      const cv::Size& input, double scale,
                                      const WarmTimings& warm_timings,
                                      const FrameSizeTiming& timed) {
  const cv::Size net = options.networkSize(input.width, input.height);
  const bool propagation =
      core::parseUncertaintyMode(rt.uncertainty_mode) == core::UncertaintyMode::kPropagation;
  const auto& warm = propagation ? warm_timings.propagation : warm_timings.mc;
  const int t = rt.num_samples, w = options.num_workers;
  const double modelled =
      warm ? warm->predict(net, input, t, w) : NodeOptions::expectedFrameMs(net, t, w);
  std::string how = timed.own_ms > 0.0 ? "timed on this frame at its own size"
                    : warm             ? "from this machine's warm-up frames"
                           : "no warm-up timing: the 2-core reference machine's constant";
  if (timed.own_ms > 0.0 && timed.other_ms > 0.0)
    how += format("; %s mode: %.0f ms", propagation ? "mc" : "propagation", timed.other_ms);
  const double expected = timed.own_ms > 0.0 ? timed.own_ms : modelled;
  std::vector<std::string> lines{
      format("input %dx%d -> network %dx%d (scale %.3f; input_scale %g, max_input_pixels %d), %s "
             "mode, T = %d, %d worker(s): expected ~%.0f ms per frame (%s)",
             input.width, input.height, net.width, net.height, scale, options.input_scale,
             options.max_input_pixels, rt.uncertainty_mode.c_str(), t, w, expected, how.c_str())};
  if (!warm || expected <= 100.0) return lines;
  // The model's times are this machine's warm-up; where this size was timed, its error here
  // (modelled / timed) carries to the budgets.
  const double k = timed.own_ms > 0.0 && modelled > 0.0 ? modelled / timed.own_ms : 1.0;
  std::string note = timed.own_ms > 0.0
                         ? format(", which said %.0f ms here, scaled to the timed frame", modelled)
                         : std::string();
  double px10 = warm->networkPixelsFor(100.0 * k, input, t, w);
  double px5 = warm->networkPixelsFor(200.0 * k, input, t, w);
  if (timed.own_ms > 0.0 && timed.fusion_ms >= 0.0) {
    note = format(
        ", which said %.0f ms here, scaled to the timed frame without the fusion; the "
        "fusion as timed here, %.0f ms, over the scale",
        modelled, timed.fusion_ms);
    const FusedFrameTime f(*warm, input, net, t, w, timed);
    px10 = f.largestPixelsWithin(100.0);
    px5 = f.largestPixelsWithin(200.0);
  }
  if (px5 > 0.0) {
    const std::string ten = px10 > 0.0 ? format("max_input_pixels <= %.0f holds 10 Hz", px10)
                                       : std::string("none holds 10 Hz");
    lines.push_back(format(
        "%dx%d on this machine: %s, max_input_pixels <= %.0f holds 5 Hz (%s mode, T = %d; the "
        "warm-up model%s)",
        input.width, input.height, ten.c_str(), px5, rt.uncertainty_mode.c_str(), t, note.c_str()));
  } else {
    // No budget does. With the fusion, its SGBM searches more levels as the network shrinks
    // (its range is the network's over the scale): its part grows as the rest falls.
    const double fusion =
        timed.fusion_ms >= 0.0 ? timed.fusion_ms : warm->fusionMs(net.area(), input) / k;
    const std::string why =
        fusion > 0.0
            ? format(" (the SGBM fusion ~%.0f ms of it at this budget, more at smaller ones)",
                     fusion)
            : std::string();
    lines.push_back(format(
        "%dx%d on this machine: no max_input_pixels holds 5 Hz in %s mode, T = %d, by the "
        "warm-up model%s%s; %s",
        input.width, input.height, rt.uncertainty_mode.c_str(), t, note.c_str(), why.c_str(),
        propagation ? "sgbm_fusion: false runs faster"
                    : "sgbm_fusion: false, a lower num_samples or uncertainty_mode: propagation "
                      "run faster"));
  }
  return lines;
}

}  // namespace bayes_stereo
