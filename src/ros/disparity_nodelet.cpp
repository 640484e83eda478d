#include "bayes_stereo/disparity_nodelet.hpp"

#include <bayes_stereo/DisparityUncertainty.h>
#include <sensor_msgs/PointCloud2.h>
#include <stereo_msgs/DisparityImage.h>
#include <unistd.h>

#include <boost/bind/bind.hpp>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <opencv2/imgproc.hpp>
#include <pluginlib/class_list_macros.hpp>
#include <utility>

namespace bayes_stereo {

namespace {

double msSince(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
}

double residentMiB() {
  std::ifstream statm("/proc/self/statm");
  long pages = 0, resident = 0;
  if (!(statm >> pages >> resident)) return 0.0;
  return resident * static_cast<double>(sysconf(_SC_PAGESIZE)) / (1024.0 * 1024.0);
}

RuntimeOptions fromConfig(const BayesStereoConfig& c) {
  RuntimeOptions r;
  r.num_samples = c.num_samples;
  r.uncertainty_mode = c.uncertainty_mode;
  r.max_sigma = c.max_sigma;
  r.viz_auto_range = c.viz_auto_range;
  r.viz_disparity_min = c.viz_disparity_min;
  r.viz_disparity_max = c.viz_disparity_max;
  r.viz_aleatoric_std_max = c.viz_aleatoric_std_max;
  r.viz_epistemic_std_max = c.viz_epistemic_std_max;
  return r;
}

void toConfig(const RuntimeOptions& r, BayesStereoConfig& c) {
  c.num_samples = r.num_samples;
  c.uncertainty_mode = r.uncertainty_mode;
  c.max_sigma = r.max_sigma;
  c.viz_auto_range = r.viz_auto_range;
  c.viz_disparity_min = r.viz_disparity_min;
  c.viz_disparity_max = r.viz_disparity_max;
  c.viz_aleatoric_std_max = r.viz_aleatoric_std_max;
  c.viz_epistemic_std_max = r.viz_epistemic_std_max;
}

}  // namespace

DisparityNodelet::DisparityNodelet() = default;

DisparityNodelet::~DisparityNodelet() {
  {
    std::lock_guard<std::mutex> lock(connect_mutex_);
    sub_l_image_.unsubscribe();
    sub_l_info_.unsubscribe();
    sub_r_image_.unsubscribe();
    sub_r_info_.unsubscribe();
    subscribed_ = false;
  }
  diagnostic_timer_.stop();
  if (queue_) {
    for (size_t i = 0, n = queue_->close().size(); i < n; ++i)
      counters_.dropped(DropReason::kShutdown);
  }
  if (worker_.joinable()) worker_.join();
  if (model_) {
    // The summary must survive Ctrl-C: after ros::shutdown() rosconsole no longer prints.
    std::lock_guard<std::mutex> lock(stats_mutex_);
    const double n = total_.frames ? static_cast<double>(total_.frames) : 1.0;
    char line[640];
    std::snprintf(line, sizeof(line),
                  "bayes_stereo: %s; latency arrival->publish (wall clock) mean %.1f ms, max %.1f "
                  "ms; stamp->publish mean %.1f ms, max %.1f ms; inference mean %.1f ms",
                  counters_.snapshot().toString().c_str(), total_.arrival_sum_ms / n,
                  total_.arrival_max_ms, total_.latency_sum_ms / n, total_.latency_max_ms,
                  total_.inference_sum_ms / n);
    if (ros::isShuttingDown() || !ros::ok())
      std::fprintf(stderr, "[ INFO] %s: %s\n", getName().c_str(), line);  // rosconsole is gone
    else
      NODELET_INFO("%s", line);
  }
}

void DisparityNodelet::onInit() {
  try {
    init();
  } catch (const std::exception& e) {
    // No subscription was made; nodelet::Loader::load() reports the failure, and
    // bayes_stereo_node exits non-zero.
    NODELET_FATAL("bayes_stereo: cannot start: %s", e.what());
    throw;
  }
}

void DisparityNodelet::init() {
  ros::NodeHandle& nh = getNodeHandle();
  ros::NodeHandle& pnh = getPrivateNodeHandle();
  options_ = loadNodeOptions(pnh);
  runtime_ = options_.runtime;

  // Process-wide allocator/BLAS settings (core::configureCpuRuntime) only on opt-in: in a
  // manager shared with other nodelets they would change those too. bayes_stereo_node, which
  // owns its process, sets them itself (DEVELOPERS.md has the cost of going without).
  bool process_wide = false;
  pnh.param("process_wide_cpu_settings", process_wide, false);
  if (process_wide) core::configureCpuRuntime();
  const std::string spec = resolveModelSpec(options_.model);
  model_ = core::StereoModel::load(spec);
  model_->setHintSource(core::parseHintSource(options_.hints));
  // A model that cannot run is refused now, not on the first frame.
  core::warmUpModel(*model_);
  model_name_ = model_->meta().name.empty() ? spec : model_->meta().name;
  if (model_->meta().random_weights)
    NODELET_WARN(
        "bayes_stereo: model '%s' has UNTRAINED random weights: its output is not a depth "
        "estimate",
        model_name_.c_str());
  NODELET_INFO(
      "bayes_stereo: model '%s' (%s, D = %d px), T = %d, %d worker(s) x %d thread(s), "
      "max_pending %d, %s sync, pixel budget max_input_pixels %d (input_scale %g)",
      model_name_.c_str(), core::variantName(model_->options().variant).c_str(),
      model_->options().max_disparity, runtime_.num_samples, options_.num_workers,
      options_.threads_per_worker, options_.max_pending,
      options_.approximate_sync ? "approximate" : "exact", options_.max_input_pixels,
      options_.input_scale);

  queue_ = std::make_unique<BoundedQueue<Frame>>(options_.max_pending);

  // Dynamic reconfigure starts from the validated parameters, not the .cfg defaults.
  reconfigure_ =
      std::make_shared<dynamic_reconfigure::Server<BayesStereoConfig>>(reconfigure_mutex_, pnh);
  BayesStereoConfig config;
  reconfigure_->getConfigDefault(config);
  toConfig(runtime_, config);
  reconfigure_->updateConfig(config);
  reconfigure_->setCallback(boost::bind(&DisparityNodelet::configCb, this, boost::placeholders::_1,
                                        boost::placeholders::_2));

  updater_ = std::make_shared<diagnostic_updater::Updater>(nh, pnh, getName());
  updater_->setHardwareID("bayes_stereo");
  updater_->add("disparity", this, &DisparityNodelet::diagnose);
  last_diagnose_ = Clock::now();
  // Wall clock: diagnostics keep flowing while a bag is paused under use_sim_time.
  diagnostic_timer_ = nh.createWallTimer(
      ros::WallDuration(options_.diagnostic_period), [this](const ros::WallTimerEvent&) {
        try {
          updater_->force_update();
        } catch (const std::exception& e) {
          NODELET_ERROR_THROTTLE(10, "diagnostics: %s", e.what());
        }
      });

  it_ = std::make_shared<image_transport::ImageTransport>(nh);
  const int q = options_.queue_size;
  if (options_.approximate_sync) {
    approximate_sync_ = std::make_shared<message_filters::Synchronizer<ApproximatePolicy>>(
        ApproximatePolicy(q), sub_l_image_, sub_l_info_, sub_r_image_, sub_r_info_);
    approximate_sync_->registerCallback(
        boost::bind(&DisparityNodelet::imageCb, this, boost::placeholders::_1,
                    boost::placeholders::_2, boost::placeholders::_3, boost::placeholders::_4));
  } else {
    exact_sync_ = std::make_shared<message_filters::Synchronizer<ExactPolicy>>(
        ExactPolicy(q), sub_l_image_, sub_l_info_, sub_r_image_, sub_r_info_);
    exact_sync_->registerCallback(boost::bind(&DisparityNodelet::imageCb, this,
                                              boost::placeholders::_1, boost::placeholders::_2,
                                              boost::placeholders::_3, boost::placeholders::_4));
    exact_sync_->registerDropCallback(
        boost::bind(&DisparityNodelet::dropCb, this, boost::placeholders::_1,
                    boost::placeholders::_2, boost::placeholders::_3, boost::placeholders::_4));
  }

  worker_ = std::thread(&DisparityNodelet::workerLoop, this);

  // Hold connect_mutex_ while advertising so connectCb never sees half-created publishers.
  std::lock_guard<std::mutex> lock(connect_mutex_);
  ros::SubscriberStatusCallback cb = boost::bind(&DisparityNodelet::connectCb, this);
  image_transport::SubscriberStatusCallback icb = boost::bind(&DisparityNodelet::connectCb, this);
  pub_disparity_ = nh.advertise<stereo_msgs::DisparityImage>("disparity", 2, cb, cb);
  pub_confident_ = nh.advertise<stereo_msgs::DisparityImage>("disparity_confident", 2, cb, cb);
  pub_bundle_ = nh.advertise<DisparityUncertainty>("disparity_uncertainty", 2, cb, cb);
  pub_points_ = nh.advertise<sensor_msgs::PointCloud2>("points2", 2, cb, cb);
  pub_aleatoric_ = it_->advertise("aleatoric_variance", 2, icb, icb);
  pub_epistemic_ = it_->advertise("epistemic_variance", 2, icb, icb);
  pub_variance_ = it_->advertise("variance", 2, icb, icb);
  pub_viz_disparity_ = it_->advertise("viz/disparity", 2, icb, icb);
  pub_viz_aleatoric_ = it_->advertise("viz/aleatoric_std", 2, icb, icb);
  pub_viz_epistemic_ = it_->advertise("viz/epistemic_std", 2, icb, icb);
  pub_viz_overview_ = it_->advertise("viz/overview", 2, icb, icb);
  pub_depth_ = it_->advertise("depth", 2, icb, icb);
  pub_depth_variance_ = it_->advertise("depth_variance", 2, icb, icb);
  pub_depth_confident_ = it_->advertise("depth_confident", 2, icb, icb);
}

bool DisparityNodelet::anySubscribers() const {
  return pub_disparity_.getNumSubscribers() || pub_confident_.getNumSubscribers() ||
         pub_bundle_.getNumSubscribers() || pub_points_.getNumSubscribers() ||
         pub_aleatoric_.getNumSubscribers() || pub_epistemic_.getNumSubscribers() ||
         pub_variance_.getNumSubscribers() || pub_viz_disparity_.getNumSubscribers() ||
         pub_viz_aleatoric_.getNumSubscribers() || pub_viz_epistemic_.getNumSubscribers() ||
         pub_viz_overview_.getNumSubscribers() || pub_depth_.getNumSubscribers() ||
         pub_depth_variance_.getNumSubscribers() || pub_depth_confident_.getNumSubscribers();
}

void DisparityNodelet::connectCb() {
  std::lock_guard<std::mutex> lock(connect_mutex_);
  try {
    const bool wanted = anySubscribers();
    if (!wanted && subscribed_) {
      sub_l_image_.unsubscribe();
      sub_l_info_.unsubscribe();
      sub_r_image_.unsubscribe();
      sub_r_info_.unsubscribe();
      subscribed_ = false;
      NODELET_DEBUG("no output subscribers: unsubscribed from the inputs");
    } else if (wanted && !subscribed_) {
      ros::NodeHandle& nh = getNodeHandle();
      const image_transport::TransportHints hints("raw", ros::TransportHints(),
                                                  getPrivateNodeHandle());
      const uint32_t q = options_.queue_size;
      sub_l_image_.subscribe(*it_, "left/image_rect", q, hints);
      sub_l_info_.subscribe(nh, "left/camera_info", q);
      sub_r_image_.subscribe(*it_, "right/image_rect", q, hints);
      sub_r_info_.subscribe(nh, "right/camera_info", q);
      subscribed_ = true;
      NODELET_DEBUG("output subscribed: subscribed to the inputs");
    }
  } catch (const std::exception& e) {
    NODELET_ERROR_THROTTLE(5, "bayes_stereo: (un)subscribing failed: %s", e.what());
  }
}

void DisparityNodelet::logDropped(DropReason reason, const std::string& what) {
  std::lock_guard<std::mutex> lock(log_mutex_);
  const auto now = Clock::now();
  if (last_logged_.size() > 256) last_logged_.clear();  // bounded however many distinct problems
  auto it = last_logged_.find(what);
  const auto period = std::chrono::duration<double>(options_.error_throttle);
  if (it != last_logged_.end() && now - it->second < period) return;
  last_logged_[what] = now;
  NODELET_ERROR("bayes_stereo: frame dropped (%s): %s", dropReasonName(reason), what.c_str());
}

bool DisparityNodelet::firstSight(const ros::Time& stamp) {
  std::lock_guard<std::mutex> lock(seen_mutex_);
  if (!seen_.insert(stamp).second) return false;
  seen_order_.push_back(stamp);
  if (seen_order_.size() > 1024) {
    seen_.erase(seen_order_.front());
    seen_order_.pop_front();
  }
  return true;
}

void DisparityNodelet::imageCb(const sensor_msgs::ImageConstPtr& l_image,
                               const sensor_msgs::CameraInfoConstPtr& l_info,
                               const sensor_msgs::ImageConstPtr& r_image,
                               const sensor_msgs::CameraInfoConstPtr& r_info) {
  try {
    firstSight(l_image->header.stamp);
    Frame f;
    f.received = Clock::now();
    f.header = l_image->header;
    f.left = StereoConverter::toCoreImage(*l_image, "left");
    f.right = StereoConverter::toCoreImage(*r_image, "right");
    if (l_image->width != r_image->width || l_image->height != r_image->height)
      throw InputRejected(DropReason::kSizeMismatch,
                          "left image is " + std::to_string(l_image->width) + "x" +
                              std::to_string(l_image->height) + " but right image is " +
                              std::to_string(r_image->width) + "x" +
                              std::to_string(r_image->height));
    StereoConverter::checkCameraInfo(*l_info, *l_image, "left");
    StereoConverter::checkCameraInfo(*r_info, *r_image, "right");
    f.geometry = StereoConverter::geometry(*l_info, *r_info);
    counters_.received();
    bool accepted = false;
    auto evicted = queue_->push(std::move(f), &accepted);
    if (!accepted)
      counters_.dropped(DropReason::kShutdown);
    else if (evicted)
      counters_.dropped(DropReason::kReplaced);
  } catch (const InputRejected& e) {
    counters_.rejected(e.reason());
    logDropped(e.reason(), e.what());
  } catch (const std::exception& e) {
    counters_.rejected(DropReason::kMalformedImage);
    logDropped(DropReason::kMalformedImage, e.what());
  }
}

void DisparityNodelet::dropCb(const sensor_msgs::ImageConstPtr& l_image,
                              const sensor_msgs::CameraInfoConstPtr& l_info,
                              const sensor_msgs::ImageConstPtr& r_image,
                              const sensor_msgs::CameraInfoConstPtr& r_info) {
  try {
    std::string missing;
    const std::pair<bool, const char*> parts[] = {{static_cast<bool>(l_image), "left/image_rect"},
                                                  {static_cast<bool>(l_info), "left/camera_info"},
                                                  {static_cast<bool>(r_image), "right/image_rect"},
                                                  {static_cast<bool>(r_info), "right/camera_info"}};
    for (const auto& [present, name] : parts)
      if (!present) missing += std::string(missing.empty() ? "" : ", ") + name;
    const sensor_msgs::ImageConstPtr& any_image = l_image ? l_image : r_image;
    const ros::Time stamp = any_image ? any_image->header.stamp
                            : l_info  ? l_info->header.stamp
                            : r_info  ? r_info->header.stamp
                                      : ros::Time();
    if (!firstSight(stamp)) return;  // this frame is counted already
    counters_.rejected(DropReason::kUnsynchronised);
    logDropped(DropReason::kUnsynchronised,
               "no exactly matching stamp from " + missing +
                   " (lost in transport, or stamps differ: try approximate_sync)");
  } catch (const std::exception& e) {
    NODELET_ERROR_THROTTLE(5, "bayes_stereo: %s", e.what());
  }
}

void DisparityNodelet::configCb(BayesStereoConfig& config, uint32_t /*level*/) {
  RuntimeOptions next = fromConfig(config);
  std::lock_guard<std::mutex> lock(runtime_mutex_);
  try {
    next.validate();
  } catch (const std::exception& e) {
    NODELET_ERROR(
        "bayes_stereo: dynamic_reconfigure change rejected, keeping the previous "
        "values: %s",
        e.what());
    toConfig(runtime_, config);  // the server reports (and stores) what is really in effect
    return;
  }
  if (!(next == runtime_))
    NODELET_INFO("bayes_stereo: reconfigured (from the next frame): T = %d, max_sigma = %g px",
                 next.num_samples, next.max_sigma);
  runtime_ = next;
}

void DisparityNodelet::workerLoop() {
  while (auto frame = queue_->pop()) {
    try {
      process(*frame);
    } catch (const std::exception& e) {
      // process() counts its own failures; this only guards against the unexpected.
      counters_.dropped(DropReason::kEstimateFailed);
      logDropped(DropReason::kEstimateFailed, e.what());
    }
  }
}

void DisparityNodelet::process(Frame& frame) {
  const double queue_ms = msSince(frame.received);
  RuntimeOptions rt;
  {
    std::lock_guard<std::mutex> lock(runtime_mutex_);
    rt = runtime_;
  }
  const double scale = options_.scaleFor(frame.left.cols, frame.left.rows);
  core::StereoEstimate estimate;
  try {
    if (!estimator_ || scale != estimator_scale_) {
      // The core scales inside estimate(); a new frame size over the budget needs a new factor.
      core::SamplerOptions so = options_.samplerOptions();
      so.num_samples = rt.num_samples;
      so.input_scale = scale;
      estimator_.reset();
      estimator_ = std::make_unique<core::StereoEstimator>(model_, so);
      estimator_scale_ = scale;
    }
    const cv::Size input = frame.left.size();
    if (input != logged_size_) {
      logged_size_ = input;
      frames_at_size_ = 0;
      ms_at_size_ = 0.0;
      const cv::Size net = options_.networkSize(input.width, input.height);
      NODELET_INFO(
          "bayes_stereo: input %dx%d -> network %dx%d (scale %.3f; input_scale %g, "
          "max_input_pixels %d), T = %d, %d worker(s): expected ~%.0f ms per frame on the "
          "2-core reference machine (docs/benchmarks.md)",
          input.width, input.height, net.width, net.height, scale, options_.input_scale,
          options_.max_input_pixels, rt.num_samples, options_.num_workers,
          NodeOptions::expectedFrameMs(net, rt.num_samples, options_.num_workers));
    }
    if (estimator_->options().num_samples != rt.num_samples)
      estimator_->setNumSamples(rt.num_samples);
    if (const auto mode = core::parseUncertaintyMode(rt.uncertainty_mode);
        estimator_->options().uncertainty_mode != mode)
      estimator_->setUncertaintyMode(mode);
    estimate = estimator_->estimate(frame.left, frame.right);
  } catch (const std::exception& e) {
    counters_.dropped(DropReason::kEstimateFailed);
    logDropped(DropReason::kEstimateFailed, e.what());
    return;
  }
  publish(frame, estimate, rt, scale, queue_ms);
  counters_.processed();
  if (frames_at_size_ < 5) {
    ++frames_at_size_;
    ms_at_size_ += estimate.total_ms;
    if (frames_at_size_ == 5)
      NODELET_INFO("bayes_stereo: %dx%d: measured %.0f ms per frame (mean of the first 5)",
                   logged_size_.width, logged_size_.height, ms_at_size_ / frames_at_size_);
  }
}

void DisparityNodelet::publish(const Frame& frame, const core::StereoEstimate& e,
                               const RuntimeOptions& rt, double scale, double queue_ms) {
  const std_msgs::Header& header = frame.header;
  const StereoGeometry& g = frame.geometry;
  const DisparityRange range = StereoConverter::disparityRange(
      e.disparity.size(), g, model_->options().max_disparity, scale);
  const auto disparity = StereoConverter::toDisparity(e.disparity, header, g, range);
  if (pub_disparity_.getNumSubscribers()) pub_disparity_.publish(disparity);
  if (pub_aleatoric_.getNumSubscribers())
    pub_aleatoric_.publish(StereoConverter::toImage(e.aleatoric_variance, header));
  if (pub_epistemic_.getNumSubscribers())
    pub_epistemic_.publish(StereoConverter::toImage(e.epistemic_variance, header));
  if (pub_variance_.getNumSubscribers())
    pub_variance_.publish(StereoConverter::toImage(e.variance, header));
  if (pub_confident_.getNumSubscribers())
    pub_confident_.publish(StereoConverter::confident(*disparity, e.variance, rt.max_sigma, range));
  if (pub_points_.getNumSubscribers())
    pub_points_.publish(
        StereoConverter::toPointCloud(*disparity, e.variance, frame.left, g, range));
  if (pub_depth_.getNumSubscribers() || pub_depth_variance_.getNumSubscribers()) {
    cv::Mat depth, depth_variance;
    StereoConverter::toDepth(*disparity, e.variance, range, 0.0, depth, depth_variance);
    if (pub_depth_.getNumSubscribers()) pub_depth_.publish(StereoConverter::toImage(depth, header));
    if (pub_depth_variance_.getNumSubscribers())
      pub_depth_variance_.publish(StereoConverter::toImage(depth_variance, header));
  }
  if (pub_depth_confident_.getNumSubscribers()) {
    cv::Mat depth, depth_variance;
    StereoConverter::toDepth(*disparity, e.variance, range, rt.max_sigma, depth, depth_variance);
    pub_depth_confident_.publish(StereoConverter::toImage(depth, header));
  }

  const bool viz_o = pub_viz_overview_.getNumSubscribers() > 0;
  const bool viz_d = viz_o || pub_viz_disparity_.getNumSubscribers() > 0;
  const bool viz_a = viz_o || pub_viz_aleatoric_.getNumSubscribers() > 0;
  const bool viz_e = viz_o || pub_viz_epistemic_.getNumSubscribers() > 0;
  if (viz_d || viz_a || viz_e) {
    const cv::Mat d(e.disparity.size(), CV_32FC1,
                    const_cast<std::uint8_t*>(disparity->image.data.data()));
    const cv::Mat valid = d >= range.min_disparity;
    std::vector<cv::Mat> tiles;
    std::vector<std::string> captions;
    if (viz_o) {
      cv::Mat left_bgr;
      if (frame.left.channels() == 1)
        cv::cvtColor(frame.left, left_bgr, cv::COLOR_GRAY2BGR);
      else if (frame.left.channels() == 4)
        cv::cvtColor(frame.left, left_bgr, cv::COLOR_BGRA2BGR);
      else
        left_bgr = frame.left;
      tiles.push_back(left_bgr);
      captions.push_back("left");
    }
    auto toMat = [](const sensor_msgs::ImagePtr& m) {
      return cv::Mat(static_cast<int>(m->height), static_cast<int>(m->width), CV_8UC3,
                     m->data.data(), m->step)
          .clone();
    };
    char caption[128];
    if (viz_d) {
      double lo = rt.viz_disparity_min;
      double hi = rt.viz_disparity_max > 0.0 ? rt.viz_disparity_max : range.max_disparity;
      if (rt.viz_auto_range) {
        viz_range_disparity_.update(d, valid);
        lo = viz_range_disparity_.lo();
        hi = viz_range_disparity_.hi();
      }
      if (!(hi > lo)) hi = lo + 1.0;
      const auto msg = StereoConverter::colorize(d, lo, hi, valid, cv::COLORMAP_TURBO, header);
      if (pub_viz_disparity_.getNumSubscribers()) pub_viz_disparity_.publish(msg);
      if (viz_o) {
        tiles.push_back(toMat(msg));
        std::snprintf(caption, sizeof(caption), "disparity %.1f-%.1f px", lo, hi);
        captions.push_back(caption);
      }
    }
    auto viz_std = [&](const cv::Mat& var, double fixed_max, RunningRange& running,
                       image_transport::Publisher& pub, const char* name) {
      cv::Mat sigma;
      cv::sqrt(cv::max(var, 0.0), sigma);
      double lo = 0.0, hi = fixed_max;
      if (rt.viz_auto_range) {
        running.update(sigma, valid);
        lo = running.lo();
        hi = running.hi();
      }
      if (!(hi > lo)) hi = lo + 1e-6;
      const auto msg =
          StereoConverter::colorize(sigma, lo, hi, valid, cv::COLORMAP_INFERNO, header);
      if (pub.getNumSubscribers()) pub.publish(msg);
      if (viz_o) {
        tiles.push_back(toMat(msg));
        std::snprintf(caption, sizeof(caption), "%s sigma %.3g-%.3g px", name, lo, hi);
        captions.push_back(caption);
      }
    };
    if (viz_a)
      viz_std(e.aleatoric_variance, rt.viz_aleatoric_std_max, viz_range_aleatoric_,
              pub_viz_aleatoric_, "aleatoric");
    if (viz_e)
      viz_std(e.epistemic_variance, rt.viz_epistemic_std_max, viz_range_epistemic_,
              pub_viz_epistemic_, "epistemic");
    if (viz_o) {
      const cv::Mat m = mosaic2x2(tiles, captions, std::min(640, e.disparity.cols));
      auto msg = boost::make_shared<sensor_msgs::Image>();
      msg->header = header;
      msg->height = m.rows;
      msg->width = m.cols;
      msg->encoding = "bgr8";
      msg->step = m.cols * 3;
      msg->data.assign(m.data, m.data + static_cast<std::size_t>(msg->step) * m.rows);
      pub_viz_overview_.publish(msg);
    }
  }

  const double latency_ms = (ros::Time::now() - header.stamp).toSec() * 1000.0;
  if (pub_bundle_.getNumSubscribers()) {
    auto b = boost::make_shared<DisparityUncertainty>();
    b->header = header;
    b->disparity = *disparity;
    b->aleatoric_variance = *StereoConverter::toImage(e.aleatoric_variance, header);
    b->epistemic_variance = *StereoConverter::toImage(e.epistemic_variance, header);
    b->num_samples_requested = rt.num_samples;
    b->num_samples = e.samples;
    b->model_name = model_name_;
    b->random_weights = model_->meta().random_weights;
    b->input_scale = static_cast<float>(scale);
    b->inference_ms = e.total_ms;
    b->ms_per_sample = e.ms_per_sample;
    b->queue_ms = queue_ms;
    b->node_latency_ms = msSince(frame.received);
    b->latency_ms = latency_ms;
    pub_bundle_.publish(b);
  }

  const double arrival_ms = msSince(frame.received);
  std::lock_guard<std::mutex> lock(stats_mutex_);
  for (Window* w : {&window_, &total_}) {
    w->arrival_sum_ms += arrival_ms;
    w->arrival_max_ms = std::max(w->arrival_max_ms, arrival_ms);
    w->latency_sum_ms += latency_ms;
    w->latency_max_ms = std::max(w->latency_max_ms, latency_ms);
    w->inference_sum_ms += e.total_ms;
    ++w->frames;
  }
  last_samples_ = e.samples;
}

void DisparityNodelet::diagnose(diagnostic_updater::DiagnosticStatusWrapper& stat) {
  const FrameCounters::Snapshot s = counters_.snapshot();
  RuntimeOptions rt;
  {
    std::lock_guard<std::mutex> lock(runtime_mutex_);
    rt = runtime_;
  }
  std::lock_guard<std::mutex> lock(stats_mutex_);
  const auto now = Clock::now();
  const double dt = std::chrono::duration<double>(now - last_diagnose_).count();
  if (dt > 0.0) {
    last_input_rate_ = (s.received - last_snapshot_.received) / dt;
    last_output_rate_ = (s.processed - last_snapshot_.processed) / dt;
  }
  std::uint64_t input_errors = 0;
  for (int i = 0; i < static_cast<int>(DropReason::kCount); ++i) {
    const auto r = static_cast<DropReason>(i);
    if (r != DropReason::kReplaced && r != DropReason::kShutdown)
      input_errors += s.dropped[i] - last_snapshot_.dropped[i];
  }
  if (input_errors)
    stat.summaryf(diagnostic_msgs::DiagnosticStatus::WARN, "%llu frame(s) dropped for bad input",
                  static_cast<unsigned long long>(input_errors));
  else if (!subscribed_)
    stat.summary(diagnostic_msgs::DiagnosticStatus::OK, "idle (no output subscribers)");
  else
    stat.summaryf(diagnostic_msgs::DiagnosticStatus::OK, "%.1f Hz in, %.1f Hz out",
                  last_input_rate_, last_output_rate_);
  stat.add("model", model_name_);
  stat.add("random weights", model_->meta().random_weights);
  stat.add("num_samples (T)", rt.num_samples);
  stat.add("samples last frame", last_samples_);
  stat.add("num_workers", options_.num_workers);
  stat.add("threads_per_worker", options_.threads_per_worker);
  stat.add("max_pending", options_.max_pending);
  // Every other parameter in effect (launch files pass them all through; tests read them here).
  stat.add("param model", options_.model);
  stat.add("param num_samples", options_.runtime.num_samples);
  stat.add("param num_workers", options_.num_workers);
  stat.add("param threads_per_worker", options_.threads_per_worker);
  stat.add("param seed", options_.seed);
  stat.add("param approximate_sync", options_.approximate_sync);
  stat.add("param queue_size", options_.queue_size);
  stat.add("param max_pending", options_.max_pending);
  stat.add("param input_scale", options_.input_scale);
  stat.add("param max_input_pixels", options_.max_input_pixels);
  stat.add("param max_sigma", rt.max_sigma);
  stat.add("param viz_auto_range", rt.viz_auto_range);
  stat.add("param viz_disparity_min", rt.viz_disparity_min);
  stat.add("param viz_disparity_max", rt.viz_disparity_max);
  stat.add("param viz_aleatoric_std_max", rt.viz_aleatoric_std_max);
  stat.add("param viz_epistemic_std_max", rt.viz_epistemic_std_max);
  stat.add("param diagnostic_period", options_.diagnostic_period);
  stat.add("param error_throttle", options_.error_throttle);
  stat.add("subscribed", subscribed_.load());
  stat.addf("input rate (Hz)", "%.2f", last_input_rate_);
  stat.addf("output rate (Hz)", "%.2f", last_output_rate_);
  // Arrival -> publish is wall clock (what a robot waits); stamp -> publish uses ros::Time and is
  // only meaningful when the stamps and the clock agree (a live rig, or a bag under --clock).
  stat.addf("latency arrival->publish mean (ms)", "%.1f",
            window_.frames ? window_.arrival_sum_ms / window_.frames : 0.0);
  stat.addf("latency arrival->publish max (ms)", "%.1f", window_.arrival_max_ms);
  stat.addf("latency mean (ms)", "%.1f",
            window_.frames ? window_.latency_sum_ms / window_.frames : 0.0);
  stat.addf("latency max (ms)", "%.1f", window_.latency_max_ms);
  stat.addf("inference mean (ms)", "%.1f",
            window_.frames ? window_.inference_sum_ms / window_.frames : 0.0);
  stat.add("received", s.received);
  stat.add("processed", s.processed);
  stat.add("pending", s.pending);
  stat.add("dropped", s.droppedTotal());
  for (int i = 0; i < static_cast<int>(DropReason::kCount); ++i)
    stat.add(std::string("dropped: ") + dropReasonName(static_cast<DropReason>(i)), s.dropped[i]);
  stat.addf("rss (MiB)", "%.1f", residentMiB());
  window_ = Window{};
  last_snapshot_ = s;
  last_diagnose_ = now;
}

}  // namespace bayes_stereo

PLUGINLIB_EXPORT_CLASS(bayes_stereo::DisparityNodelet, nodelet::Nodelet)
