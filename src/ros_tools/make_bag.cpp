// make_bag: writes a rosbag of rectified stereo (left/right image_rect + camera_info at a chosen
// rate) so anyone can try bayes_stereo without hardware. Sources, appended in command-line order:
//   --synthetic N          N frames of the moving-camera synthetic sequence
//   --pair LEFT RIGHT      one rectified image pair (repeatable)
//   --dir FOLDER           a dataset folder: left/ + right/ (matching file names), KITTI
//                          image_2/ + image_3/, or Middlebury scenes (*/im0.png, im1.png,
//                          calib.txt)
//   --euroc MAV0           a raw EuRoC MAV recording (cam0/cam1 + sensor.yaml): image_raw and
//                          the rectifying camera_info, at its own stamps (alone, no other source)
// Run with --help for the options.
#include <ros/time.h>

#include <algorithm>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <limits>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <optional>
#include <regex>
#include <set>
#include <sstream>
#include <string>
#include <vector>

#include "bag_writer.hpp"
#include "bayes_stereo/lab/cli_args.hpp"
#include "bayes_stereo/lab/synthetic_sequence.hpp"
#include "bayes_stereo/runtime/error.hpp"

namespace fs = std::filesystem;
namespace core = bayes_stereo::core;
using core::CliArgs;
using core::StereoCamera;

namespace {

const char* kUsage = R"(usage: make_bag --out BAG [options] SOURCES...
sources (appended in order):
  --synthetic N            N frames of the synthetic moving-camera sequence (size: --size)
  --pair LEFT RIGHT        a rectified image pair (repeatable)
  --dir FOLDER             left/ + right/, image_2/ + image_3/ (KITTI) or Middlebury */im0.png im1.png
  --euroc MAV0             raw EuRoC MAV stereo (mav0/cam0, cam1 with sensor.yaml): writes
                           NS/left/image_raw + camera_info (K, D, R, P rectifying the pair), right
                           likewise, at the recording's own stamps; --frames N keeps the first N
options:
  --ns NS                  topic namespace (default /stereo): NS/left/image_rect, NS/left/camera_info, ...
  --rate HZ                frame rate of the stamps (default 10)
  --frame-id ID            header frame_id (default stereo_optical)
  --size WxH               synthetic size (default 320x240)
  --seed S                 synthetic scene seed (default 0)
  --resize WxH             resize pairs from --pair/--dir to WxH (camera scaled accordingly)
  --repeat K               write each --pair/--dir pair K times (default 1)
  --fx PX --baseline M     camera of --pair/--dir pairs without calibration (default fx = 0.9 width,
                           baseline 0.1 m; Middlebury calib.txt is read when present)
  --mono                   write mono8 instead of bgr8
  --frames N               --euroc: at most N frames (default all)
  --start SEC              first stamp, s since the epoch (default 1e9)
bounds: --synthetic 1..1e6, --repeat 1..1e4, --frames 0..1e8 (0: all), --rate 0.001..1e4 Hz,
  --size/--resize 8..8192 px a side, --start 0..4e9 s
)";

struct Settings {
  std::string out, ns = "/stereo", frame_id = "stereo_optical";
  double rate = 10.0, fx = 0.0, baseline = 0.1, start = 1e9;
  cv::Size size{320, 240}, resize{0, 0};
  std::uint64_t seed = 0;
  int repeat = 1, max_frames = 0;
  bool mono = false;
  std::string euroc;
};

struct Source {
  enum Kind { kSynthetic, kPair, kDir } kind;
  std::string a, b;
  int n = 0;
};

bool isImage(const fs::path& p) {
  std::string e = p.extension().string();
  std::transform(e.begin(), e.end(), e.begin(), ::tolower);
  return e == ".png" || e == ".jpg" || e == ".jpeg" || e == ".ppm" || e == ".pgm" || e == ".bmp";
}

std::vector<fs::path> images(const fs::path& dir) {
  std::vector<fs::path> out;
  for (const auto& e : fs::directory_iterator(dir))
    if (e.is_regular_file() && isImage(e.path())) out.push_back(e.path());
  std::sort(out.begin(), out.end());
  return out;
}

struct Pair {
  fs::path left, right;
  std::optional<StereoCamera> camera;  // from a calibration file
};

