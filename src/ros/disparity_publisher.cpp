#include "bayes_stereo/disparity_publisher.hpp"

#include <bayes_stereo/DisparityUncertainty.h>
#include <sensor_msgs/PointCloud2.h>
#include <stereo_msgs/DisparityImage.h>

#include <cstdio>
#include <opencv2/imgproc.hpp>
#include <vector>

#include "bayes_stereo/runtime/image_convert.hpp"
#include "bayes_stereo/runtime/timing.hpp"

namespace bayes_stereo {

namespace {

using core::mosaic2x2;
using core::msSince;
using core::RunningRange;
using core::toBgr;

cv::Mat imageOf(const sensor_msgs::ImagePtr& m) {
  return cv::Mat(static_cast<int>(m->height), static_cast<int>(m->width), CV_8UC3, m->data.data(),
                 m->step)
      .clone();
}

sensor_msgs::ImagePtr bgr8(const cv::Mat& m, const std_msgs::Header& header) {
  auto msg = boost::make_shared<sensor_msgs::Image>();
  msg->header = header;
  msg->height = m.rows;
  msg->width = m.cols;
  msg->encoding = "bgr8";
  msg->step = m.cols * 3;
  msg->data.assign(m.data, m.data + static_cast<std::size_t>(msg->step) * m.rows);
  return msg;
}

}  // namespace

void DisparityPublisher::advertise(ros::NodeHandle& nh, image_transport::ImageTransport& it,
                                   int queue_size, const ros::SubscriberStatusCallback& cb,
                                   const image_transport::SubscriberStatusCallback& icb) {
  const auto q = static_cast<uint32_t>(queue_size);
  disparity_ = nh.advertise<stereo_msgs::DisparityImage>("disparity", q, cb, cb);
  confident_ = nh.advertise<stereo_msgs::DisparityImage>("disparity_confident", q, cb, cb);
  bundle_ = nh.advertise<DisparityUncertainty>("disparity_uncertainty", q, cb, cb);
  points_ = nh.advertise<sensor_msgs::PointCloud2>("points2", q, cb, cb);
  aleatoric_ = it.advertise("aleatoric_variance", q, icb, icb);
  epistemic_ = it.advertise("epistemic_variance", q, icb, icb);
  variance_ = it.advertise("variance", q, icb, icb);
  viz_disparity_ = it.advertise("viz/disparity", q, icb, icb);
  viz_aleatoric_ = it.advertise("viz/aleatoric_std", q, icb, icb);
  viz_epistemic_ = it.advertise("viz/epistemic_std", q, icb, icb);
  viz_overview_ = it.advertise("viz/overview", q, icb, icb);
  depth_ = it.advertise("depth/image_rect", q, icb, icb);
  depth_variance_ = it.advertise("depth/variance", q, icb, icb);
  depth_confident_ = it.advertise("depth/image_rect_confident", q, icb, icb);
  depth_info_ = nh.advertise<sensor_msgs::CameraInfo>("depth/camera_info", q, cb, cb);
}

bool DisparityPublisher::anySubscribers() const {
  return disparity_.getNumSubscribers() || confident_.getNumSubscribers() ||
         bundle_.getNumSubscribers() || points_.getNumSubscribers() ||
         aleatoric_.getNumSubscribers() || epistemic_.getNumSubscribers() ||
         variance_.getNumSubscribers() || viz_disparity_.getNumSubscribers() ||
         viz_aleatoric_.getNumSubscribers() || viz_epistemic_.getNumSubscribers() ||
         viz_overview_.getNumSubscribers() || depth_.getNumSubscribers() ||
         depth_variance_.getNumSubscribers() || depth_confident_.getNumSubscribers() ||
         depth_info_.getNumSubscribers();
}

double DisparityPublisher::publish(const StereoFrame& frame, const core::StereoEstimate& e,
                                   const RuntimeOptions& rt, const PublishContext& context) {
  const std_msgs::Header& header = frame.header;
  const StereoGeometry& g = frame.geometry;
  const DisparityRange range =
      StereoConverter::disparityRange(e.disparity.size(), g, context.max_disparity, context.scale);
  const auto disparity = StereoConverter::toDisparity(e.disparity, header, g, range);
  if (disparity_.getNumSubscribers()) disparity_.publish(disparity);
  if (aleatoric_.getNumSubscribers())
    aleatoric_.publish(StereoConverter::toImage(e.aleatoric_variance, header));
  if (epistemic_.getNumSubscribers())
    epistemic_.publish(StereoConverter::toImage(e.epistemic_variance, header));
  if (variance_.getNumSubscribers())
    variance_.publish(StereoConverter::toImage(e.variance, header));
  if (confident_.getNumSubscribers())
    confident_.publish(StereoConverter::confident(*disparity, e.variance, rt.max_sigma, range));
  if (points_.getNumSubscribers())
    points_.publish(StereoConverter::toPointCloud(*disparity, e.variance, frame.left, g, range));
  publishDepth(frame, e, *disparity, range, rt);
  publishViz(frame, e, *disparity, range, rt);

  const double latency_ms = (ros::Time::now() - header.stamp).toSec() * 1000.0;
  if (bundle_.getNumSubscribers()) {
    auto b = boost::make_shared<DisparityUncertainty>();
    b->header = header;
    b->disparity = *disparity;
    b->aleatoric_variance = *StereoConverter::toImage(e.aleatoric_variance, header);
    b->epistemic_variance = *StereoConverter::toImage(e.epistemic_variance, header);
    b->num_samples_requested = rt.num_samples;
    b->num_samples = e.samples;
    b->uncertainty_mode = context.uncertainty_mode;
    b->model_name = context.model_name;
    b->random_weights = context.random_weights;
    b->input_scale = static_cast<float>(context.scale);
    b->inference_ms = e.total_ms;
    b->ms_per_sample = e.ms_per_sample;
    b->queue_ms = context.queue_ms;
    b->node_latency_ms = msSince(frame.received);
    b->latency_ms = latency_ms;
    bundle_.publish(b);
  }
  return latency_ms;
}

void DisparityPublisher::publishDepth(const StereoFrame& frame, const core::StereoEstimate& e,
                                      const stereo_msgs::DisparityImage& disparity,
                                      const DisparityRange& range, const RuntimeOptions& rt) {
  const std_msgs::Header& header = frame.header;
  const bool any = depth_.getNumSubscribers() || depth_variance_.getNumSubscribers() ||
                   depth_confident_.getNumSubscribers();
  if (depth_.getNumSubscribers() || depth_variance_.getNumSubscribers()) {
    cv::Mat depth, depth_variance;
    StereoConverter::toDepth(disparity, e.variance, range, 0.0, depth, depth_variance);
    if (depth_.getNumSubscribers()) depth_.publish(StereoConverter::toImage(depth, header));
    if (depth_variance_.getNumSubscribers())
      depth_variance_.publish(StereoConverter::toImage(depth_variance, header));
  }
  if (depth_confident_.getNumSubscribers()) {
    cv::Mat depth, depth_variance;
    StereoConverter::toDepth(disparity, e.variance, range, rt.max_sigma, depth, depth_variance);
    depth_confident_.publish(StereoConverter::toImage(depth, header));
  }
  // The depth images are at the left image's size and in its rectified frame: its camera_info,
  // stamped like them, is theirs (depth_image_proc and rviz's DepthCloud pair them by stamp).
  if ((any || depth_info_.getNumSubscribers()) && frame.left_info) {
    auto info = boost::make_shared<sensor_msgs::CameraInfo>(*frame.left_info);
    info->header = header;
    depth_info_.publish(info);
  }
}

void DisparityPublisher::publishViz(const StereoFrame& frame, const core::StereoEstimate& e,
                                    const stereo_msgs::DisparityImage& disparity,
                                    const DisparityRange& range, const RuntimeOptions& rt) {
  const std_msgs::Header& header = frame.header;
  const bool viz_o = viz_overview_.getNumSubscribers() > 0;
  const bool viz_d = viz_o || viz_disparity_.getNumSubscribers() > 0;
  const bool viz_a = viz_o || viz_aleatoric_.getNumSubscribers() > 0;
  const bool viz_e = viz_o || viz_epistemic_.getNumSubscribers() > 0;
  if (!(viz_d || viz_a || viz_e)) return;
  const cv::Mat d(e.disparity.size(), CV_32FC1,
                  const_cast<std::uint8_t*>(disparity.image.data.data()));
  const cv::Mat valid = d >= range.min_disparity;
  std::vector<cv::Mat> tiles;
  std::vector<std::string> captions;
  if (viz_o) {
    tiles.push_back(toBgr(frame.left));
    captions.push_back("left");
  }
  char caption[128];
  if (viz_d) {
    double lo = rt.viz_disparity_min;
    double hi = rt.viz_disparity_max > 0.0 ? rt.viz_disparity_max : range.max_disparity;
    if (rt.viz_auto_range) {
      range_disparity_.update(d, valid);
      lo = range_disparity_.lo();
      hi = range_disparity_.hi();
    }
    if (!(hi > lo)) hi = lo + 1.0;
    const auto msg = StereoConverter::colorize(d, lo, hi, valid, cv::COLORMAP_TURBO, header);
    if (viz_disparity_.getNumSubscribers()) viz_disparity_.publish(msg);
    if (viz_o) {
      tiles.push_back(imageOf(msg));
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
    const auto msg = StereoConverter::colorize(sigma, lo, hi, valid, cv::COLORMAP_INFERNO, header);
    if (pub.getNumSubscribers()) pub.publish(msg);
    if (viz_o) {
      tiles.push_back(imageOf(msg));
      std::snprintf(caption, sizeof(caption), "%s sigma %.3g-%.3g px", name, lo, hi);
      captions.push_back(caption);
    }
  };
  if (viz_a)
    viz_std(e.aleatoric_variance, rt.viz_aleatoric_std_max, range_aleatoric_, viz_aleatoric_,
            "aleatoric");
  if (viz_e)
    viz_std(e.epistemic_variance, rt.viz_epistemic_std_max, range_epistemic_, viz_epistemic_,
            "epistemic");
  if (viz_o)
    viz_overview_.publish(
        bgr8(mosaic2x2(tiles, captions, std::min(640, e.disparity.cols)), header));
}

}  // namespace bayes_stereo
