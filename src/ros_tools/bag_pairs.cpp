// bag_pairs: extracts the rectified stereo pairs of a rosbag (the node's input topics) into two
// folders of PNGs matched by file name, for `adapt --pairs OUT/left,OUT/right`.
#include <cv_bridge/cv_bridge.h>
#include <rosbag/bag.h>
#include <rosbag/exceptions.h>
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
#include "bayes_stereo/runtime/error.hpp"

namespace fs = std::filesystem;
namespace core = bayes_stereo::core;
using core::CliArgs;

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
void usage() { std::cout << kUsage; }

struct Settings {
  std::string bag_path, out, left_topic, right_topic;
  long long every = 1, max_pairs = 100000;
};

// Every flag is checked here, and --bag and --out before the work: ConfigError or InputError
// names the flag.
Settings readSettings(int argc, char** argv) {
  const CliArgs a(argc, argv, {"--bag", "--out", "--ns", "--left", "--right", "--every", "--max"},
                  {});
  Settings s;
  s.bag_path = a.str("--bag");
  s.out = a.str("--out");
  const std::string ns = a.str("--ns", "/stereo");
  s.left_topic = a.str("--left", ns + "/left/image_rect");
  s.right_topic = a.str("--right", ns + "/right/image_rect");
  s.every = a.integer("--every", 1, 1, 1000000);
  s.max_pairs = a.integer("--max", 100000, 1, 1000000);
  if (!fs::is_regular_file(s.bag_path))
    throw core::InputError("--bag '" + s.bag_path + "' " +
                           (fs::exists(s.bag_path) ? "is not a file" : "does not exist"));
  for (const char* side : {"left", "right"})
    core::ensureWritableDir("--out", (fs::path(s.out) / side).string());
  return s;
}

// The pairs of the bag with equal stamps, every s.every-th written; returns how many.
long long writePairs(const Settings& s) {
  const std::string &bag_path = s.bag_path, &out = s.out;
  const std::string &left_topic = s.left_topic, &right_topic = s.right_topic;
  const long long every = s.every, max_pairs = s.max_pairs;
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
      if (!cv::imwrite(path, cv->image)) throw core::InputError("cannot write " + path);
    }
    if (++written >= max_pairs) break;
  }
  return written;
}

}  // namespace

int main(int argc, char** argv) {
  return core::runToolMain("bag_pairs", argc, argv, usage, [&]() -> int {
    const Settings s = readSettings(argc, argv);
    long long written = 0;
    try {
      written = writePairs(s);
    } catch (const rosbag::BagException& e) {  // a damaged or foreign file: the user's to fix
      throw core::InputError("--bag '" + s.bag_path + "': " + e.what());
    } catch (const cv_bridge::Exception& e) {  // an image encoding with no bgr8 conversion
      throw core::InputError("--bag '" + s.bag_path + "': " + e.what());
    }
    if (written == 0)
      throw core::InputError("no left/right pair with equal stamps on " + s.left_topic + " and " +
                             s.right_topic);
    std::cout << "bag_pairs: " << written << " pairs in " << s.out << "\n";
    return 0;
  });
}