// Middlebury calib.txt: cam0=[f 0 cx; 0 f cy; 0 0 1], baseline=<mm>.
std::optional<StereoCamera> readMiddleburyCalib(const fs::path& file) {
  std::ifstream in(file);
  if (!in) return std::nullopt;
  StereoCamera c;
  std::string line;
  bool have_cam = false, have_base = false;
  std::smatch m;
  while (std::getline(in, line)) {
    if (std::regex_search(
            line, m,
            std::regex(
                R"(cam0=\[\s*([0-9.eE+-]+)\s+0\s+([0-9.eE+-]+);\s*0\s+[0-9.eE+-]+\s+([0-9.eE+-]+))"))) {
      c.fx = std::stod(m[1]);
      c.cx = std::stod(m[2]);
      c.cy = std::stod(m[3]);
      have_cam = true;
    } else if (std::regex_search(line, m, std::regex(R"(baseline=([0-9.eE+-]+))"))) {
      c.baseline = std::stod(m[1]) / 1000.0;
      have_base = true;
    }
  }
  if (!have_cam || !have_base) return std::nullopt;
  return c;
}

std::vector<Pair> datasetPairs(const fs::path& dir) {
  std::vector<Pair> out;
  auto matched = [&](const fs::path& l, const fs::path& r) {
    for (const auto& lp : images(l)) {
      const fs::path rp = r / lp.filename();
      if (fs::exists(rp)) out.push_back({lp, rp, std::nullopt});
    }
  };
  if (fs::is_directory(dir / "left") && fs::is_directory(dir / "right")) {
    matched(dir / "left", dir / "right");
  } else if (fs::is_directory(dir / "image_2") && fs::is_directory(dir / "image_3")) {
    matched(dir / "image_2", dir / "image_3");
  } else {
    std::vector<fs::path> scenes;
    if (fs::exists(dir / "im0.png")) scenes.push_back(dir);
    for (const auto& e : fs::directory_iterator(dir))
      if (e.is_directory() && fs::exists(e.path() / "im0.png")) scenes.push_back(e.path());
    std::sort(scenes.begin(), scenes.end());
    for (const auto& s : scenes)
      if (fs::exists(s / "im1.png"))
        out.push_back({s / "im0.png", s / "im1.png", readMiddleburyCalib(s / "calib.txt")});
  }
  if (out.empty())
    throw core::InputError("no stereo pairs found in '" + dir.string() +
                           "' (expected left/ + right/, image_2/ + image_3/ or */im0.png)");
  return out;
}

void writePair(bayes_stereo::StereoBagWriter& bag, const Settings& s, const Pair& p) {
  cv::Mat l = cv::imread(p.left.string(), cv::IMREAD_COLOR);
  cv::Mat r = cv::imread(p.right.string(), cv::IMREAD_COLOR);
  if (l.empty()) throw core::InputError("cannot read image '" + p.left.string() + "'");
  if (r.empty()) throw core::InputError("cannot read image '" + p.right.string() + "'");
  if (l.size() != r.size())
    throw core::InputError("'" + p.left.string() + "' and '" + p.right.string() +
                           "' differ in size");
  StereoCamera c;
  if (p.camera) {
    c = *p.camera;
  } else {
    c.fx = s.fx > 0 ? s.fx : 0.9 * l.cols;
    c.cx = (l.cols - 1) / 2.0;
    c.cy = (l.rows - 1) / 2.0;
    c.baseline = s.baseline;
  }
  if (s.resize.width > 0) {
    const double sx = static_cast<double>(s.resize.width) / l.cols;
    const double sy = static_cast<double>(s.resize.height) / l.rows;
    cv::resize(l, l, s.resize, 0, 0, cv::INTER_AREA);
    cv::resize(r, r, s.resize, 0, 0, cv::INTER_AREA);
    c.fx *= sx;  // square pixels assumed; fy follows fx
    c.cx = (c.cx + 0.5) * sx - 0.5;
    c.cy = (c.cy + 0.5) * sy - 0.5;
  }
  if (s.mono) {
    cv::cvtColor(l, l, cv::COLOR_BGR2GRAY);
    cv::cvtColor(r, r, cv::COLOR_BGR2GRAY);
  }
  for (int k = 0; k < s.repeat; ++k) bag.write(l, r, c);
}

