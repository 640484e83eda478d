#include "bayes_stereo/online_adaptation.hpp"

#include <ros/console.h>

#include <cstdio>
#include <filesystem>
#include <opencv2/imgproc.hpp>

#include "bayes_stereo/runtime/checkpoint.hpp"
#include "bayes_stereo/runtime/image_convert.hpp"
#include "bayes_stereo/runtime/upsampling.hpp"

namespace bayes_stereo {

OnlineAdaptation::OnlineAdaptation(ros::NodeHandle& private_nh, const std::string& spec,
                                   const NodeOptions& options)
    : path_(options.adapted_model_path.empty() ? std::string()
                                               : resolveModelSpec(options.adapted_model_path)) {
  core::OnlineAdaptationOptions ao;
  ao.seed = static_cast<std::uint64_t>(options.seed);
  adapter_ = std::make_shared<core::OnlineAdapter>(core::loadNetwork(spec), ao);
  std::error_code ec;
  if (!path_.empty() && std::filesystem::exists(path_, ec)) {
    adapter_->resume(path_);
    ROS_INFO("bayes_stereo: online adaptation resumes from '%s'", path_.c_str());
  }
  lane_ = std::make_unique<core::AdaptationLane>(adapter_, options.adaptation_period, 1);
  save_service_ = private_nh.advertiseService("save_adapted_model", &OnlineAdaptation::save, this);
  reset_service_ = private_nh.advertiseService("reset_adaptation", &OnlineAdaptation::reset, this);
}

void OnlineAdaptation::updateLane(core::StereoModel& model, long long& version) const {
  const auto published = adapter_->published();
  if (published->version == version) return;
  model.replaceWeights(published->state);
  version = published->version;
}

void OnlineAdaptation::frameProcessed(const cv::Mat& left, const cv::Mat& right, double scale) {
  const cv::Size net = core::scaledSize(left.size(), scale);
  cv::Mat l = core::toBgr(left), r = core::toBgr(right);
  if (net != l.size()) {
    cv::resize(l, l, net, 0, 0, cv::INTER_AREA);
    cv::resize(r, r, net, 0, 0, cv::INTER_AREA);
  }
  adapter_->offer(l, r);
  lane_->frameProcessed();
}

void OnlineAdaptation::diagnose(diagnostic_updater::DiagnosticStatusWrapper& stat) const {
  const core::OnlineAdaptationStats s = adapter_->stats();
  stat.add("adaptation steps", s.steps);
  stat.add("adaptation loss", s.last_loss);
  stat.add("adaptation swaps", s.swaps);
  stat.add("adaptation rollbacks", s.rollbacks);
  stat.add("adaptation resets", s.resets);
  stat.add("adaptation weights version", s.version);
  stat.add("adaptation frames offered", s.offered);
  stat.add("adaptation frames accepted", s.accepted);
  stat.addf("adaptation frames refused", "%lld flat, %lld frozen, %lld swapped, %lld unmatched",
            s.refused_flat, s.refused_frozen, s.refused_swapped, s.refused_unmatched);
  stat.addf("adaptation guard (in use -> candidate)",
            "photometric %.4f -> %.4f, SGBM %.3f -> %.3f px, SGBM NLL %.3f -> %.3f",
            s.last_guard.in_use.photometric, s.last_guard.candidate.photometric,
            s.last_guard.in_use.sgbm_error, s.last_guard.candidate.sgbm_error,
            s.last_guard.in_use.sgbm_nll, s.last_guard.candidate.sgbm_nll);
  stat.addf("adaptation CPU share", "%.1f%% of one lane's wall time", 100.0 * lane_->busyShare());
  stat.add("adaptation errors", lane_->errors());
  if (lane_->errors() > 0) stat.add("adaptation last error", lane_->lastError());
}

std::string OnlineAdaptation::summary() const {
  const core::OnlineAdaptationStats s = adapter_->stats();
  char line[512];
  std::snprintf(line, sizeof(line),
                "online adaptation: %lld steps, %lld rounds (%lld swaps, %lld rollbacks), weights "
                "version %lld; frames offered %lld, accepted %lld, refused %lld flat, %lld frozen, "
                "%lld swapped, %lld unmatched, dropped %lld; %.1f%% of the lane's wall time",
                s.steps, s.rounds, s.swaps, s.rollbacks, s.version, s.offered, s.accepted,
                s.refused_flat, s.refused_frozen, s.refused_swapped, s.refused_unmatched, s.dropped,
                100.0 * lane_->busyShare());
  return line;
}

bool OnlineAdaptation::save(std_srvs::Trigger::Request&, std_srvs::Trigger::Response& res) {
  if (path_.empty()) {
    res.success = false;
    res.message = "~adapted_model_path is not set: nowhere to save";
    return true;
  }
  try {
    adapter_->save(path_);
    const auto s = adapter_->stats();
    res.success = true;
    res.message = "saved '" + path_ + "' (weights version " + std::to_string(s.version) + ", " +
                  std::to_string(s.steps) + " steps, " + std::to_string(s.swaps) + " swaps, " +
                  std::to_string(s.rollbacks) + " rollbacks)";
  } catch (const std::exception& e) {
    res.success = false;
    res.message = e.what();
  }
  return true;
}

bool OnlineAdaptation::reset(std_srvs::Trigger::Request&, std_srvs::Trigger::Response& res) {
  try {
    adapter_->reset();
    res.success = true;
    res.message = "back to the shipped weights (version " +
                  std::to_string(adapter_->published()->version) + ")";
  } catch (const std::exception& e) {
    res.success = false;
    res.message = e.what();
  }
  return true;
}

}  // namespace bayes_stereo
