// demo_report: turns a recorded bayes_stereo run into PNG panels and a summary.
//   demo_report --input INPUT.bag --recorded RECORDED.bag --out DIR [--ns /stereo] [--panels 4]
// INPUT.bag holds <ns>/left/image_rect (as make_bag writes it); RECORDED.bag holds
// <ns>/disparity_uncertainty and /diagnostics (rosbag record of the node's outputs).
// Writes DIR/panel_<k>.png (left | disparity | aleatoric sigma | epistemic sigma), DIR/summary.txt
// and DIR/summary.json. Exits 1 when the recording holds no output.
#include <bayes_stereo/DisparityUncertainty.h>
#include <diagnostic_msgs/DiagnosticArray.h>
#include <rosbag/bag.h>
#include <rosbag/view.h>
#include <sensor_msgs/Image.h>

#include <algorithm>
#include <cctype>
#include <cmath>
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

#include "bayes_stereo/stereo_converter.hpp"

namespace {

cv::Mat view32(const sensor_msgs::Image& m) {
  return cv::Mat(m.height, m.width, CV_32FC1, const_cast<std::uint8_t*>(m.data.data()), m.step)
      .clone();
}

cv::Mat toBgr(const sensor_msgs::Image& m) {
  const cv::Mat mat = bayes_stereo::StereoConverter::toCoreImage(m, "left");
  cv::Mat bgr;
  if (mat.channels() == 1)
    cv::cvtColor(mat, bgr, cv::COLOR_GRAY2BGR);
  else if (mat.channels() == 4)
    cv::cvtColor(mat, bgr, cv::COLOR_BGRA2BGR);
  else
    bgr = mat;
  return bgr;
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

}  // namespace

int main(int argc, char** argv) {
  std::string input, recorded, out_dir = "demo_output", ns = "/stereo", note, counters_text;
  int panels = 4;
  for (int i = 1; i + 1 < argc; i += 2) {
    const std::string k = argv[i], v = argv[i + 1];
    if (k == "--input")
      input = v;
    else if (k == "--recorded")
      recorded = v;
    else if (k == "--out")
      out_dir = v;
    else if (k == "--ns")
      ns = v;
    else if (k == "--panels") {
      size_t used = 0;
      try {
        panels = std::stoi(v, &used);
      } catch (const std::exception&) {
        used = 0;
      }
      if (v.empty() || used != v.size() || panels < 0 || panels > 1000) {
        std::cerr << "demo_report: --panels " << v << ": must be an integer in [0, 1000]\n";
        return 2;
      }
    } else if (k == "--note")
      note = v;
    else if (k == "--counters")
      counters_text = v;
    else {
      std::cerr << "demo_report: unknown argument " << k << "\n";
      return 2;
    }
  }
  if (input.empty() || recorded.empty()) {
    std::cerr << "usage: demo_report --input IN.bag --recorded REC.bag --out DIR [--ns /stereo] "
                 "[--panels 4] [--note TEXT] [--counters 'received N, processed N, dropped N']\n";
    return 2;
  }
  try {
    std::map<ros::Time, sensor_msgs::Image> lefts;
    int input_frames = 0;
    {
      rosbag::Bag bag(input, rosbag::bagmode::Read);
      for (const auto& m : rosbag::View(bag, rosbag::TopicQuery({ns + "/left/image_rect"}))) {
        auto img = m.instantiate<sensor_msgs::Image>();
        if (img) lefts[img->header.stamp] = *img, ++input_frames;
      }
    }
    std::vector<bayes_stereo::DisparityUncertainty> bundles;
    std::vector<double> receive_s;
    diagnostic_msgs::DiagnosticStatus last_status;
    bool have_status = false;
    {
      rosbag::Bag bag(recorded, rosbag::bagmode::Read);
      for (const auto& m : rosbag::View(bag)) {
        if (auto b = m.instantiate<bayes_stereo::DisparityUncertainty>()) {
          bundles.push_back(*b);
          receive_s.push_back(m.getTime().toSec());
        } else if (auto d = m.instantiate<diagnostic_msgs::DiagnosticArray>()) {
          for (const auto& s : d->status)
            for (const auto& kv : s.values)
              if (kv.key == "received" && s.name.find("disparity") != std::string::npos) {
                last_status = s;
                have_status = true;
              }
        }
      }
    }
    if (bundles.empty()) {
      std::cerr << "demo_report: no " << ns << "/disparity_uncertainty in " << recorded << "\n";
      return 1;
    }
    std::vector<double> latency, node_latency, inference, sigma_a, sigma_e;
    for (const auto& b : bundles) {
      latency.push_back(b.latency_ms);
      node_latency.push_back(b.node_latency_ms);
      inference.push_back(b.inference_ms);
      const cv::Rect win(b.disparity.valid_window.x_offset, b.disparity.valid_window.y_offset,
                         b.disparity.valid_window.width, b.disparity.valid_window.height);
      const cv::Rect roi =
          win.area() > 0 ? win : cv::Rect(0, 0, b.disparity.image.width, b.disparity.image.height);
      cv::Mat sa, se;
      cv::sqrt(cv::max(view32(b.aleatoric_variance)(roi), 0.0), sa);
      cv::sqrt(cv::max(view32(b.epistemic_variance)(roi), 0.0), se);
      sigma_a.push_back(cv::mean(sa)[0]);
      sigma_e.push_back(cv::mean(se)[0]);
    }
    const double span = receive_s.back() - receive_s.front();
    const double rate = bundles.size() > 1 && span > 0 ? (bundles.size() - 1) / span : 0.0;
    const auto& first = bundles.front();
    const bool random = first.random_weights;

    // Panels: evenly spaced frames; one colour range for all of them so they compare.
    const int n = std::min<int>(panels, bundles.size());
    double a_hi = 1e-6, e_hi = 1e-6;
    std::vector<size_t> picks;
    for (int k = 0; k < n; ++k) picks.push_back(n == 1 ? 0 : k * (bundles.size() - 1) / (n - 1));
    for (size_t i : picks) {
      a_hi = std::max(a_hi, 1.2 * sigma_a[i]);
      e_hi = std::max(e_hi, 1.2 * sigma_e[i]);
    }
    for (size_t i : picks) {
      cv::Mat sa, se;
      cv::sqrt(cv::max(view32(bundles[i].aleatoric_variance), 0.0), sa);
      cv::sqrt(cv::max(view32(bundles[i].epistemic_variance), 0.0), se);
      a_hi =
          std::max(a_hi, percentile(std::vector<double>(sa.begin<float>(), sa.end<float>()), 0.98));
      e_hi =
          std::max(e_hi, percentile(std::vector<double>(se.begin<float>(), se.end<float>()), 0.98));
    }
    int written = 0;
    for (size_t i : picks) {
      const auto& b = bundles[i];
      const cv::Mat d = view32(b.disparity.image);
      const cv::Mat valid = d >= b.disparity.min_disparity;
      cv::Mat sa, se;
      cv::sqrt(cv::max(view32(b.aleatoric_variance), 0.0), sa);
      cv::sqrt(cv::max(view32(b.epistemic_variance), 0.0), se);
      auto it = lefts.find(b.header.stamp);
      cv::Mat left = it != lefts.end() ? toBgr(it->second)
                                       : cv::Mat(d.size(), CV_8UC3, cv::Scalar(64, 64, 64));
      std::ostringstream t1, t2, t3;
      t1 << std::fixed << std::setprecision(0) << "disparity 0.." << b.disparity.max_disparity
         << " px";
      t2 << std::fixed << std::setprecision(2) << "aleatoric sigma 0.." << a_hi << " px";
      t3 << std::fixed << std::setprecision(2) << "epistemic sigma 0.." << e_hi << " px";
      std::vector<cv::Mat> tiles = {
          titled(left, "left"),
          titled(
              colour(d, 0.0, std::max(1.0f, b.disparity.max_disparity), cv::COLORMAP_TURBO, valid),
              t1.str()),
          titled(colour(sa, 0.0, a_hi, cv::COLORMAP_INFERNO, valid), t2.str()),
          titled(colour(se, 0.0, e_hi, cv::COLORMAP_INFERNO, valid), t3.str())};
      cv::Mat panel;
      cv::hconcat(tiles, panel);
      std::ostringstream foot;
      foot << "frame " << i << "  stamp " << b.header.stamp << "  model " << b.model_name
           << "  T=" << b.num_samples << "  " << std::fixed << std::setprecision(0)
           << b.inference_ms << " ms";
      cv::Mat bar(random ? 44 : 22, panel.cols, CV_8UC3, cv::Scalar(255, 255, 255));
      cv::putText(bar, foot.str(), {4, 16}, cv::FONT_HERSHEY_SIMPLEX, 0.45, {0, 0, 0}, 1,
                  cv::LINE_AA);
      if (random) {
        bar(cv::Rect(0, 22, bar.cols, 22)).setTo(cv::Scalar(0, 0, 200));
        cv::putText(bar,
                    "UNTRAINED RANDOM WEIGHTS - not a depth estimate (the trained model is not "
                    "shipped yet)",
                    {4, 38}, cv::FONT_HERSHEY_SIMPLEX, 0.45, {255, 255, 255}, 1, cv::LINE_AA);
      }
      cv::vconcat(panel, bar, panel);
      std::ostringstream name;
      name << out_dir << "/panel_" << std::setw(2) << std::setfill('0') << written++ << ".png";
      if (!cv::imwrite(name.str(), panel)) throw std::runtime_error("cannot write " + name.str());
    }

    // Counters: the last diagnostics in the recording, else the node's shutdown line
    // ("received N, processed N, dropped N (...)") given with --counters.
    std::map<std::string, std::string> from_text;
    {
      std::istringstream in(counters_text);
      std::string word, value;
      while (in >> word) {
        if (word == "received" || word == "processed" || word == "dropped") {
          in >> value;
          while (!value.empty() && !std::isdigit(static_cast<unsigned char>(value.back())))
            value.pop_back();
          from_text[word] = value;
        }
      }
    }
    auto counter = [&](const std::string& key) -> std::string {
      for (const auto& kv : last_status.values)
        if (kv.key == key) return kv.value;
      auto it = from_text.find(key);
      return it != from_text.end() ? it->second : "?";
    };
    std::ostringstream txt, js;
    txt << std::fixed << std::setprecision(2);
    txt << "bayes_stereo demo summary\n";
    if (random)
      txt << "WARNING: model '" << first.model_name
          << "' has UNTRAINED RANDOM WEIGHTS: disparity and sigmas are not meaningful.\n";
    if (!note.empty()) txt << note << "\n";
    txt << "model: " << first.model_name << "  T=" << first.num_samples_requested << " (run "
        << first.num_samples << ")\n";
    txt << "input frames in bag: " << input_frames << "\n";
    if (!have_status && !counters_text.empty()) {
      txt << "node counters: " << counters_text << "\n";
    } else if (have_status) {
      std::string reasons;
      for (const auto& kv : last_status.values)
        if (kv.key.rfind("dropped: ", 0) == 0 && kv.value != "0")
          reasons += (reasons.empty() ? "" : ", ") + kv.key.substr(9) + " " + kv.value;
      txt << "node counters: received " << counter("received") << ", processed "
          << counter("processed") << ", dropped " << counter("dropped")
          << (reasons.empty() ? "" : " (" + reasons + ")") << ", pending " << counter("pending")
          << "\n";
    }
    txt << "outputs recorded: " << bundles.size() << "\n";
    txt << "output rate: " << rate << " Hz (recorder receive times)\n";
    txt << "latency stamp->publish: mean " << meanOf(latency) << " ms, median "
        << percentile(latency, 0.5) << " ms, max " << percentile(latency, 1.0) << " ms\n";
    txt << "node latency arrival->publish (wall): mean " << meanOf(node_latency) << " ms, median "
        << percentile(node_latency, 0.5) << " ms\n";
    txt << "core inference in the node: mean " << meanOf(inference) << " ms/frame, median "
        << percentile(inference, 0.5) << " ms\n";
    txt << "mean aleatoric sigma: " << meanOf(sigma_a)
        << " px, mean epistemic sigma: " << meanOf(sigma_e) << " px (valid window)\n";
    txt << "panels: " << written << " (left | disparity | aleatoric sigma | epistemic sigma)\n";
    js << std::setprecision(6) << "{\n"
       << "  \"model\": \"" << first.model_name << "\",\n"
       << "  \"random_weights\": " << (random ? "true" : "false") << ",\n"
       << "  \"num_samples\": " << first.num_samples_requested << ",\n"
       << "  \"input_frames\": " << input_frames << ",\n"
       << "  \"received\": \"" << counter("received") << "\",\n"
       << "  \"processed\": \"" << counter("processed") << "\",\n"
       << "  \"dropped\": \"" << counter("dropped") << "\",\n"
       << "  \"outputs_recorded\": " << bundles.size() << ",\n"
       << "  \"output_rate_hz\": " << rate << ",\n"
       << "  \"latency_ms_mean\": " << meanOf(latency) << ",\n"
       << "  \"latency_ms_median\": " << percentile(latency, 0.5) << ",\n"
       << "  \"latency_ms_max\": " << percentile(latency, 1.0) << ",\n"
       << "  \"node_latency_ms_median\": " << percentile(node_latency, 0.5) << ",\n"
       << "  \"inference_ms_mean\": " << meanOf(inference) << ",\n"
       << "  \"inference_ms_median\": " << percentile(inference, 0.5) << ",\n"
       << "  \"aleatoric_sigma_px_mean\": " << meanOf(sigma_a) << ",\n"
       << "  \"epistemic_sigma_px_mean\": " << meanOf(sigma_e) << "\n}\n";
    std::ofstream(out_dir + "/summary.txt") << txt.str();
    std::ofstream(out_dir + "/summary.json") << js.str();
    std::cout << txt.str();
  } catch (const std::exception& e) {
    std::cerr << "demo_report: error: " << e.what() << "\n";
    return 1;
  }
  return 0;
}
