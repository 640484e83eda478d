#include "bag_reader.hpp"

#include <cv_bridge/cv_bridge.h>
#include <image_geometry/pinhole_camera_model.h>
#include <rosbag/exceptions.h>
#include <rosbag/view.h>
#include <sensor_msgs/CameraInfo.h>
#include <sensor_msgs/Image.h>

#include <map>
#include <set>

#include "bayes_stereo/runtime/error.hpp"

namespace bayes_stereo {
namespace {

using InfoByStamp = std::map<ros::Time, sensor_msgs::CameraInfoConstPtr>;

std::string parentOf(const std::string& topic) {
  const auto slash = topic.rfind('/');
  return slash == std::string::npos ? std::string() : topic.substr(0, slash);
}

bool endsWith(const std::string& s, const std::string& tail) {
  return s.size() >= tail.size() && s.compare(s.size() - tail.size(), tail.size(), tail) == 0;
}

std::set<std::string> topicsOf(rosbag::Bag& bag) {
  rosbag::View all(bag);
  std::set<std::string> topics;
  for (const auto* c : all.getConnections()) topics.insert(c->topic);
  return topics;
}

// The camera_info messages of one side, by stamp (small: read before the images).
InfoByStamp readInfos(rosbag::Bag& bag, const std::string& topic) {
  InfoByStamp infos;
  rosbag::View view(bag, rosbag::TopicQuery({topic}));
  for (const auto& m : view)
    if (auto info = m.instantiate<sensor_msgs::CameraInfo>()) infos[info->header.stamp] = info;
  return infos;
}

// The camera_info of `stamp`: the one with that stamp, else the latest before it, else the first.
const sensor_msgs::CameraInfo& infoFor(const InfoByStamp& infos, const ros::Time& stamp) {
  auto it = infos.upper_bound(stamp);
  if (it != infos.begin()) --it;
  return *it->second;
}

// One side's raw image, rectified as image_proc's rectify nodelet does.
class Rectifier {
 public:
  Rectifier(InfoByStamp infos, std::string image_topic, std::string info_topic)
      : infos_(std::move(infos)),
        image_topic_(std::move(image_topic)),
        info_topic_(std::move(info_topic)) {
    if (infos_.empty())
      throw core::InputError(image_topic_ + " is raw but " + info_topic_ +
                             " holds no camera_info to rectify it with");
  }

  cv::Mat rectify(const cv::Mat& raw, const ros::Time& stamp) {
    const sensor_msgs::CameraInfo& info = infoFor(infos_, stamp);
    if (info.K[0] == 0.0)
      throw core::InputError(info_topic_ + " is uncalibrated (K = 0): no rectification");
    try {
      model_.fromCameraInfo(info);
      if (model_.reducedResolution() != raw.size())
        throw core::InputError(
            info_topic_ + " describes " + std::to_string(model_.reducedResolution().width) + "x" +
            std::to_string(model_.reducedResolution().height) + " but " + image_topic_ + " is " +
            std::to_string(raw.cols) + "x" + std::to_string(raw.rows));
      cv::Mat rect;
      model_.rectifyImage(raw, rect, cv::INTER_LINEAR);
      return rect;
    } catch (const image_geometry::Exception& e) {
      throw core::InputError(info_topic_ + ": " + e.what());
    }
  }

