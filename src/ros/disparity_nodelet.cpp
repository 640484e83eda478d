#include "bayes_stereo/disparity_nodelet.hpp"

#include <ros/master.h>

#include <algorithm>
#include <boost/bind/bind.hpp>
#include <cmath>
#include <cstdio>
#include <pluginlib/class_list_macros.hpp>
#include <thread>
#include <utility>

#include "bayes_stereo/runtime/cpu_runtime.hpp"
#include "bayes_stereo/runtime/timing.hpp"

namespace bayes_stereo {

namespace {

using core::msSince;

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
  image_topic_timer_.stop();
  if (pipeline_) pipeline_->stop();  // waiting frames count as shutdown; running ones finish
  if (model_) {
    // The summary must survive Ctrl-C: after ros::shutdown() rosconsole no longer prints.
    std::vector<std::string> lines{diagnostics_.summary(input_.counters().snapshot())};
    if (adaptation_) lines.push_back(adaptation_->summary());
    for (const std::string& line : lines)
      if (ros::isShuttingDown() || !ros::ok())
        std::fprintf(stderr, "[ INFO] %s: %s\n", getName().c_str(), line.c_str());  // no rosconsole
      else
        NODELET_INFO("%s", line.c_str());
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
  if (options_.process_wide_cpu_settings)
    core::configureCpuRuntime(/*single_arena=*/false);  // see cpu_runtime.hpp
  if (options_.bf16_3d) {
    const auto support = core::configureBf16Conv3d(true);
    if (support == core::Bf16Support::kNative)
      NODELET_INFO("bayes_stereo: 3D convolutions in bfloat16 (bf16_3d)");
    else
      NODELET_WARN("bayes_stereo: bf16_3d: %s; set bf16_3d false",
                   core::bf16Warning(support).c_str());
  }
  const std::string spec = resolveModelSpec(options_.model);
  loadLanes(spec);
  if (options_.online_adaptation) {
    adaptation_ = std::make_unique<OnlineAdaptation>(pnh, spec, options_);
    NODELET_INFO("bayes_stereo: online adaptation on: one step per %d processed frames%s%s",
                 options_.adaptation_period, adaptation_->path().empty() ? "" : ", saved to ",
                 adaptation_->path().c_str());
  }
  publish_context_.max_disparity = model_->options().max_disparity;
  publish_context_.model_name = model_name_;
  publish_context_.random_weights = model_->meta().random_weights;
  pipeline_ = std::make_unique<Pipeline>(options_.frames_in_flight, options_.max_pending,
                                         input_.counters());
  warmUpPipeline();
  startReconfigureAndDiagnostics();
  it_ = std::make_shared<image_transport::ImageTransport>(nh);
  setUpSynchroniser();

  Pipeline::Stages stages;
  stages.run = [this](std::size_t lane, Frame& frame) { return estimate(lane, frame); };
  stages.deliver = [this](std::size_t, Frame& frame, Estimated& e) { publish(frame, e); };
  stages.failed = [this](const std::string& what) {
    logDropped(core::DropReason::kEstimateFailed, what);
  };
  pipeline_->start(std::move(stages));
  // image_topic auto: a colour topic that appears after the mono one was subscribed takes over.
  if (options_.image_topic == "auto")
    image_topic_timer_ = nh.createWallTimer(
        ros::WallDuration(1.0), [this](const ros::WallTimerEvent&) { recheckImageTopic(); });

  // Hold connect_mutex_ while advertising so connectCb never sees half-created publishers.
  std::lock_guard<std::mutex> lock(connect_mutex_);
  ros::SubscriberStatusCallback cb = boost::bind(&DisparityNodelet::connectCb, this);
  image_transport::SubscriberStatusCallback icb = boost::bind(&DisparityNodelet::connectCb, this);
  publisher_.advertise(nh, *it_, options_.publish_queue_size, cb, icb);
}

void DisparityNodelet::loadLanes(const std::string& spec) {
  // One model per lane: a model holds the pair its estimator prepared (SampleSource::prepare).
  for (int i = 0; i < options_.frames_in_flight; ++i) {
    auto lane = std::make_unique<Lane>();
    lane->model = core::StereoModel::load(spec);
    lane->model->setHintSource(core::parseHintSource(options_.hints));
    if (options_.softargmin_window >= 0)
      lane->model->setSoftArgminWindow(options_.softargmin_window);
    lane->model->setHeadResolutionOutput(options_.upsampling == "joint_bilateral");
    lanes_.push_back(std::move(lane));
  }
  model_ = lanes_.front()->model;
  // A model that cannot run is refused now, not on the first frame.
  core::warmUpModel(*model_);
  const unsigned cores = std::thread::hardware_concurrency();
  const int threads =
      options_.frames_in_flight * options_.num_workers * options_.threads_per_worker;
  if (cores > 0 && threads > static_cast<int>(cores))
    NODELET_WARN(
        "bayes_stereo: frames_in_flight %d x num_workers %d x threads_per_worker %d = %d threads "
        "on %u cores: they will compete (set num_workers 1 with frames_in_flight > 1)",
        options_.frames_in_flight, options_.num_workers, options_.threads_per_worker, threads,
        cores);
  model_name_ = model_->meta().name.empty() ? spec : model_->meta().name;
  if (model_->meta().random_weights)
    NODELET_WARN(
        "bayes_stereo: model '%s' has UNTRAINED random weights: its output is not a depth "
        "estimate",
        model_name_.c_str());
  NODELET_INFO(
      "bayes_stereo: model '%s' (%s, D = %d px), T = %d, %d frame(s) in flight x %d worker(s) x "
      "%d thread(s), max_pending %d, %s sync, pixel budget max_input_pixels %d (input_scale %g), "
      "%s",
      model_name_.c_str(), core::variantName(model_->options().variant).c_str(),
      model_->options().max_disparity, runtime_.num_samples, options_.frames_in_flight,
      options_.num_workers, options_.threads_per_worker, options_.max_pending,
      options_.approximate_sync ? "approximate" : "exact", options_.max_input_pixels,
      options_.input_scale, core::cpuLoopsSummary().c_str());
}

void DisparityNodelet::startReconfigureAndDiagnostics() {
  ros::NodeHandle& nh = getNodeHandle();
  ros::NodeHandle& pnh = getPrivateNodeHandle();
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
  // Wall clock: diagnostics keep flowing while a bag is paused under use_sim_time.
  diagnostic_timer_ = nh.createWallTimer(
      ros::WallDuration(options_.diagnostic_period), [this](const ros::WallTimerEvent&) {
        try {
          updater_->force_update();
        } catch (const std::exception& e) {
          NODELET_ERROR_THROTTLE(10, "diagnostics: %s", e.what());
        }
      });
}

void DisparityNodelet::setUpSynchroniser() {
  const int q = options_.queue_size;
  // Before the synchroniser: a filter calls its callbacks in registration order, so a left seq
  // gap is counted before the synchroniser can drop the lost frame's right half (dropCb).
  sub_l_image_.registerCallback(boost::function<void(const sensor_msgs::ImageConstPtr&)>(
      [this](const sensor_msgs::ImageConstPtr& m) { stampCb(true, m); }));
  sub_r_image_.registerCallback(boost::function<void(const sensor_msgs::ImageConstPtr&)>(
      [this](const sensor_msgs::ImageConstPtr& m) { stampCb(false, m); }));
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
}

void DisparityNodelet::warmUpPipeline() {
  // A 4:3 pair of the budget (416x312 for the default 130,000 px; 320x240 without a budget),
  // textured, 4 px apart.
  const int budget = options_.max_input_pixels > 0 ? options_.max_input_pixels : 320 * 240;
  const int w = std::max(16, static_cast<int>(std::sqrt(budget * 4.0 / 3.0)));
  const int h = std::max(16, w * 3 / 4);
  cv::Mat left(h, w, CV_8UC3), right(h, w, CV_8UC3, cv::Scalar::all(0));
  cv::RNG rng(1);
  rng.fill(left, cv::RNG::UNIFORM, 0, 255);
  left(cv::Rect(4, 0, w - 4, h)).copyTo(right(cv::Rect(0, 0, w - 4, h)));
  const core::SamplerOptions so = laneOptions(runtime_, options_.scaleFor(w, h));
  for (size_t i = 0; i < lanes_.size(); ++i) {
    Lane& lane = *lanes_[i];
    const auto t0 = Clock::now();
    try {
      lane.estimator = std::make_unique<core::StereoEstimator>(lane.model, so);
      lane.estimator_scale = so.input_scale;
      lane.estimator->estimate(left, right);
    } catch (const std::exception& e) {
      // The model passed warmUpModel(): a budget too small for it only costs the head start.
      lane.estimator.reset();
      NODELET_WARN("bayes_stereo: warm-up frame %dx%d skipped: %s", w, h, e.what());
      return;
    }
    NODELET_INFO("bayes_stereo: warm-up frame %dx%d (T = %d, lane %zu of %zu) in %.0f ms", w, h,
                 so.num_samples, i + 1, lanes_.size(), msSince(t0));
  }
  timeWarmFrames(left, right, so);
}

void DisparityNodelet::timeWarmFrames(const cv::Mat& left, const cv::Mat& right,
                                      const core::SamplerOptions& so) {
  // Each mode the model has, on lane 0: the pair and its half size, each a second frame (the
  // first pays one-time costs), fitted as fixed + per network px + per output px.
  try {
    Lane& lane = *lanes_.front();
    const bool propagation = so.uncertainty_mode == core::UncertaintyMode::kPropagation;
    (propagation ? warm_.propagation : warm_.mc) =
        core::measureFrameTimeModel(*lane.estimator, left, right);
    if (lane.model->stochastic()) {
      core::SamplerOptions other = so;
      other.uncertainty_mode =
          propagation ? core::UncertaintyMode::kMonteCarlo : core::UncertaintyMode::kPropagation;
      core::StereoEstimator est(lane.model, other);
      (propagation ? warm_.mc : warm_.propagation) = core::measureFrameTimeModel(est, left, right);
    }
  } catch (const std::exception& e) {
    NODELET_WARN("bayes_stereo: warm-up timing skipped: %s", e.what());
    return;
  }
  const cv::Size net = options_.networkSize(left.cols, left.rows);
  auto ms = [&](const std::optional<core::FrameTimeModel>& m) {
    return m ? m->predict(net, left.size(), so.num_samples, options_.num_workers) : 0.0;
  };
  NODELET_INFO(
      "bayes_stereo: warm-up timing at network %dx%d: %.0f ms per frame in mc mode (T = %d, %d "
      "worker(s)), %.0f ms in propagation mode%s",
      net.width, net.height, ms(warm_.mc), so.num_samples, options_.num_workers,
      ms(warm_.propagation), warm_.propagation ? "" : " (not timed: a deterministic model)");
}

core::SamplerOptions DisparityNodelet::laneOptions(const RuntimeOptions& rt, double scale) const {
  core::SamplerOptions so = options_.samplerOptions();
  so.num_samples = rt.num_samples;
  so.uncertainty_mode = core::parseUncertaintyMode(rt.uncertainty_mode);
  so.input_scale = scale;
  return so;
}

void DisparityNodelet::connectCb() {
  std::lock_guard<std::mutex> lock(connect_mutex_);
  try {
    const bool wanted = publisher_.anySubscribers();
    if (!wanted && subscribed_) {
      sub_l_image_.unsubscribe();
      sub_l_info_.unsubscribe();
      sub_r_image_.unsubscribe();
      sub_r_info_.unsubscribe();
      subscribed_ = false;
      NODELET_DEBUG("no output subscribers: unsubscribed from the inputs");
    } else if (wanted && !subscribed_) {
      ros::NodeHandle& nh = getNodeHandle();
      const uint32_t q = options_.queue_size;
      input_.restart();  // frames published while unsubscribed were not lost
      subscribeImages(options_.imageTopicFor(colourAdvertised()));
      sub_l_info_.subscribe(nh, "left/camera_info", q);
      sub_r_info_.subscribe(nh, "right/camera_info", q);
      subscribed_ = true;
      NODELET_DEBUG("output subscribed: subscribed to the inputs");
    }
  } catch (const std::exception& e) {
    NODELET_ERROR_THROTTLE(5, "bayes_stereo: (un)subscribing failed: %s", e.what());
  }
}

bool DisparityNodelet::colourAdvertised() const {
  if (options_.image_topic != "auto") return false;
  const std::string colour = getNodeHandle().resolveName("left/image_rect_color");
  ros::master::V_TopicInfo topics;
  if (!ros::master::getTopics(topics)) return false;
  return std::any_of(topics.begin(), topics.end(),
                     [&](const ros::master::TopicInfo& t) { return t.name == colour; });
}

void DisparityNodelet::subscribeImages(const std::string& topic) {
  const image_transport::TransportHints hints("raw", ros::TransportHints(), getPrivateNodeHandle());
  sub_l_image_.subscribe(*it_, "left/" + topic, options_.queue_size, hints);
  sub_r_image_.subscribe(*it_, "right/" + topic, options_.queue_size, hints);
  if (topic != image_topic_)
    NODELET_INFO("bayes_stereo: subscribed to %s and %s", sub_l_image_.getTopic().c_str(),
                 sub_r_image_.getTopic().c_str());
  image_topic_ = topic;
}

void DisparityNodelet::recheckImageTopic() {
  {
    std::lock_guard<std::mutex> lock(connect_mutex_);
    if (!subscribed_ || image_topic_ == "image_rect_color") return;
  }
  if (!colourAdvertised()) return;  // an XML-RPC call: not under the lock diagnose() takes too
  std::lock_guard<std::mutex> lock(connect_mutex_);
  if (!subscribed_ || image_topic_ == "image_rect_color") return;  // changed meanwhile
  try {
    input_.restart();  // another publisher's sequence
    subscribeImages(options_.imageTopicFor(true));
  } catch (const std::exception& e) {
    NODELET_ERROR_THROTTLE(5, "bayes_stereo: subscribing the colour images failed: %s", e.what());
  }
}

void DisparityNodelet::logDropped(core::DropReason reason, const std::string& what) {
  if (!log_throttle_.admit(what, options_.error_throttle, Clock::now())) return;
  NODELET_ERROR("bayes_stereo: frame dropped (%s): %s", core::dropReasonName(reason), what.c_str());
}

void DisparityNodelet::stampCb(bool left, const sensor_msgs::ImageConstPtr& image) {
  if (!left) {
    input_.rightImage(image->header.stamp.toNSec());
    return;
  }
  const std::uint64_t lost = input_.leftImage(image->header.seq, image->header.stamp.toNSec());
  if (!lost) return;
  NODELET_WARN_THROTTLE(options_.error_throttle,
                        "bayes_stereo: %llu frame(s) never reached the node (left/image_rect "
                        "header.seq jumped to %u): the subscriber queue (queue_size %d) "
                        "overflowed or the transport lost them",
                        static_cast<unsigned long long>(lost), image->header.seq,
                        options_.queue_size);
}

std::string DisparityNodelet::skewNote(bool left_missing, const ros::Time& stamp) {
  const auto skew = input_.skewSeconds(left_missing, stamp.toNSec());
  if (!skew) return "";
  char note[160];
  std::snprintf(note, sizeof(note), "; the newest %s is %+.3f s from this stamp",
                left_missing ? "left/image_rect" : "right/image_rect", *skew);
  return note;
}

void DisparityNodelet::imageCb(const sensor_msgs::ImageConstPtr& l_image,
                               const sensor_msgs::CameraInfoConstPtr& l_info,
                               const sensor_msgs::ImageConstPtr& r_image,
                               const sensor_msgs::CameraInfoConstPtr& r_info) {
  try {
    input_.firstSight(l_image->header.stamp.toNSec());
    Frame f;
    f.received = Clock::now();
    f.header = l_image->header;
    f.left = StereoConverter::toCoreImage(*l_image, "left");
    f.right = StereoConverter::toCoreImage(*r_image, "right");
    if (l_image->width != r_image->width || l_image->height != r_image->height)
      throw InputRejected(core::DropReason::kSizeMismatch,
                          "left image is " + std::to_string(l_image->width) + "x" +
                              std::to_string(l_image->height) + " but right image is " +
                              std::to_string(r_image->width) + "x" +
                              std::to_string(r_image->height));
    const double skew = (r_image->header.stamp - l_image->header.stamp).toSec();
    if (options_.max_stamp_skew > 0.0 && std::abs(skew) > options_.max_stamp_skew) {
      char why[160];
      std::snprintf(why, sizeof(why),
                    "left and right image stamps are %.3f s apart (max_stamp_skew %.3f s)",
                    std::abs(skew), options_.max_stamp_skew);
      throw InputRejected(core::DropReason::kUnsynchronised, why);
    }
    StereoConverter::checkCameraInfo(*l_info, *l_image, "left");
    StereoConverter::checkCameraInfo(*r_info, *r_image, "right");
    f.geometry = StereoConverter::geometry(*l_info, *r_info);
    f.left_info = l_info;
    pipeline_->submit(std::move(f));  // counts it received (and replaced or shutdown)
  } catch (const InputRejected& e) {
    input_.counters().rejected(e.reason());
    logDropped(e.reason(), e.what());
  } catch (const std::exception& e) {
    input_.counters().rejected(core::DropReason::kMalformedImage);
    logDropped(core::DropReason::kMalformedImage, e.what());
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
    // Counted once: not for a frame counted already, nor for one whose left image was lost.
    if (!input_.abandonedSet(stamp.toNSec(), static_cast<bool>(l_image))) return;
    // Which image stream to compare with: the side whose image is missing from the set.
    const std::string note = l_image && !r_image   ? skewNote(false, stamp)
                             : r_image && !l_image ? skewNote(true, stamp)
                                                   : "";
    logDropped(core::DropReason::kUnsynchronised,
               "no exactly matching stamp from " + missing +
                   " (lost in transport, or stamps differ: try approximate_sync)" + note);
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

DisparityNodelet::Estimated DisparityNodelet::estimate(std::size_t lane_index, Frame& frame) {
  Lane& lane = *lanes_[lane_index];
  Estimated out;
  out.context = publish_context_;
  out.context.queue_ms = msSince(frame.received);
  {
    std::lock_guard<std::mutex> lock(runtime_mutex_);
    out.rt = runtime_;
  }
  const RuntimeOptions& rt = out.rt;
  const double scale = options_.scaleFor(frame.left.cols, frame.left.rows);
  // Between two of this lane's frames: a frame is estimated with one version of the weights.
  if (adaptation_) adaptation_->updateLane(*lane.model, lane.weights_version);
  if (!lane.estimator || scale != lane.estimator_scale) {
    // The core scales inside estimate(); a new frame size over the budget needs a new factor.
    lane.estimator.reset();
    lane.estimator = std::make_unique<core::StereoEstimator>(lane.model, laneOptions(rt, scale));
    lane.estimator_scale = scale;
  }
  if (lane.estimator->options().num_samples != rt.num_samples)
    lane.estimator->setNumSamples(rt.num_samples);
  if (const auto mode = core::parseUncertaintyMode(rt.uncertainty_mode);
      lane.estimator->options().uncertainty_mode != mode)
    lane.estimator->setUncertaintyMode(mode);
  const auto start = time_log_.begin(frame.left.size());
  out.timing_frame = start == core::FrameTimeLog::Start::kTimeHere;
  core::PrimedTimes primed;  // the start-up estimate's frames, warm at this size
  if (out.timing_frame) {
    try {
      primed =
          core::primeInputSize(*lane.estimator, frame.left, frame.right, lane.model->stochastic());
    } catch (const std::exception& e) {  // the frame's own estimate still runs
      NODELET_WARN("bayes_stereo: timing the first frame at its own size skipped: %s", e.what());
    }
  }
  out.estimate = lane.estimator->estimate(frame.left, frame.right);
  if (start != core::FrameTimeLog::Start::kKnown)
    for (const std::string& line : frameSizeLog(options_, rt, frame.left.size(), scale, warm_,
                                                startupTiming(primed, out.estimate.total_ms)))
      NODELET_INFO("bayes_stereo: %s", line.c_str());
  out.context.scale = scale;
  if (adaptation_) offerToAdaptation(frame, scale);
  // The mode this frame was estimated in, for its bundle.
  out.context.uncertainty_mode =
      core::uncertaintyModeName(lane.estimator->options().uncertainty_mode);
  return out;
}

void DisparityNodelet::publish(const Frame& frame, const Estimated& e) {
  const double latency_ms = publisher_.publish(frame, e.estimate, e.rt, e.context);
  diagnostics_.recordFrame(msSince(frame.received), latency_ms, e.estimate.total_ms,
                           e.estimate.samples);
  if (const auto m = time_log_.frameDone(frame.left.size(), e.estimate.total_ms, e.timing_frame))
    NODELET_INFO("bayes_stereo: %dx%d: measured %.0f ms per frame (mean of the first %d%s)",
                 frame.left.cols, frame.left.rows, m->mean_ms, core::FrameTimeLog::kFramesMeasured,
                 m->after_timed_frame ? " after the timed one" : "");
}

void DisparityNodelet::diagnose(diagnostic_updater::DiagnosticStatusWrapper& stat) {
  RuntimeOptions rt;
  {
    std::lock_guard<std::mutex> lock(runtime_mutex_);
    rt = runtime_;
  }
  DiagnosticContext context;
  context.model_name = model_name_;
  context.random_weights = model_->meta().random_weights;
  {
    std::lock_guard<std::mutex> lock(connect_mutex_);
    context.subscribed = subscribed_.load();
    if (context.subscribed) context.left_image_topic = sub_l_image_.getTopic();
  }
  diagnostics_.diagnose(stat, input_.counters().snapshot(), options_, rt, context);
  if (adaptation_) adaptation_->diagnose(stat);
}

void DisparityNodelet::offerToAdaptation(const Frame& frame, double scale) {
  try {
    adaptation_->frameProcessed(frame.left, frame.right, scale);
  } catch (const std::exception& e) {
    // The frame was estimated and is published; only adaptation goes without it.
    if (log_throttle_.admit(std::string("adaptation: ") + e.what(), options_.error_throttle,
                            Clock::now()))
      NODELET_WARN("bayes_stereo: online adaptation skips a frame: %s", e.what());
  }
}

}  // namespace bayes_stereo

PLUGINLIB_EXPORT_CLASS(bayes_stereo::DisparityNodelet, nodelet::Nodelet)
