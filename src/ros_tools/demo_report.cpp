// demo_report: turns a recorded bayes_stereo run into PNG panels and a summary.
//   demo_report --input INPUT.bag --recorded RECORDED.bag --out DIR [--ns /stereo] [--panels 4]
//               [--note TEXT] [--counters 'received N, processed N, dropped N']
// INPUT.bag holds <ns>/left/image_rect (as make_bag writes it); RECORDED.bag holds
// <ns>/disparity_uncertainty and /diagnostics (rosbag record of the node's outputs).
// Writes DIR/panel_<k>.png (left | disparity | aleatoric sigma | epistemic sigma), DIR/summary.txt
// and DIR/summary.json. Exits 1 when the recording holds no output, 2 on a bad flag or file.
#include <bayes_stereo/DisparityUncertainty.h>
#include <diagnostic_msgs/DiagnosticArray.h>
#include <rosbag/bag.h>
#include <rosbag/exceptions.h>
#include <rosbag/view.h>
#include <sensor_msgs/Image.h>

#include <algorithm>
#include <cctype>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <iomanip>
#include <iostream>
#include <map>
#include <numeric>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <sstream>
#include <string>
#include <vector>

#include "bayes_stereo/lab/cli_args.hpp"
#include "bayes_stereo/runtime/error.hpp"
#include "bayes_stereo/runtime/image_convert.hpp"
#include "bayes_stereo/stereo_converter.hpp"

namespace core = bayes_stereo::core;
using core::CliArgs;

