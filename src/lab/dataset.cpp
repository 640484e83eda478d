#include "bayes_stereo/lab/dataset.hpp"

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <map>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <sstream>

#include "bayes_stereo/lab/pfm_io.hpp"
#include "bayes_stereo/runtime/error.hpp"

namespace bayes_stereo::core {

namespace fs = std::filesystem;

namespace {

// ---------------------------------------------------------------------------------------------
// File helpers: every failure names the file.
// ---------------------------------------------------------------------------------------------

bool isFile(const fs::path& p) {
  std::error_code ec;
  return fs::is_regular_file(p, ec);
}

bool isDir(const fs::path& p) {
  std::error_code ec;
  return fs::is_directory(p, ec);
}

cv::Mat readImageFile(const std::string& path, int flags) {
  if (!isFile(path)) throw InputError("missing file '" + path + "'");
  cv::Mat m;
  try {
    m = cv::imread(path, flags);
  } catch (const cv::Exception& e) {
    throw InputError("cannot decode image '" + path + "': " + e.what());
  }
  if (m.empty()) throw InputError("cannot decode image '" + path + "'");
  return m;
}

cv::Mat readColour(const std::string& path) { return readImageFile(path, cv::IMREAD_COLOR); }

// Single-channel 8-bit (masks; palette PNGs such as Tsukuba's nonocc.png become grey).
cv::Mat readGrey8(const std::string& path) { return readImageFile(path, cv::IMREAD_GRAYSCALE); }

void requireSize(const cv::Mat& m, cv::Size size, const std::string& path,
                 const std::string& against) {
  if (m.size() != size)
    throw InputError("'" + path + "' is " + std::to_string(m.cols) + "x" + std::to_string(m.rows) +
                     " but '" + against + "' is " + std::to_string(size.width) + "x" +
                     std::to_string(size.height));
}

std::vector<fs::path> sortedSubdirs(const fs::path& dir) {
  std::vector<fs::path> out;
  std::error_code ec;
  for (const auto& e : fs::directory_iterator(dir, ec))
    if (e.is_directory(ec)) out.push_back(e.path());
  std::sort(out.begin(), out.end());
  return out;
}

// ---------------------------------------------------------------------------------------------
// A dataset as a list of file sets; the kinds differ only in how they find and decode them.
// ---------------------------------------------------------------------------------------------

enum class GtFormat {
  kPfmInfUnknown,  // Middlebury 2014: +inf (any non-finite) = unknown
  kPfmSceneFlow,   // FlyingThings3D: valid = 0 < d < 192
  kPfmDense,       // synthetic: every finite value valid
  kPng8,           // Middlebury 2001-2006: d = v / scale, 0 = unknown
  kPng16,          // KITTI: d = v / 256, 0 = unknown
};

enum class MaskFormat {
  kNone,
  kMiddEval3,           // mask0nocc.png: 255 = non-occluded, 128 = occluded, 0 = no GT
  kEvaluate255,         // v2 evaluation mask (Tsukuba nonocc.png): white = evaluate
  kKittiNoc,            // disp_noc: 16-bit, > 0 = non-occluded GT
  kSyntheticOcclusion,  // occlusion.png: 255 = occluded, 0 = visible
};

struct Entry {
  std::string name;
  std::string left, right, gt;
  GtFormat gt_format = GtFormat::kPfmDense;
  double scale = 1.0;  // kPng8 divisor
  std::string mask;
  MaskFormat mask_format = MaskFormat::kNone;
  std::string calib;  // Middlebury 2014 only
};

class FileListDataset : public Dataset {
 public:
  FileListDataset(std::string kind, std::vector<Entry> entries)
      : kind_(std::move(kind)), entries_(std::move(entries)) {
    std::sort(entries_.begin(), entries_.end(),
              [](const Entry& a, const Entry& b) { return a.name < b.name; });
  }

  std::string kind() const override { return kind_; }
  size_t size() const override { return entries_.size(); }
  std::string name(size_t i) const override { return entry(i).name; }
  DatasetSample load(size_t i) const override;

