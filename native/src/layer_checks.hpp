// Internal to the posing, raster and target-frame stages: the argument checks and the mesh box they share.
#pragma once

#include <opencv2/core.hpp>
#include <stdexcept>
#include <string>

#include "toonsynth/blend.hpp"

namespace toonsynth::layer_checks {

inline std::invalid_argument bad(const std::string& name, const std::string& what) {
  return std::invalid_argument(name + ": " + what);
}

inline std::string layer_name(int l) { return "layers[" + std::to_string(l) + "]"; }

inline void check_rgba(const cv::Mat& m, const std::string& name) {
  if (m.type() != CV_8UC4 && m.type() != CV_32FC4) throw bad(name, "must be H x W x 4 RGBA, uint8 or float32");
}

inline void check_sublabel_range(const cv::Mat& sublabels, const std::string& name) {
  if (sublabels.empty()) return;
  double lo, hi;
  cv::minMaxLoc(sublabels, &lo, &hi);
  if (hi > 14) throw bad(name, "sub-label " + std::to_string(int(hi)) + " outside 0..14 (label palette)");
}

inline cv::Rect mesh_roi(const Points& v, cv::Size canvas, int margin) {
  const Eigen::RowVector2d lo = v.colwise().minCoeff(), hi = v.colwise().maxCoeff();
  cv::Rect r(cv::Point(int(std::floor(lo.x())) - margin, int(std::floor(lo.y())) - margin),
             cv::Point(int(std::ceil(hi.x())) + margin, int(std::ceil(hi.y())) + margin));
  return r & cv::Rect(cv::Point(0, 0), canvas);
}

}  // namespace toonsynth::layer_checks
