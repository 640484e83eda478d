#pragma once
// Shared pieces of the rostest gtest nodes: a fake rectified stereo camera and collectors that
// wait on condition variables (no sleep loops).

#include <diagnostic_msgs/DiagnosticArray.h>
#include <ros/ros.h>
#include <rosgraph_msgs/Log.h>
#include <sensor_msgs/CameraInfo.h>
#include <sensor_msgs/Image.h>
#include <sensor_msgs/image_encodings.h>

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstring>
#include <deque>
#include <functional>
#include <limits>
#include <mutex>
#include <opencv2/core.hpp>
#include <set>
#include <string>
#include <thread>

#include "bag_writer.hpp"
#include "bayes_stereo/lab/synthetic_sequence.hpp"

namespace bayes_stereo::test {

/// What the fake camera publishes.
struct Scenario {
  std::string encoding = "bgr8";  ///< any name; unknown ones get 1 byte per pixel
  int width = 64, height = 32;
  int right_width = 64, right_height = 32;
  int info_width = 64, info_height = 32;  ///< camera_info size (both sides)
  bool zero_p = false;                    ///< unrectified camera_info (P = 0)
  bool nan_k = false;                     ///< NaN in the left K
  bool empty = false;                     ///< 0x0 left image
  double right_stamp_offset = 0.0;        ///< s, for approximate sync
};

/// Publishes synthetic rectified pairs under `ns` at `rate` Hz from its own thread (a camera
/// driver stand-in); the scenario can be switched at any time. Thread-safe.
class FakeCamera {
 public:
  /// `colour`: as image_proc, image_rect carries mono8 and image_rect_color the scenario's
  /// encoding (and the subscriber waits watch the colour topics).
  FakeCamera(ros::NodeHandle& nh, const std::string& ns, double rate = 30.0, bool colour = false)
      : seq_(64, 32, 3), rate_(rate), colour_(colour) {
    auto cb = [this](const ros::SingleSubscriberPublisher&) { cv_.notify_all(); };
    const std::string image = colour ? "image_rect_color" : "image_rect";
    pub_li_ = nh.advertise<sensor_msgs::Image>(ns + "/left/" + image, 5, cb, cb);
    pub_lc_ = nh.advertise<sensor_msgs::CameraInfo>(ns + "/left/camera_info", 5, cb, cb);
    pub_ri_ = nh.advertise<sensor_msgs::Image>(ns + "/right/" + image, 5, cb, cb);
    pub_rc_ = nh.advertise<sensor_msgs::CameraInfo>(ns + "/right/camera_info", 5, cb, cb);
    if (colour) {
      pub_lm_ = nh.advertise<sensor_msgs::Image>(ns + "/left/image_rect", 5);
      pub_rm_ = nh.advertise<sensor_msgs::Image>(ns + "/right/image_rect", 5);
    }
    for (int i = 0; i < 4; ++i) frames_.push_back(seq_.frame(i * 3));
    thread_ = std::thread([this] { run(); });
  }
  ~FakeCamera() {
    stop_ = true;
    thread_.join();
  }

  /// Switches the scenario; returns the stamp from which every frame has it.
  ros::Time set(const Scenario& s) {
    std::lock_guard<std::mutex> lock(mutex_);
    scenario_ = s;
    switch_stamp_ = ros::Time::now() + ros::Duration(1e-6);
    return switch_stamp_;
  }

  /// Waits until every input topic has (want=true) or has no (want=false) subscriber.
  bool waitForSubscribers(bool want, double timeout_s) {
    std::unique_lock<std::mutex> lock(mutex_);
    return cv_.wait_for(lock, std::chrono::duration<double>(timeout_s), [&] {
      const uint32_t n[] = {pub_li_.getNumSubscribers(), pub_lc_.getNumSubscribers(),
                            pub_ri_.getNumSubscribers(), pub_rc_.getNumSubscribers()};
      for (uint32_t k : n)
        if ((k > 0) != want) return false;
      return true;
    });
  }
  uint32_t inputSubscribers() const {
    return pub_li_.getNumSubscribers() + pub_lc_.getNumSubscribers() + pub_ri_.getNumSubscribers() +
           pub_rc_.getNumSubscribers();
  }
  /// True when `stamp` is the stamp of a left image this camera published.
  bool published(const ros::Time& stamp) const {
    std::lock_guard<std::mutex> lock(mutex_);
    return stamps_.count(stamp) > 0;
  }
  const core::StereoCamera& camera() const { return seq_.camera(); }
  static constexpr const char* kFrameId = "left_optical";