 private:
  const Entry& entry(size_t i) const {
    if (i >= entries_.size())
      throw InputError(kind_ + " dataset: index " + std::to_string(i) + " out of range (size " +
                       std::to_string(entries_.size()) + ")");
    return entries_[i];
  }

  std::string kind_;
  std::vector<Entry> entries_;
};

// The ground truth of e into s.disparity (px, 0 where unknown) and s.valid (255 = known), size
// checked against the left image's.
void readGroundTruth(const Entry& e, cv::Size size, DatasetSample& s) {
  switch (e.gt_format) {
    case GtFormat::kPfmInfUnknown:
    case GtFormat::kPfmSceneFlow:
    case GtFormat::kPfmDense: {
      cv::Mat d = readPfm(e.gt);
      if (d.type() != CV_32FC1)
        throw InputError("'" + e.gt + "' is a colour PFM; expected a single-channel disparity");
      requireSize(d, size, e.gt, e.left);
      s.valid = cv::Mat::zeros(size, CV_8UC1);
      for (int y = 0; y < d.rows; ++y) {
        float* dr = d.ptr<float>(y);
        uchar* v = s.valid.ptr<uchar>(y);
        for (int x = 0; x < d.cols; ++x) {
          bool ok = std::isfinite(dr[x]);
          if (e.gt_format == GtFormat::kPfmSceneFlow) ok = ok && dr[x] > 0.0f && dr[x] < 192.0f;
          v[x] = ok ? 255 : 0;
          if (!ok) dr[x] = 0.0f;
        }
      }
      s.disparity = d;
      break;
    }
    case GtFormat::kPng8:
    case GtFormat::kPng16: {
      const cv::Mat raw = readImageFile(e.gt, cv::IMREAD_UNCHANGED);
      const int want = e.gt_format == GtFormat::kPng8 ? CV_8UC1 : CV_16UC1;
      if (raw.type() != want)
        throw InputError("'" + e.gt + "' is " + cv::typeToString(raw.type()) + "; expected a " +
                         (want == CV_8UC1 ? "8" : "16") + "-bit grey disparity image");
      requireSize(raw, size, e.gt, e.left);
      const double scale = e.gt_format == GtFormat::kPng8 ? e.scale : 256.0;
      raw.convertTo(s.disparity, CV_32FC1, 1.0 / scale);
      s.valid = raw > 0;
      break;
    }
  }
}

// The non-occlusion mask of e (if any) into s.nonoccluded, within s.valid, size checked against
// the left image's.
void readNonOccludedMask(const Entry& e, cv::Size size, DatasetSample& s) {
  switch (e.mask_format) {
    case MaskFormat::kNone:
      break;
    case MaskFormat::kMiddEval3:
    case MaskFormat::kEvaluate255:
    case MaskFormat::kSyntheticOcclusion: {
      const cv::Mat m = readGrey8(e.mask);
      requireSize(m, size, e.mask, e.left);
      if (e.mask_format == MaskFormat::kMiddEval3)
        s.nonoccluded = (m == 255) & s.valid;
      else if (e.mask_format == MaskFormat::kEvaluate255)
        s.nonoccluded = (m > 127) & s.valid;
      else
        s.nonoccluded = (m == 0) & s.valid;
      break;
    }
    case MaskFormat::kKittiNoc: {
      const cv::Mat raw = readImageFile(e.mask, cv::IMREAD_UNCHANGED);
      if (raw.type() != CV_16UC1)
        throw InputError("'" + e.mask + "' is " + cv::typeToString(raw.type()) +
                         "; expected a 16-bit grey disparity image");
      requireSize(raw, size, e.mask, e.left);
      s.nonoccluded = (raw > 0) & s.valid;
      break;
    }
  }
}

DatasetSample FileListDataset::load(size_t i) const {
  const Entry& e = entry(i);
  DatasetSample s;
  s.name = e.name;
  s.left = readColour(e.left);
  s.right = readColour(e.right);
  const cv::Size size = s.left.size();
  requireSize(s.right, size, e.right, e.left);
  if (!e.calib.empty()) {
    const MiddleburyCalib calib = readMiddleburyCalib(e.calib);
    if (calib.width != size.width || calib.height != size.height)
      throw InputError("'" + e.calib + "' says width=" + std::to_string(calib.width) +
                       " height=" + std::to_string(calib.height) + " but '" + e.left + "' is " +
                       std::to_string(size.width) + "x" + std::to_string(size.height));
    s.ndisp = calib.ndisp;
  }
  readGroundTruth(e, size, s);
  readNonOccludedMask(e, size, s);
  return s;
}

// ---------------------------------------------------------------------------------------------
// Scanners, one per kind.
// ---------------------------------------------------------------------------------------------

std::vector<Entry> scanMiddlebury2014(const fs::path& root) {
  std::vector<fs::path> scenes;
  if (isFile(root / "im0.png")) scenes.push_back(root);
  for (const fs::path& d1 : sortedSubdirs(root)) {
    if (isFile(d1 / "im0.png")) scenes.push_back(d1);
    for (const fs::path& d2 : sortedSubdirs(d1))
      if (isFile(d2 / "im0.png")) scenes.push_back(d2);
  }
  std::vector<Entry> out;
  for (const fs::path& dir : scenes) {
    Entry e;
    e.name = dir == root ? dir.filename().string() : fs::relative(dir, root).generic_string();
    e.left = (dir / "im0.png").string();
    e.right = (dir / "im1.png").string();
    e.gt = (dir / "disp0GT.pfm").string();
    e.gt_format = GtFormat::kPfmInfUnknown;
    e.calib = (dir / "calib.txt").string();
    if (isFile(dir / "mask0nocc.png")) {
      e.mask = (dir / "mask0nocc.png").string();
      e.mask_format = MaskFormat::kMiddEval3;
    }
    out.push_back(e);
  }
  return out;
}

std::vector<Entry> scanMiddlebury2001(const fs::path& root) {
  std::vector<Entry> out;
  for (const fs::path& dir : sortedSubdirs(root)) {
    Entry e;
    e.name = dir.filename().string();
    e.gt_format = GtFormat::kPng8;
    auto at = [&](const char* f) { return (dir / f).string(); };
    if (isFile(dir / "view1.png")) {  // 2005 / 2006, third size
      e.left = at("view1.png");
      e.right = at("view5.png");
      e.gt = at("disp1.png");
      e.scale = 3.0;
    } else if (isFile(dir / "truedisp.pgm")) {  // 2001 Tsukuba
      e.left = at("imL.png");
      e.right = at("imR.png");
      e.gt = at("truedisp.pgm");
      e.scale = 16.0;
      if (isFile(dir / "nonocc.png")) {
        e.mask = at("nonocc.png");
        e.mask_format = MaskFormat::kEvaluate255;
      }
    } else if (isFile(dir / "disp2.png")) {  // 2003 Cones / Teddy, quarter size
      e.left = at("imL.png");
      e.right = at("imR.png");
      e.gt = at("disp2.png");
      e.scale = 4.0;
    } else if (isFile(dir / "disp2.pgm")) {  // 2001 Venus, barn1, barn2, bull, poster, sawtooth
      e.left = isFile(dir / "im2.ppm") ? at("im2.ppm") : at("im2.jpg");  // bull: only im2.jpg
      e.right = at("im6.ppm");
      e.gt = at("disp2.pgm");
      e.scale = 8.0;
    } else {
      throw InputError("middlebury2001: scene folder '" + dir.string() +
                       "' matches no known layout (view1.png, truedisp.pgm, disp2.png or "
                       "disp2.pgm)");
    }
    out.push_back(e);
  }
  return out;
}

std::vector<Entry> scanKitti(const fs::path& root, bool y2015) {
  const fs::path base = isDir(root / "training") ? root / "training" : root;
  const fs::path left_dir = base / (y2015 ? "image_2" : "colored_0");
  const fs::path right_dir = base / (y2015 ? "image_3" : "colored_1");
  const fs::path gt_dir = base / (y2015 ? "disp_occ_0" : "disp_occ");
  const fs::path noc_dir = base / (y2015 ? "disp_noc_0" : "disp_noc");
  if (!isDir(left_dir))
    throw InputError(std::string(y2015 ? "kitti2015" : "kitti2012") + ": missing folder '" +
                     left_dir.string() + "'");
  std::vector<Entry> out;
  std::error_code ec;
  for (const auto& f : fs::directory_iterator(left_dir, ec)) {
    const std::string file = f.path().filename().string();
    const std::string stem = f.path().stem().string();
    if (f.path().extension() != ".png" || stem.size() < 3 ||
        stem.compare(stem.size() - 3, 3, "_10") != 0)
      continue;  // only *_10 frames have ground truth
    Entry e;
    e.name = stem;
    e.left = f.path().string();
    e.right = (right_dir / file).string();
    e.gt = (gt_dir / file).string();
    e.gt_format = GtFormat::kPng16;
    if (isFile(noc_dir / file)) {
      e.mask = (noc_dir / file).string();
      e.mask_format = MaskFormat::kKittiNoc;
    }
    out.push_back(e);
  }
  return out;
}

std::vector<Entry> scanSceneFlow(const fs::path& root) {
  fs::path pass = root / "frames_cleanpass";
  if (!isDir(pass)) pass = root / "frames_finalpass";
  if (!isDir(pass))
    throw InputError("sceneflow: neither '" + (root / "frames_cleanpass").string() + "' nor '" +
                     pass.string() + "' exists");
  std::vector<Entry> out;
  std::error_code ec;
  for (auto it = fs::recursive_directory_iterator(pass, ec);
       it != fs::recursive_directory_iterator(); it.increment(ec)) {
    if (ec) break;
    const fs::path& p = it->path();
    if (p.extension() != ".png" || p.parent_path().filename() != "left" || !isFile(p)) continue;
    const fs::path rel = fs::relative(p.parent_path().parent_path(), pass);  // e.g. TEST/A/0000
    Entry e;
    e.name = (rel / p.stem()).generic_string();
    e.left = p.string();
    e.right = (pass / rel / "right" / p.filename()).string();
    e.gt = (root / "disparity" / rel / "left" / p.stem()).string() + ".pfm";
    e.gt_format = GtFormat::kPfmSceneFlow;
    out.push_back(e);
  }
  return out;
}

std::vector<Entry> scanSynthetic(const fs::path& root) {
  std::vector<Entry> out;
  for (const fs::path& dir : sortedSubdirs(root)) {
    if (!isFile(dir / "left.png")) continue;
    Entry e;
    e.name = dir.filename().string();
    e.left = (dir / "left.png").string();
    e.right = (dir / "right.png").string();
    e.gt = (dir / "disparity.pfm").string();
    e.gt_format = GtFormat::kPfmDense;
    e.mask = (dir / "occlusion.png").string();
    e.mask_format = MaskFormat::kSyntheticOcclusion;
    out.push_back(e);
  }
  return out;
}

// ---------------------------------------------------------------------------------------------
// calib.txt
// ---------------------------------------------------------------------------------------------

std::string trim(const std::string& s) {
  const char* ws = " \t\r\n\f\v";
  const size_t b = s.find_first_not_of(ws);
  if (b == std::string::npos) return "";
  return s.substr(b, s.find_last_not_of(ws) - b + 1);
}

}  // namespace

MiddleburyCalib readMiddleburyCalib(const std::string& path) {
  std::ifstream in(path);
  if (!in) throw InputError("cannot open calibration file '" + path + "'");
  std::map<std::string, std::string> kv;
  std::string line;
  int number = 0;
  while (std::getline(in, line)) {
    ++number;
    const std::string t = trim(line);
    if (t.empty()) continue;
    const size_t eq = t.find('=');
    if (eq == std::string::npos || trim(t.substr(0, eq)).empty())
      throw InputError("'" + path + "' line " + std::to_string(number) +
                       ": expected key=value, got '" + t + "'");
    kv[trim(t.substr(0, eq))] = trim(t.substr(eq + 1));
  }
  auto value = [&](const std::string& key) {
    auto it = kv.find(key);
    if (it == kv.end()) throw InputError("'" + path + "' has no key '" + key + "'");
    return it->second;
  };
  auto bad = [&](const std::string& key, const std::string& v, const std::string& want) {
    return InputError("'" + path + "': " + key + "=" + v + " is not " + want);
  };
  auto number_of = [&](const std::string& key) {
    const std::string v = value(key);
    std::istringstream s(v);
    double d = 0.0;
    s >> d;
    if (s.fail() || !(s >> std::ws).eof() || !std::isfinite(d)) throw bad(key, v, "a number");
    return d;
  };
  auto positive_int = [&](const std::string& key) {
    const double d = number_of(key);
    if (d != std::floor(d) || d <= 0.0 || d > 1e6) throw bad(key, value(key), "a positive integer");
    return static_cast<int>(d);
  };
  auto matrix = [&](const std::string& key) {
    std::string v = value(key);
    const std::string raw = v;
    const size_t open = v.find('['), close = v.rfind(']');
    if (open == std::string::npos || close == std::string::npos || close < open)
      throw bad(key, raw, "a [a b c; d e f; g h i] matrix");
    v = v.substr(open + 1, close - open - 1);
    std::replace(v.begin(), v.end(), ';', ' ');
    std::istringstream s(v);
    cv::Matx33d m;
    for (int i = 0; i < 9; ++i)
      if (!(s >> m.val[i])) throw bad(key, raw, "a [a b c; d e f; g h i] matrix");
    if (!(s >> std::ws).eof()) throw bad(key, raw, "a [a b c; d e f; g h i] matrix");
    return m;
  };
  MiddleburyCalib c;
  c.cam0 = matrix("cam0");
  c.cam1 = matrix("cam1");
  c.doffs = number_of("doffs");
  c.baseline = number_of("baseline");
  c.width = positive_int("width");
  c.height = positive_int("height");
  c.ndisp = positive_int("ndisp");
  return c;
}

std::vector<std::string> datasetKinds() {
  return {"middlebury2014", "middlebury2001", "kitti2012", "kitti2015", "sceneflow", "synthetic"};
}

std::unique_ptr<Dataset> openDataset(const std::string& kind, const std::string& root) {
  const auto kinds = datasetKinds();
  if (std::find(kinds.begin(), kinds.end(), kind) == kinds.end()) {
    std::string list;
    for (const auto& k : kinds) list += (list.empty() ? "" : ", ") + k;
    throw ConfigError("unknown dataset kind '" + kind + "' (expected one of " + list + ")");
  }
  if (!isDir(root)) throw InputError(kind + ": dataset root '" + root + "' is not a folder");
  std::vector<Entry> entries;
  const fs::path r(root);
  if (kind == "middlebury2014")
    entries = scanMiddlebury2014(r);
  else if (kind == "middlebury2001")
    entries = scanMiddlebury2001(r);
  else if (kind == "kitti2012")
    entries = scanKitti(r, false);
  else if (kind == "kitti2015")
    entries = scanKitti(r, true);
  else if (kind == "sceneflow")
    entries = scanSceneFlow(r);
  else
    entries = scanSynthetic(r);
  if (entries.empty()) throw InputError(kind + ": no stereo pairs found under '" + root + "'");
  return std::make_unique<FileListDataset>(kind, std::move(entries));
}

void writeSyntheticSample(const std::string& dir, const StereoSample& sample) {
  if (sample.left.type() != CV_8UC3 || sample.right.type() != CV_8UC3 ||
      sample.disparity.type() != CV_32FC1 || sample.occlusion.type() != CV_8UC1)
    throw InputError("writeSyntheticSample('" + dir +
                     "'): expected CV_8UC3 views, CV_32FC1 disparity and CV_8UC1 occlusion");
  std::error_code ec;
  fs::create_directories(dir, ec);
  if (!isDir(dir)) throw InputError("cannot create folder '" + dir + "': " + ec.message());
  const fs::path d(dir);
  auto write = [](const fs::path& p, const cv::Mat& m) {
    bool ok = false;
    try {
      ok = cv::imwrite(p.string(), m);
    } catch (const cv::Exception& e) {
      throw InputError("cannot write '" + p.string() + "': " + e.what());
    }
    if (!ok) throw InputError("cannot write '" + p.string() + "'");
  };
  write(d / "left.png", sample.left);
  write(d / "right.png", sample.right);
  write(d / "occlusion.png", sample.occlusion);
  writePfm((d / "disparity.pfm").string(), sample.disparity);
}

}  // namespace bayes_stereo::core
