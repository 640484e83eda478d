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
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <optional>
#include <regex>
#include <sstream>
#include <string>
#include <vector>

#include "bag_writer.hpp"
#include "synthetic_sequence.hpp"

namespace fs = std::filesystem;
using bayes_stereo::StereoCamera;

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

cv::Size parseSize(const std::string& s) {
  int w = 0, h = 0;
  char x = 0;
  std::istringstream in(s);
  if (!(in >> w >> x >> h) || x != 'x' || w < 8 || h < 8)
    throw std::runtime_error("bad size '" + s + "' (expected WxH, e.g. 320x240)");
  return {w, h};
}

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
    throw std::runtime_error("no stereo pairs found in '" + dir.string() +
                             "' (expected left/ + right/, image_2/ + image_3/ or */im0.png)");
  return out;
}

void writePair(bayes_stereo::StereoBagWriter& bag, const Settings& s, const Pair& p) {
  cv::Mat l = cv::imread(p.left.string(), cv::IMREAD_COLOR);
  cv::Mat r = cv::imread(p.right.string(), cv::IMREAD_COLOR);
  if (l.empty()) throw std::runtime_error("cannot read image '" + p.left.string() + "'");
  if (r.empty()) throw std::runtime_error("cannot read image '" + p.right.string() + "'");
  if (l.size() != r.size())
    throw std::runtime_error("'" + p.left.string() + "' and '" + p.right.string() +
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

}  // namespace

int main(int argc, char** argv) {
  Settings s;
  std::vector<Source> sources;
  try {
    std::vector<std::string> a(argv + 1, argv + argc);
    auto value = [&](size_t& i) -> const std::string& {
      if (i + 1 >= a.size()) throw std::runtime_error(a[i] + " needs a value");
      return a[++i];
    };
    for (size_t i = 0; i < a.size(); ++i) {
      const std::string& k = a[i];
      if (k == "--help" || k == "-h") {
        std::cout << kUsage;
        return 0;
      } else if (k == "--out") {
        s.out = value(i);
      } else if (k == "--ns") {
        s.ns = value(i);
      } else if (k == "--rate") {
        s.rate = std::stod(value(i));
      } else if (k == "--frame-id") {
        s.frame_id = value(i);
      } else if (k == "--size") {
        s.size = parseSize(value(i));
      } else if (k == "--resize") {
        s.resize = parseSize(value(i));
      } else if (k == "--seed") {
        s.seed = std::stoull(value(i));
      } else if (k == "--repeat") {
        s.repeat = std::stoi(value(i));
      } else if (k == "--fx") {
        s.fx = std::stod(value(i));
      } else if (k == "--baseline") {
        s.baseline = std::stod(value(i));
      } else if (k == "--start") {
        s.start = std::stod(value(i));
      } else if (k == "--mono") {
        s.mono = true;
      } else if (k == "--synthetic") {
        sources.push_back({Source::kSynthetic, "", "", std::stoi(value(i))});
      } else if (k == "--pair") {
        const std::string l = value(i);
        sources.push_back({Source::kPair, l, value(i), 0});
      } else if (k == "--euroc") {
        s.euroc = value(i);
      } else if (k == "--frames") {
        s.max_frames = std::stoi(value(i));
      } else if (k == "--dir") {
        sources.push_back({Source::kDir, value(i), "", 0});
      } else {
        throw std::runtime_error("unknown argument '" + k + "'");
      }
    }
    if (s.out.empty()) throw std::runtime_error("--out BAG is required");
    if (!s.euroc.empty()) {
      if (!sources.empty()) throw std::runtime_error("--euroc takes no other source");
      if (s.max_frames < 0) throw std::runtime_error("--frames must be >= 0");
      ros::Time::init();
      const auto rig = bayes_stereo::loadEurocRig(s.euroc, s.frame_id);
      bayes_stereo::StereoBagWriter bag(s.out, s.ns, s.frame_id, 1.0, ros::Time(s.start));
      for (const auto& f : rig.frames) {
        if (s.max_frames > 0 && bag.frames() >= s.max_frames) break;
        const cv::Mat l = cv::imread(f.left, cv::IMREAD_GRAYSCALE);
        const cv::Mat r = cv::imread(f.right, cv::IMREAD_GRAYSCALE);
        if (l.empty() || r.empty())
          throw std::runtime_error("cannot read '" + (l.empty() ? f.left : f.right) + "'");
        bag.writeRaw(l, r, rig.left_info, rig.right_info, f.stamp);
      }
      const int n = bag.frames();
      bag.close();
      std::cout << "make_bag: wrote " << n << " raw EuRoC stereo frames (fx " << rig.left_info.P[0]
                << " px, baseline " << rig.baseline_m << " m) to " << s.out << " under " << s.ns
                << "\n";
      return 0;
    }
    if (sources.empty()) throw std::runtime_error("give at least one source");
    if (!(s.rate > 0)) throw std::runtime_error("--rate must be > 0");
    if (s.repeat < 1) throw std::runtime_error("--repeat must be >= 1");
    if (!(s.baseline > 0)) throw std::runtime_error("--baseline must be > 0 m");

    ros::Time::init();
    bayes_stereo::StereoBagWriter bag(s.out, s.ns, s.frame_id, s.rate, ros::Time(s.start));
    for (const Source& src : sources) {
      if (src.kind == Source::kSynthetic) {
        if (src.n < 1) throw std::runtime_error("--synthetic N needs N >= 1");
        const bayes_stereo::SyntheticSequence seq(s.size.width, s.size.height, s.seed);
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
  } catch (const std::exception& e) {
    std::cerr << "make_bag: error: " << e.what() << "\n" << kUsage;
    return 2;
  }
  return 0;
}
