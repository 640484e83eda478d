#pragma once

#include <ros/time.h>
#include <rosbag/bag.h>

#include <functional>
#include <opencv2/core.hpp>
#include <string>

namespace bayes_stereo {

/// \brief Which stereo topics of a bag to read, and how many pairs.
struct BagPairOptions {
  std::string ns = "/stereo";  ///< namespace holding left/ and right/
  /// Explicit image topics (both or neither). A topic named .../image_raw is rectified with the
  /// camera_info beside it; any other is taken as rectified.
  std::string left_topic, right_topic;
  long long every = 1;  ///< keep every N-th matched pair
  long long max_pairs = 100000;
};

/// \brief The topics a read used, and whether the bag's images were rectified on the way.
struct BagTopics {
  std::string left, right;
  bool raw = false;  ///< image_raw + camera_info, rectified here as image_proc would
};

/// \brief One left/right pair with equal header stamps, bgr8, rectified.
struct BagStereoPair {
  ros::Time stamp;
  long long index = 0;  ///< 0, 1, ... among the kept pairs
  cv::Mat left, right;
};

/// \brief The topics read from `path` under `o`. Without explicit topics: NS/{left,right}/
/// image_rect_color, else image_rect (as the node subscribes them), else image_raw with
/// NS/{left,right}/camera_info (a raw driver's bag, e.g. make_bag --euroc). Throws
/// core::InputError naming what the bag lacks; rosbag::BagException for an unreadable file.
BagTopics findBagTopics(rosbag::Bag& bag, const BagPairOptions& o);

/// \brief Calls `visit` for each kept pair of `path` in bag order (every o.every-th left/right
/// pair with equal header stamps, at most o.max_pairs); raw images are debayered or converted to
/// bgr8 (cv_bridge) and rectified with their side's latest camera_info (image_geometry's
/// PinholeCameraModel::rectifyImage, bilinear: image_proc's rectify). `visit` returns false to
/// stop. Returns the pairs kept (>= 1). Throws core::InputError naming the bag and the problem
/// (a bag that cannot be read, no pair with equal stamps, an encoding with no bgr8 conversion, a
/// camera_info that does not fit its image, raw images without camera_info); an InputError of
/// `visit` passes unchanged.
long long forEachBagPair(const std::string& path, const BagPairOptions& o,
                         const std::function<bool(const BagStereoPair&)>& visit,
                         BagTopics* used = nullptr);

}  // namespace bayes_stereo
