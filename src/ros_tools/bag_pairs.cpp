// bag_pairs: extracts the rectified stereo pairs of a rosbag (the node's input topics) into two
// folders of PNGs matched by file name, for `adapt --pairs OUT/left,OUT/right`.
#include <cv_bridge/cv_bridge.h>
#include <rosbag/bag.h>
#include <rosbag/view.h>
#include <sensor_msgs/Image.h>

#include <filesystem>
#include <iomanip>
#include <iostream>
#include <map>
#include <opencv2/imgcodecs.hpp>
#include <sstream>
#include <string>

#include "bayes_stereo/lab/cli_args.hpp"

namespace fs = std::filesystem;
using bayes_stereo::core::CliArgs;

namespace {
const char* kUsage = R"(usage: bag_pairs --bag BAG --out DIR [options]
Writes DIR/left/NNNNNN.png and DIR/right/NNNNNN.png for every left/right image pair with equal
header stamps (bgr8), ready for `adapt --pairs DIR/left,DIR/right`.
options:
  --ns NS          topic namespace (default /stereo): NS/left/image_rect and NS/right/image_rect
  --left TOPIC     left image topic (overrides --ns)
  --right TOPIC    right image topic (overrides --ns)
  --every N        keep every N-th pair (default 1)
  --max N          stop after N pairs (default 100000)
)";
}  // namespace

int main(int argc, char** argv) {
  if (CliArgs::wantsHelp(argc, argv)) {
    std::cout << kUsage;
    return 0;
  }
  std::string bag_path, out, left_topic, right_topic;
  long long every = 1, max_pairs = 100000;
  try {
    CliArgs a(argc, argv, {"--bag", "--out", "--ns", "--left", "--right", "--every", "--max"}, {});
    bag_path = a.str("--bag");
    out = a.str("--out");
    const std::string ns = a.str("--ns", "/stereo");
    left_topic = a.str("--left", ns + "/left/image_rect");
    right_topic = a.str("--right", ns + "/right/image_rect");
    every = a.integer("--every", 1, 1, 1000000);
    max_pairs = a.integer("--max", 100000, 1, 1000000);
    fs::create_directories(fs::path(out) / "left");
    fs::create_directories(fs::path(out) / "right");
  } catch (const std::exception& e) {
    std::cerr << "bag_pairs: " << e.what() << "\n";
    return 2;
  }
  try {
    rosbag::Bag bag(bag_path, rosbag::bagmode::Read);
    rosbag::View view(bag, rosbag::TopicQuery({left_topic, right_topic}));
    std::map<ros::Time, sensor_msgs::ImageConstPtr> pending_left, pending_right;
    long long matched = 0, written = 0;
    for (const auto& m : view) {
      auto img = m.instantiate<sensor_msgs::Image>();
      if (!img) continue;
      const bool is_left = m.getTopic() == left_topic;
      auto& mine = is_left ? pending_left : pending_right;
      auto& other = is_left ? pending_right : pending_left;
      const auto it = other.find(img->header.stamp);
      if (it == other.end()) {
        mine[img->header.stamp] = img;
        continue;
      }
      const auto l = is_left ? img : it->second, r = is_left ? it->second : img;
      other.erase(it);
      if (matched++ % every) continue;
      std::ostringstream name;
      name << std::setw(6) << std::setfill('0') << written << ".png";
      for (const auto& [msg, side] : {std::pair{l, "left"}, std::pair{r, "right"}}) {
        const auto cv = cv_bridge::toCvCopy(msg, "bgr8");
        const auto path = (fs::path(out) / side / name.str()).string();
        if (!cv::imwrite(path, cv->image)) throw std::runtime_error("cannot write " + path);
      }
      if (++written >= max_pairs) break;
    }
    if (written == 0)
      throw std::runtime_error("no left/right pair with equal stamps on " + left_topic + " and " +
                               right_topic);
    std::cout << "bag_pairs: " << written << " pairs in " << out << "\n";
    return 0;
  } catch (const std::exception& e) {
    std::cerr << "bag_pairs: " << std::string(e.what()).substr(0, 300) << "\n";
    return 2;
  }
}