 private:
  void run() {
    ros::WallRate rate(rate_);  // the camera's frame clock, not a wait for a result
    int i = 0;
    while (!stop_ && ros::ok()) {
      Scenario s;
      {
        std::lock_guard<std::mutex> lock(mutex_);
        s = scenario_;
      }
      publish(s, frames_[i++ % frames_.size()]);
      rate.sleep();
    }
  }

  static sensor_msgs::Image image(const cv::Mat& bgr, const std::string& encoding, int w, int h) {
    namespace enc = sensor_msgs::image_encodings;
    sensor_msgs::Image m;
    m.header.frame_id = kFrameId;
    m.width = w;
    m.height = h;
    m.encoding = encoding;
    const int bpp =
        encoding == enc::MONO8                                                              ? 1
        : encoding == enc::MONO16                                                           ? 2
        : (encoding == enc::BGR8 || encoding == enc::RGB8)                                  ? 3
        : (encoding == enc::BGRA8 || encoding == enc::RGBA8 || encoding == enc::TYPE_32FC1) ? 4
                                                                                            : 1;
    m.step = w * bpp;
    m.data.resize(static_cast<size_t>(m.step) * h);
    for (int y = 0; y < h; ++y)
      for (int x = 0; x < w; ++x) {
        const cv::Vec3b p = bgr.at<cv::Vec3b>(y % bgr.rows, x % bgr.cols);
        uint8_t* o = &m.data[static_cast<size_t>(y) * m.step + x * bpp];
        const uint8_t grey = static_cast<uint8_t>((p[0] + p[1] + p[2]) / 3);
        if (encoding == enc::MONO16) {
          const uint16_t v = static_cast<uint16_t>(grey * 257);
          std::memcpy(o, &v, 2);
        } else if (encoding == enc::TYPE_32FC1) {
          const float v = grey;
          std::memcpy(o, &v, 4);
        } else if (bpp == 1) {
          o[0] = grey;
        } else {
          const bool rgb = encoding == enc::RGB8 || encoding == enc::RGBA8;
          o[0] = rgb ? p[2] : p[0];
          o[1] = p[1];
          o[2] = rgb ? p[0] : p[2];
          if (bpp == 4) o[3] = 255;
        }
      }
    return m;
  }

  void publish(const Scenario& s, const core::SyntheticFrame& f) {
    const ros::Time stamp = ros::Time::now();
    sensor_msgs::Image l =
        s.empty ? sensor_msgs::Image() : image(f.left, s.encoding, s.width, s.height);
    if (s.empty) {
      l.header.frame_id = kFrameId;
      l.encoding = "bgr8";
    }
    sensor_msgs::Image r = image(f.right, s.encoding, s.right_width, s.right_height);
    sensor_msgs::CameraInfo li =
        makeCameraInfo({s.info_width, s.info_height}, seq_.camera(), false, kFrameId);
    sensor_msgs::CameraInfo ri =
        makeCameraInfo({s.info_width, s.info_height}, seq_.camera(), true, kFrameId);
    if (s.zero_p) li.P.fill(0.0);
    if (s.nan_k) li.K[0] = std::numeric_limits<double>::quiet_NaN();
    l.header.stamp = li.header.stamp = stamp;
    r.header.stamp = ri.header.stamp = stamp + ros::Duration(s.right_stamp_offset);
    {
      std::lock_guard<std::mutex> lock(mutex_);
      stamps_.insert(stamp);
    }
    pub_li_.publish(l);
    pub_lc_.publish(li);
    pub_ri_.publish(r);
    pub_rc_.publish(ri);
    if (colour_) {
      sensor_msgs::Image lm = image(f.left, "mono8", s.width, s.height);
      sensor_msgs::Image rm = image(f.right, "mono8", s.right_width, s.right_height);
      lm.header.stamp = stamp;
      rm.header.stamp = r.header.stamp;
      pub_lm_.publish(lm);
      pub_rm_.publish(rm);
    }
  }