 private:
  InfoByStamp infos_;
  std::string image_topic_, info_topic_;
  image_geometry::PinholeCameraModel model_;
};

cv::Mat toBgr(const sensor_msgs::ImageConstPtr& msg, const std::string& topic) {
  try {
    return cv_bridge::toCvCopy(msg, "bgr8")->image;
  } catch (const cv_bridge::Exception& e) {  // an encoding with no bgr8 conversion
    throw core::InputError(topic + " (" + msg->encoding + "): " + e.what());
  }
}

long long readPairs(rosbag::Bag& bag, const BagPairOptions& o, const BagTopics& t,
                    const std::function<bool(const BagStereoPair&)>& visit) {
  std::unique_ptr<Rectifier> rect_left, rect_right;
  if (t.raw) {
    const std::string li = parentOf(t.left) + "/camera_info",
                      ri = parentOf(t.right) + "/camera_info";
    rect_left = std::make_unique<Rectifier>(readInfos(bag, li), t.left, li);
    rect_right = std::make_unique<Rectifier>(readInfos(bag, ri), t.right, ri);
  }
  rosbag::View view(bag, rosbag::TopicQuery({t.left, t.right}));
  std::map<ros::Time, sensor_msgs::ImageConstPtr> pending_left, pending_right;
  long long matched = 0, kept = 0;
  for (const auto& m : view) {
    auto img = m.instantiate<sensor_msgs::Image>();
    if (!img) continue;
    const bool is_left = m.getTopic() == t.left;
    auto& mine = is_left ? pending_left : pending_right;
    auto& other = is_left ? pending_right : pending_left;
    const auto it = other.find(img->header.stamp);
    if (it == other.end()) {
      mine[img->header.stamp] = img;
      continue;
    }
    const auto l = is_left ? img : it->second, r = is_left ? it->second : img;
    other.erase(it);
    if (matched++ % o.every) continue;
    BagStereoPair p;
    p.stamp = l->header.stamp;
    p.index = kept;
    p.left = toBgr(l, t.left);
    p.right = toBgr(r, t.right);
    if (t.raw) {
      p.left = rect_left->rectify(p.left, p.stamp);
      p.right = rect_right->rectify(p.right, p.stamp);
    }
    ++kept;
    if (!visit(p) || kept >= o.max_pairs) break;
  }
  return kept;
}

}  // namespace

BagTopics findBagTopics(rosbag::Bag& bag, const BagPairOptions& o) {
  BagTopics t;
  if (!o.left_topic.empty() || !o.right_topic.empty()) {
    if (o.left_topic.empty() || o.right_topic.empty())
      throw core::InputError("give both a left and a right topic, or neither");
    t.left = o.left_topic;
    t.right = o.right_topic;
    t.raw = endsWith(t.left, "/image_raw") && endsWith(t.right, "/image_raw");
    return t;
  }
  const std::set<std::string> topics = topicsOf(bag);
  const std::string ns = o.ns == "/" ? std::string() : o.ns;
  for (const char* name : {"image_rect_color", "image_rect", "image_raw"}) {
    const std::string l = ns + "/left/" + name, r = ns + "/right/" + name;
    if (topics.count(l) && topics.count(r)) {
      t.left = l;
      t.right = r;
      t.raw = std::string(name) == "image_raw";
      return t;
    }
  }
  throw core::InputError("no stereo pair of topics under '" + o.ns +
                         "': expected left/ and right/ image_rect_color, image_rect or image_raw "
                         "(+ camera_info)");
}

long long forEachBagPair(const std::string& path, const BagPairOptions& o,
                         const std::function<bool(const BagStereoPair&)>& visit, BagTopics* used) {
  bool visiting = false;  // the visitor's own errors pass unchanged: they name what they mean
  const auto guarded = [&](const BagStereoPair& p) {
    visiting = true;
    const bool go = visit(p);
    visiting = false;
    return go;
  };
  try {
    rosbag::Bag bag(path, rosbag::bagmode::Read);
    const BagTopics t = findBagTopics(bag, o);
    if (used) *used = t;
    const long long kept = readPairs(bag, o, t, guarded);
    if (kept == 0)
      throw core::InputError("no left/right pair with equal stamps on " + t.left + " and " +
                             t.right);
    return kept;
  } catch (const rosbag::BagException& e) {  // a damaged or foreign file: the user's to fix
    throw core::InputError("bag '" + path + "': " + e.what());
  } catch (const core::InputError& e) {
    if (visiting) throw;
    throw core::InputError("bag '" + path + "': " + e.what());
  }
}

}  // namespace bayes_stereo