// --pair takes two values (LEFT RIGHT) and CliArgs one per flag, and the sources go into the bag
// in command-line order, which CliArgs does not keep across flags. So before CliArgs parses, each
// `--pair L R` becomes `--pair L --pair R` (all("--pair") then lists L1 R1 L2 R2 ...) and the
// order of the source flags is noted.
struct SplitArgs {
  std::vector<std::string> args;    // argv with every --pair split
  std::vector<Source::Kind> order;  // one entry per --synthetic / --pair / --dir, in order
};

const std::set<std::string> kValueFlags = {
    "--out", "--ns",       "--rate",  "--frame-id",  "--size", "--resize", "--seed",  "--repeat",
    "--fx",  "--baseline", "--start", "--synthetic", "--pair", "--dir",    "--euroc", "--frames"};

SplitArgs splitPairs(int argc, char** argv) {
  SplitArgs out;
  for (int i = 0; i < argc; ++i) {
    const std::string k = argv[i];
    if (i == 0 || !kValueFlags.count(k)) {  // the program, a switch, or one CliArgs rejects
      out.args.push_back(k);
      continue;
    }
    if (k == "--pair") {
      if (i + 2 >= argc) throw core::ConfigError("flag --pair needs two values (LEFT RIGHT)");
      out.args.insert(out.args.end(), {k, argv[i + 1], k, argv[i + 2]});
      out.order.push_back(Source::kPair);
      i += 2;
      continue;
    }
    if (k == "--synthetic") out.order.push_back(Source::kSynthetic);
    if (k == "--dir") out.order.push_back(Source::kDir);
    out.args.push_back(k);
    if (i + 1 < argc) out.args.push_back(argv[++i]);  // else CliArgs says it needs a value
  }
  return out;
}

// As CliArgs::integer(flag, 0, lo, hi) (same checks and messages) for one value of a repeatable
// flag: integer() reads the last value only.
long long boundedValue(const std::string& flag, std::string value, long long lo, long long hi) {
  std::string program = "make_bag", name = flag;
  char* args[] = {program.data(), name.data(), value.data()};
  return CliArgs(3, args, {flag}, {}).integer(flag, 0, lo, hi);
}

// Every flag is checked here, before the bag is opened: ConfigError or InputError names the flag.
void parseArgs(int argc, char** argv, Settings& s, std::vector<Source>& sources) {
  SplitArgs split = splitPairs(argc, argv);
  std::vector<char*> ptrs;
  for (auto& arg : split.args) ptrs.push_back(arg.data());
  const CliArgs a(static_cast<int>(ptrs.size()), ptrs.data(), kValueFlags, {"--mono"});
  s.out = a.str("--out");
  if (s.out.empty()) throw core::ConfigError("--out is empty");
  s.ns = a.str("--ns", s.ns);
  s.frame_id = a.str("--frame-id", s.frame_id);
  s.rate = a.real("--rate", s.rate, 1e-3, 1e4);
  if (a.has("--size")) s.size = core::parseSize("--size", a.str("--size"), 8, 8192);
  if (a.has("--resize")) s.resize = core::parseSize("--resize", a.str("--resize"), 8, 8192);
  s.seed =
      static_cast<std::uint64_t>(a.integer("--seed", 0, 0, std::numeric_limits<long long>::max()));
  s.repeat = static_cast<int>(a.integer("--repeat", s.repeat, 1, 10000));
  s.fx = a.real("--fx", s.fx, 0.0, 1e7);  // 0: 0.9 x the image width
  s.baseline = a.real("--baseline", s.baseline, 1e-6, 1e3);
  s.start = a.real("--start", s.start, 0.0, 4e9);  // ros::Time holds 32-bit seconds
  s.mono = a.has("--mono");
  s.euroc = a.str("--euroc", "");
  s.max_frames = static_cast<int>(a.integer("--frames", 0, 0, 100'000'000));  // 0: all
  const auto synthetic = a.all("--synthetic"), pairs = a.all("--pair"), dirs = a.all("--dir");
  size_t next_synthetic = 0, next_pair = 0, next_dir = 0;
  for (Source::Kind kind : split.order) {
    if (kind == Source::kSynthetic) {
      const auto n = boundedValue("--synthetic", synthetic[next_synthetic++], 1, 1'000'000);
      sources.push_back({Source::kSynthetic, "", "", static_cast<int>(n)});
    } else if (kind == Source::kPair) {
      sources.push_back({Source::kPair, pairs[next_pair], pairs[next_pair + 1], 0});
      next_pair += 2;
    } else {
      sources.push_back({Source::kDir, dirs[next_dir++], "", 0});
    }
    // Missing inputs are found before the bag is created (and without OpenCV's own warnings).
    const Source& src = sources.back();
    if (src.kind == Source::kPair) {
      for (const std::string& image : {src.a, src.b})
        if (!fs::is_regular_file(image))
          throw core::InputError("--pair: image '" + image + "' does not exist");
    } else if (src.kind == Source::kDir && !fs::is_directory(src.a)) {
      throw core::InputError("--dir '" + src.a + "' is not a folder");
    }
  }
  if (!s.euroc.empty() && !sources.empty())
    throw core::ConfigError("--euroc takes no other source");
  if (s.euroc.empty() && sources.empty())
    throw core::ConfigError("give at least one source (--synthetic, --pair, --dir or --euroc)");
  core::ensureWritableFile("--out", s.out);  // before the work, not after it
}