namespace {

void usage() {
  std::cout
      << "usage: demo_report --input IN.bag --recorded REC.bag [--out DIR] [--ns /stereo]\n"
         "                   [--panels 4] [--note TEXT]\n"
         "                   [--counters 'received N, processed N, dropped N']\n"
         "  IN.bag holds NS/left/image_rect (as make_bag writes it); REC.bag holds\n"
         "  NS/disparity_uncertainty and /diagnostics (rosbag record of the node's outputs).\n"
         "  --out DIR       output folder, created if needed (default demo_output)\n"
         "  --panels N      panels of N evenly spaced frames, 0..1000 (default 4)\n"
         "  --note TEXT     a line for summary.txt\n"
         "  --counters TEXT the node's shutdown line, used when REC.bag has no /diagnostics\n"
         "Writes DIR/panel_NN.png (left | disparity | aleatoric sigma | epistemic sigma),\n"
         "DIR/summary.txt and DIR/summary.json. Exits 1 when the recording holds no output.\n";
}

struct Options {
  std::string input, recorded, out_dir, ns, note, counters_text;
  int panels = 4;
};

Options parseOptions(int argc, char** argv) {
  const CliArgs a(argc, argv,
                  {"--input", "--recorded", "--out", "--ns", "--panels", "--note", "--counters"},
                  {});
  Options o;
  o.input = a.str("--input");
  o.recorded = a.str("--recorded");
  o.out_dir = a.str("--out", "demo_output");
  o.ns = a.str("--ns", "/stereo");
  o.panels = static_cast<int>(a.integer("--panels", 4, 0, 1000));  // one PNG each
  o.note = a.str("--note", "");
  o.counters_text = a.str("--counters", "");
  for (const auto& [flag, path] : {std::pair{"--input", o.input}, {"--recorded", o.recorded}})
    if (!std::filesystem::is_regular_file(path))
      throw core::InputError(std::string(flag) + " '" + path + "' " +
                             (std::filesystem::exists(path) ? "is not a file" : "does not exist"));
  return o;
}

cv::Mat view32(const sensor_msgs::Image& m) {
  return cv::Mat(m.height, m.width, CV_32FC1, const_cast<std::uint8_t*>(m.data.data()), m.step)
      .clone();
}

cv::Mat toBgr(const sensor_msgs::Image& m) {
  return core::toBgr(bayes_stereo::StereoConverter::toCoreImage(m, "left"));
}

cv::Mat colour(const cv::Mat& v, double lo, double hi, int map, const cv::Mat& valid) {
  cv::Mat u8, out;
  v.convertTo(u8, CV_8U, 255.0 / (hi - lo), -lo * 255.0 / (hi - lo));
  cv::applyColorMap(u8, out, map);
  out.setTo(cv::Scalar(0, 0, 0), ~valid);
  return out;
}

cv::Mat titled(const cv::Mat& tile, const std::string& title) {
  cv::Mat out(tile.rows + 22, tile.cols, CV_8UC3, cv::Scalar(255, 255, 255));
  tile.copyTo(out(cv::Rect(0, 22, tile.cols, tile.rows)));
  cv::putText(out, title, {4, 16}, cv::FONT_HERSHEY_SIMPLEX, 0.45, cv::Scalar(0, 0, 0), 1,
              cv::LINE_AA);
  return out;
}

double percentile(std::vector<double> v, double p) {
  if (v.empty()) return 0.0;
  std::sort(v.begin(), v.end());
  return v[std::min(v.size() - 1, static_cast<size_t>(p * (v.size() - 1) + 0.5))];
}

double meanOf(const std::vector<double>& v) {
  return v.empty() ? 0.0 : std::accumulate(v.begin(), v.end(), 0.0) / v.size();
}

// The input bag's left images by stamp (the panels' first tile); `frames` counts them.
std::map<ros::Time, sensor_msgs::Image> readLefts(const std::string& path, const std::string& ns,
                                                  int& frames) {
  std::map<ros::Time, sensor_msgs::Image> lefts;
  frames = 0;
  rosbag::Bag bag(path, rosbag::bagmode::Read);
  for (const auto& m : rosbag::View(bag, rosbag::TopicQuery({ns + "/left/image_rect"}))) {
    auto img = m.instantiate<sensor_msgs::Image>();
    if (img) lefts[img->header.stamp] = *img, ++frames;
  }
  return lefts;
}

struct Recording {
  std::vector<bayes_stereo::DisparityUncertainty> bundles;
  std::vector<double> receive_s;  // recorder receive time of each bundle
  diagnostic_msgs::DiagnosticStatus last_status;
  bool have_status = false;
};

Recording readRecording(const std::string& path) {
  Recording r;
  rosbag::Bag bag(path, rosbag::bagmode::Read);
  for (const auto& m : rosbag::View(bag)) {
    if (auto b = m.instantiate<bayes_stereo::DisparityUncertainty>()) {
      r.bundles.push_back(*b);
      r.receive_s.push_back(m.getTime().toSec());
    } else if (auto d = m.instantiate<diagnostic_msgs::DiagnosticArray>()) {
      for (const auto& s : d->status)
        for (const auto& kv : s.values)
          if (kv.key == "received" && s.name.find("disparity") != std::string::npos) {
            r.last_status = s;
            r.have_status = true;
          }
    }
  }
  return r;
}

struct Stats {
  std::vector<double> latency, node_latency, inference, sigma_a, sigma_e;
  double rate = 0.0;  // Hz, from the recorder's receive times
};

Stats computeStats(const Recording& r) {
  Stats st;
  for (const auto& b : r.bundles) {
    st.latency.push_back(b.latency_ms);
    st.node_latency.push_back(b.node_latency_ms);
    st.inference.push_back(b.inference_ms);
    const cv::Rect win(b.disparity.valid_window.x_offset, b.disparity.valid_window.y_offset,
                       b.disparity.valid_window.width, b.disparity.valid_window.height);
    const cv::Rect roi =
        win.area() > 0 ? win : cv::Rect(0, 0, b.disparity.image.width, b.disparity.image.height);
    cv::Mat sa, se;
    cv::sqrt(cv::max(view32(b.aleatoric_variance)(roi), 0.0), sa);
    cv::sqrt(cv::max(view32(b.epistemic_variance)(roi), 0.0), se);
    st.sigma_a.push_back(cv::mean(sa)[0]);
    st.sigma_e.push_back(cv::mean(se)[0]);
  }
  const double span = r.receive_s.back() - r.receive_s.front();
  const size_t n = r.bundles.size();
  st.rate = n > 1 && span > 0 ? (n - 1) / span : 0.0;
  return st;
}

// Upper ends of the sigma colour scales (px): one range for all panels so they compare.
struct SigmaRange {
  double a_hi = 1e-6, e_hi = 1e-6;
};

SigmaRange sigmaRange(const Recording& r, const Stats& st, const std::vector<size_t>& picks) {
  SigmaRange range;
  for (size_t i : picks) {
    range.a_hi = std::max(range.a_hi, 1.2 * st.sigma_a[i]);
    range.e_hi = std::max(range.e_hi, 1.2 * st.sigma_e[i]);
  }
  for (size_t i : picks) {
    cv::Mat sa, se;
    cv::sqrt(cv::max(view32(r.bundles[i].aleatoric_variance), 0.0), sa);
    cv::sqrt(cv::max(view32(r.bundles[i].epistemic_variance), 0.0), se);
    range.a_hi = std::max(
        range.a_hi, percentile(std::vector<double>(sa.begin<float>(), sa.end<float>()), 0.98));
    range.e_hi = std::max(
        range.e_hi, percentile(std::vector<double>(se.begin<float>(), se.end<float>()), 0.98));
  }
  return range;
}

// One panel: left | disparity | aleatoric sigma | epistemic sigma, and a footer naming the frame
// (with a red warning bar when the weights are untrained). An empty `left` is drawn grey.
cv::Mat renderPanel(const bayes_stereo::DisparityUncertainty& b, size_t frame, cv::Mat left,
                    const SigmaRange& range) {
  const cv::Mat d = view32(b.disparity.image);
  const cv::Mat valid = d >= b.disparity.min_disparity;
  cv::Mat sa, se;
  cv::sqrt(cv::max(view32(b.aleatoric_variance), 0.0), sa);
  cv::sqrt(cv::max(view32(b.epistemic_variance), 0.0), se);
  if (left.empty()) left = cv::Mat(d.size(), CV_8UC3, cv::Scalar(64, 64, 64));
  std::ostringstream t1, t2, t3;
  t1 << std::fixed << std::setprecision(0) << "disparity 0.." << b.disparity.max_disparity << " px";
  t2 << std::fixed << std::setprecision(2) << "aleatoric sigma 0.." << range.a_hi << " px";
  t3 << std::fixed << std::setprecision(2) << "epistemic sigma 0.." << range.e_hi << " px";
  std::vector<cv::Mat> tiles = {
      titled(left, "left"),
      titled(colour(d, 0.0, std::max(1.0f, b.disparity.max_disparity), cv::COLORMAP_TURBO, valid),
             t1.str()),
      titled(colour(sa, 0.0, range.a_hi, cv::COLORMAP_INFERNO, valid), t2.str()),
      titled(colour(se, 0.0, range.e_hi, cv::COLORMAP_INFERNO, valid), t3.str())};
  cv::Mat panel;
  cv::hconcat(tiles, panel);
  std::ostringstream foot;
  foot << "frame " << frame << "  stamp " << b.header.stamp << "  model " << b.model_name
       << "  T=" << b.num_samples << "  " << std::fixed << std::setprecision(0) << b.inference_ms
       << " ms";
  const bool random = b.random_weights;
  cv::Mat bar(random ? 44 : 22, panel.cols, CV_8UC3, cv::Scalar(255, 255, 255));
  cv::putText(bar, foot.str(), {4, 16}, cv::FONT_HERSHEY_SIMPLEX, 0.45, {0, 0, 0}, 1, cv::LINE_AA);
  if (random) {
    bar(cv::Rect(0, 22, bar.cols, 22)).setTo(cv::Scalar(0, 0, 200));
    cv::putText(bar,
                "UNTRAINED RANDOM WEIGHTS - not a depth estimate (the trained model is not "
                "shipped yet)",
                {4, 38}, cv::FONT_HERSHEY_SIMPLEX, 0.45, {255, 255, 255}, 1, cv::LINE_AA);
  }
  cv::vconcat(panel, bar, panel);
  return panel;
}

// Panels of --panels evenly spaced frames as DIR/panel_NN.png; returns how many were written.
int writePanels(const Recording& r, const Stats& st,
                const std::map<ros::Time, sensor_msgs::Image>& lefts, const Options& o) {
  const int n = std::min<int>(o.panels, r.bundles.size());
  std::vector<size_t> picks;
  for (int k = 0; k < n; ++k) picks.push_back(n == 1 ? 0 : k * (r.bundles.size() - 1) / (n - 1));
  const SigmaRange range = sigmaRange(r, st, picks);
  int written = 0;
  for (size_t i : picks) {
    const auto& b = r.bundles[i];
    auto it = lefts.find(b.header.stamp);
    const cv::Mat panel =
        renderPanel(b, i, it != lefts.end() ? toBgr(it->second) : cv::Mat(), range);
    std::ostringstream name;
    name << o.out_dir << "/panel_" << std::setw(2) << std::setfill('0') << written++ << ".png";
    if (!cv::imwrite(name.str(), panel)) throw core::InputError("cannot write " + name.str());
  }
  return written;
}

// Counters: the last diagnostics in the recording, else the node's shutdown line
// ("received N, processed N, dropped N (...)") given with --counters.
class Counters {
 public:
  Counters(const Recording& r, const std::string& text) : status_(r.last_status) {
    std::istringstream in(text);
    std::string word, value;
    while (in >> word) {
      if (word == "received" || word == "processed" || word == "dropped") {
        in >> value;
        while (!value.empty() && !std::isdigit(static_cast<unsigned char>(value.back())))
          value.pop_back();
        from_text_[word] = value;
      }
    }
  }
  std::string operator()(const std::string& key) const {
    for (const auto& kv : status_.values)
      if (kv.key == key) return kv.value;
    auto it = from_text_.find(key);
    return it != from_text_.end() ? it->second : "?";
  }