  core::SyntheticSequence seq_;
  std::vector<core::SyntheticFrame> frames_;
  double rate_;
  bool colour_;
  ros::Publisher pub_li_, pub_lc_, pub_ri_, pub_rc_;
  ros::Publisher pub_lm_, pub_rm_;  // colour_: the mono image_rect beside image_rect_color
  mutable std::mutex mutex_;
  std::condition_variable cv_;
  Scenario scenario_;
  ros::Time switch_stamp_;
  std::set<ros::Time> stamps_;
  std::atomic<bool> stop_{false};
  std::thread thread_;
};

/// Keeps the last `capacity` messages of a topic and lets a test wait for one matching a
/// predicate (condition variable; callbacks run on the test's AsyncSpinner).
template <typename M>
class Collector {
 public:
  Collector(ros::NodeHandle& nh, const std::string& topic, size_t capacity = 200)
      : capacity_(capacity) {
    const boost::function<void(const boost::shared_ptr<const M>&)> cb =
        [this](const boost::shared_ptr<const M>& m) {
          {
            std::lock_guard<std::mutex> lock(mutex_);
            items_.push_back(m);
            ++count_;
            if (items_.size() > capacity_) items_.pop_front();
          }
          cv_.notify_all();
        };
    sub_ = nh.subscribe<M>(topic, 1000, cb);
  }
  /// The first kept or future message for which `pred` holds, or null after `timeout_s`.
  boost::shared_ptr<const M> waitFor(const std::function<bool(const M&)>& pred, double timeout_s) {
    std::unique_lock<std::mutex> lock(mutex_);
    boost::shared_ptr<const M> found;
    cv_.wait_for(lock, std::chrono::duration<double>(timeout_s), [&] {
      for (const auto& m : items_)
        if (pred(*m)) {
          found = m;
          return true;
        }
      return false;
    });
    return found;
  }
  void clear() {
    std::lock_guard<std::mutex> lock(mutex_);
    items_.clear();
  }
  /// count() once it reaches `n`, or after `timeout_s` (what arrived by then).
  size_t waitForCount(size_t n, double timeout_s) {
    std::unique_lock<std::mutex> lock(mutex_);
    cv_.wait_for(lock, std::chrono::duration<double>(timeout_s), [&] { return count_ >= n; });
    return count_;
  }
  size_t count() const {
    std::lock_guard<std::mutex> lock(mutex_);
    return count_;
  }
  std::vector<boost::shared_ptr<const M>> all() const {
    std::lock_guard<std::mutex> lock(mutex_);
    return {items_.begin(), items_.end()};
  }
  void shutdown() { sub_.shutdown(); }

 private:
  size_t capacity_;
  ros::Subscriber sub_;
  mutable std::mutex mutex_;
  std::condition_variable cv_;
  std::deque<boost::shared_ptr<const M>> items_;
  size_t count_ = 0;
};

/// Value of `key` in the node's diagnostics status (name contains `node`), or "" when absent.
inline std::string diagValue(const diagnostic_msgs::DiagnosticArray& a, const std::string& node,
                             const std::string& key) {
  for (const auto& s : a.status)
    if (s.name.find(node) != std::string::npos)
      for (const auto& kv : s.values)
        if (kv.key == key) return kv.value;
  return "";
}

inline long long diagInt(const diagnostic_msgs::DiagnosticArray& a, const std::string& node,
                         const std::string& key) {
  const std::string v = diagValue(a, node, key);
  return v.empty() ? -1 : std::stoll(v);
}

}  // namespace bayes_stereo::test
