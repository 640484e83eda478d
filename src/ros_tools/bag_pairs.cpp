// bag_pairs: extracts the stereo pairs of a rosbag (the node's rectified input topics, or a raw
// driver's image_raw + camera_info, rectified on the way) into two folders of PNGs matched by
// file name, for `adapt --pairs OUT/left,OUT/right`.
#include <rosbag/bag.h>

#include <filesystem>
#include <iomanip>
#include <iostream>
#include <opencv2/imgcodecs.hpp>
#include <sstream>
#include <string>

#include "bag_reader.hpp"
#include "bayes_stereo/lab/cli_args.hpp"
#include "bayes_stereo/runtime/error.hpp"

namespace fs = std::filesystem;
namespace core = bayes_stereo::core;
using bayes_stereo::BagPairOptions;
using bayes_stereo::BagStereoPair;
using bayes_stereo::BagTopics;
using bayes_stereo::forEachBagPair;
using core::CliArgs;

namespace {
const char* kUsage = R"(usage: bag_pairs --bag BAG --out DIR [options]
Writes DIR/left/NNNNNN.png and DIR/right/NNNNNN.png for every left/right image pair with equal
header stamps (bgr8, rectified), ready for `adapt --pairs DIR/left,DIR/right` (or give the bag
to `adapt --bag` directly).
options:
  --ns NS          topic namespace (default /stereo): NS/left|right/image_rect_color, else
                   image_rect (as the node subscribes), else image_raw rectified with
                   NS/left|right/camera_info as image_proc would (a raw driver's bag)
  --left TOPIC     left image topic (overrides --ns; .../image_raw: rectified with the
                   camera_info beside it)
  --right TOPIC    right image topic (with --left)
  --every N        keep every N-th pair (default 1)
  --max N          stop after N pairs (default 100000)
)";
void usage() { std::cout << kUsage; }

struct Settings {
  std::string bag_path, out;
  BagPairOptions read;
};

// Every flag is checked here, and --bag and --out before the work: ConfigError or InputError
// names the flag.
Settings readSettings(int argc, char** argv) {
  const CliArgs a(argc, argv, {"--bag", "--out", "--ns", "--left", "--right", "--every", "--max"},
                  {});
  Settings s;
  s.bag_path = a.str("--bag");
  s.out = a.str("--out");
  s.read.ns = a.str("--ns", "/stereo");
  s.read.left_topic = a.str("--left", "");
  s.read.right_topic = a.str("--right", "");
  if (s.read.left_topic.empty() != s.read.right_topic.empty())
    throw core::ConfigError("--left and --right go together");
  s.read.every = a.integer("--every", 1, 1, 1000000);
  s.read.max_pairs = a.integer("--max", 100000, 1, 1000000);
  if (!fs::is_regular_file(s.bag_path))
    throw core::InputError("--bag '" + s.bag_path + "' " +
                           (fs::exists(s.bag_path) ? "is not a file" : "does not exist"));
  for (const char* side : {"left", "right"})
    core::ensureWritableDir("--out", (fs::path(s.out) / side).string());
  return s;
}

// The kept pairs of the bag, written as PNGs; returns how many.
long long writePairs(const Settings& s, BagTopics& used) {
  return forEachBagPair(
      s.bag_path, s.read,
      [&](const BagStereoPair& p) {
        std::ostringstream name;
        name << std::setw(6) << std::setfill('0') << p.index << ".png";
        for (const auto& [image, side] :
             {std::pair{&p.left, "left"}, std::pair{&p.right, "right"}}) {
          const auto path = (fs::path(s.out) / side / name.str()).string();
          if (!cv::imwrite(path, *image)) throw core::InputError("cannot write " + path);
        }
        return true;
      },
      &used);
}

}  // namespace

int main(int argc, char** argv) {
  return core::runToolMain("bag_pairs", argc, argv, usage, [&]() -> int {
    const Settings s = readSettings(argc, argv);
    BagTopics used;
    const long long written = writePairs(s, used);
    std::cout << "bag_pairs: " << written << " pairs in " << s.out << " from " << used.left
              << " and " << used.right << (used.raw ? " (raw, rectified with camera_info)" : "")
              << "\n";
    return 0;
  });
}