 private:
  const diagnostic_msgs::DiagnosticStatus& status_;
  std::map<std::string, std::string> from_text_;
};

// Everything the summaries print.
struct Report {
  const Options& options;
  int input_frames;
  const Recording& recording;
  const Stats& stats;
  int panels_written;
};

std::string summaryText(const Report& rep) {
  const Recording& r = rep.recording;
  const Stats& st = rep.stats;
  const Counters counter(r, rep.options.counters_text);
  const auto& first = r.bundles.front();
  std::ostringstream txt;
  txt << std::fixed << std::setprecision(2);
  txt << "bayes_stereo demo summary\n";
  if (first.random_weights)
    txt << "WARNING: model '" << first.model_name
        << "' has UNTRAINED RANDOM WEIGHTS: disparity and sigmas are not meaningful.\n";
  if (!rep.options.note.empty()) txt << rep.options.note << "\n";
  txt << "model: " << first.model_name << "  T=" << first.num_samples_requested << " (run "
      << first.num_samples << ")\n";
  txt << "input frames in bag: " << rep.input_frames << "\n";
  if (!r.have_status && !rep.options.counters_text.empty()) {
    txt << "node counters: " << rep.options.counters_text << "\n";
  } else if (r.have_status) {
    std::string reasons;
    for (const auto& kv : r.last_status.values)
      if (kv.key.rfind("dropped: ", 0) == 0 && kv.value != "0")
        reasons += (reasons.empty() ? "" : ", ") + kv.key.substr(9) + " " + kv.value;
    txt << "node counters: received " << counter("received") << ", processed "
        << counter("processed") << ", dropped " << counter("dropped")
        << (reasons.empty() ? "" : " (" + reasons + ")") << ", pending " << counter("pending")
        << "\n";
  }
  txt << "outputs recorded: " << r.bundles.size() << "\n";
  txt << "output rate: " << st.rate << " Hz (recorder receive times)\n";
  txt << "latency stamp->publish: mean " << meanOf(st.latency) << " ms, median "
      << percentile(st.latency, 0.5) << " ms, max " << percentile(st.latency, 1.0) << " ms\n";
  txt << "node latency arrival->publish (wall): mean " << meanOf(st.node_latency) << " ms, median "
      << percentile(st.node_latency, 0.5) << " ms\n";
  txt << "core inference in the node: mean " << meanOf(st.inference) << " ms/frame, median "
      << percentile(st.inference, 0.5) << " ms\n";
  txt << "mean aleatoric sigma: " << meanOf(st.sigma_a)
      << " px, mean epistemic sigma: " << meanOf(st.sigma_e) << " px (valid window)\n";
  txt << "panels: " << rep.panels_written
      << " (left | disparity | aleatoric sigma | epistemic sigma)\n";
  return txt.str();
}

std::string summaryJson(const Report& rep) {
  const Recording& r = rep.recording;
  const Stats& st = rep.stats;
  const Counters counter(r, rep.options.counters_text);
  const auto& first = r.bundles.front();
  std::ostringstream js;
  js << std::setprecision(6) << "{\n"
     << "  \"model\": \"" << first.model_name << "\",\n"
     << "  \"random_weights\": " << (first.random_weights ? "true" : "false") << ",\n"
     << "  \"num_samples\": " << first.num_samples_requested << ",\n"
     << "  \"input_frames\": " << rep.input_frames << ",\n"
     << "  \"received\": \"" << counter("received") << "\",\n"
     << "  \"processed\": \"" << counter("processed") << "\",\n"
     << "  \"dropped\": \"" << counter("dropped") << "\",\n"
     << "  \"outputs_recorded\": " << r.bundles.size() << ",\n"
     << "  \"output_rate_hz\": " << st.rate << ",\n"
     << "  \"latency_ms_mean\": " << meanOf(st.latency) << ",\n"
     << "  \"latency_ms_median\": " << percentile(st.latency, 0.5) << ",\n"
     << "  \"latency_ms_max\": " << percentile(st.latency, 1.0) << ",\n"
     << "  \"node_latency_ms_median\": " << percentile(st.node_latency, 0.5) << ",\n"
     << "  \"inference_ms_mean\": " << meanOf(st.inference) << ",\n"
     << "  \"inference_ms_median\": " << percentile(st.inference, 0.5) << ",\n"
     << "  \"aleatoric_sigma_px_mean\": " << meanOf(st.sigma_a) << ",\n"
     << "  \"epistemic_sigma_px_mean\": " << meanOf(st.sigma_e) << "\n}\n";
  return js.str();
}

void writeFile(const std::string& path, const std::string& text) {
  std::ofstream out(path);
  out << text;
  out.flush();
  if (!out) throw core::InputError("cannot write " + path);
}

int run(int argc, char** argv) {
  const Options o = parseOptions(argc, argv);
  core::ensureWritableDir("--out", o.out_dir);  // before reading the bags, not after
  int input_frames = 0;
  std::map<ros::Time, sensor_msgs::Image> lefts;
  Recording recording;
  try {
    lefts = readLefts(o.input, o.ns, input_frames);
  } catch (const rosbag::BagException& e) {  // a damaged or foreign file: the user's to fix
    throw core::InputError("--input '" + o.input + "': " + e.what());
  }
  try {
    recording = readRecording(o.recorded);
  } catch (const rosbag::BagException& e) {
    throw core::InputError("--recorded '" + o.recorded + "': " + e.what());
  }
  if (recording.bundles.empty()) {
    std::cerr << "demo_report: no " << o.ns << "/disparity_uncertainty in " << o.recorded << "\n";
    return 1;
  }
  const Stats stats = computeStats(recording);
  const int written = writePanels(recording, stats, lefts, o);
  const Report report{o, input_frames, recording, stats, written};
  const std::string txt = summaryText(report);
  writeFile(o.out_dir + "/summary.txt", txt);
  writeFile(o.out_dir + "/summary.json", summaryJson(report));
  std::cout << txt;
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  return core::runToolMain("demo_report", argc, argv, usage, [&] { return run(argc, argv); });
}