// --euroc: raw frames and the rectifying camera_info at the recording's own stamps.
void writeEuroc(const Settings& s) {
  ros::Time::init();
  const auto rig = bayes_stereo::loadEurocRig(s.euroc, s.frame_id);
  bayes_stereo::StereoBagWriter bag(s.out, s.ns, s.frame_id, 1.0, ros::Time(s.start));
  for (const auto& f : rig.frames) {
    if (s.max_frames > 0 && bag.frames() >= s.max_frames) break;
    const cv::Mat l = cv::imread(f.left, cv::IMREAD_GRAYSCALE);
    const cv::Mat r = cv::imread(f.right, cv::IMREAD_GRAYSCALE);
    if (l.empty() || r.empty())
      throw core::InputError("cannot read '" + (l.empty() ? f.left : f.right) + "'");
    bag.writeRaw(l, r, rig.left_info, rig.right_info, f.stamp);
  }
  const int n = bag.frames();
  bag.close();
  std::cout << "make_bag: wrote " << n << " raw EuRoC stereo frames (fx " << rig.left_info.P[0]
            << " px, baseline " << rig.baseline_m << " m) to " << s.out << " under " << s.ns
            << "\n";
}

void writeSources(const Settings& s, const std::vector<Source>& sources) {
  ros::Time::init();
  bayes_stereo::StereoBagWriter bag(s.out, s.ns, s.frame_id, s.rate, ros::Time(s.start));
  for (const Source& src : sources) {
    if (src.kind == Source::kSynthetic) {
      const core::SyntheticSequence seq(s.size.width, s.size.height, s.seed);
      for (int i = 0; i < src.n; ++i) {
        auto f = seq.frame(i);
        if (s.mono) {
          cv::cvtColor(f.left, f.left, cv::COLOR_BGR2GRAY);
          cv::cvtColor(f.right, f.right, cv::COLOR_BGR2GRAY);
        }
        bag.write(f.left, f.right, seq.camera());
      }
    } else if (src.kind == Source::kPair) {
      writePair(bag, s, {src.a, src.b, std::nullopt});
    } else {
      for (const Pair& p : datasetPairs(src.a)) writePair(bag, s, p);
    }
  }
  const int n = bag.frames();
  bag.close();
  std::cout << "make_bag: wrote " << n << " stereo frames at " << s.rate << " Hz (" << n / s.rate
            << " s) to " << s.out << " under " << s.ns << "\n";
}

}  // namespace

int main(int argc, char** argv) {
  // -h as well as --help (runToolMain answers --help).
  if (std::find(argv + 1, argv + argc, std::string("-h")) != argv + argc) {
    std::cout << kUsage;
    return 0;
  }
  return core::runToolMain(
      "make_bag", argc, argv, [] { std::cout << kUsage; },
      [&]() -> int {
        Settings s;
        std::vector<Source> sources;
        parseArgs(argc, argv, s, sources);
        if (!s.euroc.empty())
          writeEuroc(s);
        else
          writeSources(s, sources);
        return 0;
      },
      "lower --size or --resize");
}
