#pragma once

#include <cstddef>
#include <memory>
#include <opencv2/core.hpp>
#include <string>
#include <vector>

#include "bayes_stereo/lab/synthetic_generator.hpp"

namespace bayes_stereo::core {

/// \brief One stereo pair of an evaluation set with its ground truth. The matrices own their data.
struct DatasetSample {
  std::string name;   ///< scene / frame name, unique within the dataset (e.g. "Tsukuba")
  cv::Mat left;       ///< CV_8UC3 BGR
  cv::Mat right;      ///< CV_8UC3 BGR, same size
  cv::Mat disparity;  ///< CV_32FC1 left-view ground truth (px), 0 where unknown; x_r = x_l - d
  cv::Mat valid;      ///< CV_8UC1, 255 = the pixel has ground truth
  /// CV_8UC1, 255 = valid and not occluded in the right view; empty when the set has no mask.
  cv::Mat nonoccluded;
  /// Disparity search range the set declares (px; calib.txt "ndisp" of Middlebury 2014), else 0.
  int ndisp = 0;
};

/// \brief A read-only list of stereo pairs on disk. Files are read on each load(), so a Dataset
/// holds only paths; load() and name() are const and may run concurrently.
class Dataset {
 public:
  virtual ~Dataset() = default;
  /// The kind it was opened as ("middlebury2014", ...).
  virtual std::string kind() const = 0;
  /// Number of pairs (> 0).
  virtual size_t size() const = 0;
  /// Reads pair i (0 <= i < size(), sorted by name). Throws InputError naming the missing or
  /// malformed file, or the index when it is out of range.
  virtual DatasetSample load(size_t i) const = 0;
  /// Name of pair i without reading it (the DatasetSample::name load(i) gives).
  virtual std::string name(size_t i) const = 0;
};

/// \brief Kinds openDataset() accepts: middlebury2014, middlebury2001, kitti2012, kitti2015,
/// sceneflow, synthetic.
std::vector<std::string> datasetKinds();

/// \brief Opens the set of `kind` under `root`; scans the folder layout only (no image is read).
///
/// - middlebury2014: MiddEval3; every folder at most two levels below root holding im0.png
///   (e.g. root = MiddEval3/trainingQ, or MiddEval3 itself: names "trainingQ/Adirondack").
///   im0.png, im1.png, calib.txt, disp0GT.pfm (+inf = unknown), mask0nocc.png (optional;
///   255 = non-occluded, 128 = occluded, 0 = no GT).
/// - middlebury2001: Middlebury 2001-2006 as in the v2 evaluation, layout detected per scene
///   folder: view1/view5/disp1.png (d = v/3); imL/imR/disp2.png (d = v/4); imL/imR/truedisp.pgm
///   (d = v/16, nonocc.png mask); im2.ppm (or im2.jpg)/im6.ppm/disp2.pgm (d = v/8).
/// - kitti2012: colored_0, colored_1, disp_occ (optional disp_noc) of root or root/training.
/// - kitti2015: image_2, image_3, disp_occ_0 (optional disp_noc_0). 16-bit PNG, d = v/256,
///   0 = unknown; only *_10 frames (those with ground truth).
/// - sceneflow: frames_cleanpass (else frames_finalpass)/.../left/NNNN.png with right/NNNN.png
///   and disparity/.../left/NNNN.pfm; valid = 0 < d < 192.
/// - synthetic: NNNNNN/{left.png, right.png, disparity.pfm, occlusion.png} (make_synthetic).
///
/// Throws ConfigError for an unknown kind, InputError when root is missing, holds no pair, or a
/// scene folder matches no known layout.
std::unique_ptr<Dataset> openDataset(const std::string& kind, const std::string& root);

/// \brief Camera calibration of a Middlebury 2014 scene (calib.txt).
struct MiddleburyCalib {
  cv::Matx33d cam0;     ///< left intrinsics [f 0 cx; 0 f cy; 0 0 1] (px)
  cv::Matx33d cam1;     ///< right intrinsics (px)
  double doffs = 0.0;   ///< x difference of the principal points, cx1 - cx0 (px)
  double baseline = 0;  ///< camera baseline (mm)
  int width = 0;        ///< image width (px)
  int height = 0;       ///< image height (px)
  int ndisp = 0;        ///< conservative bound on the disparity range (px)
};

/// \brief Parses a calib.txt: "key=value" lines, whitespace anywhere tolerated, matrices as
/// "[a b c; d e f; g h i]", unknown keys ignored. cam0, cam1, doffs, baseline, width, height and
/// ndisp are required. Throws InputError naming the file and the missing or malformed key.
MiddleburyCalib readMiddleburyCalib(const std::string& path);

/// \brief Writes `sample` as the synthetic set's folder `dir` (created if needed): left.png,
/// right.png, disparity.pfm and occlusion.png. Throws InputError naming the file it cannot write.
void writeSyntheticSample(const std::string& dir, const StereoSample& sample);

}  // namespace bayes_stereo::core
