#include "toonsynth/guides.hpp"

#include <cmath>
#include <map>
#include <opencv2/imgproc.hpp>
#include <stdexcept>
#include <string>

#include "layer_checks.hpp"

namespace toonsynth {
using namespace layer_checks;

void segmentation_guide(const cv::Mat& labels, cv::Mat& out) {
  if (labels.type() != CV_32SC1) throw bad("labels", "must be an H x W int32 label image");
  // Octal digits of n spread over the channels: bits (0,3,6) -> R, (1,4,7) -> G, (2,5,8) -> B.
  cv::Vec3b palette[512];
  palette[0] = cv::Vec3b(0, 0, 0);
  for (int n = 1; n < 512; ++n)
    for (int ch = 0; ch < 3; ++ch) {
      const int digit = ((n >> ch) & 1) | (((n >> (ch + 3)) & 1) << 1) | (((n >> (ch + 6)) & 1) << 2);
      palette[n][ch] = static_cast<uchar>(31 + 32 * digit);
    }
  out.create(labels.size(), CV_8UC3);
  int bad_rows = 0;
#pragma omp parallel for schedule(static) reduction(+ : bad_rows)
  for (int i = 0; i < labels.rows; ++i) {
    const int* l = labels.ptr<int>(i);
    cv::Vec3b* o = out.ptr<cv::Vec3b>(i);
    bool ok = true;
    for (int j = 0; j < labels.cols; ++j) {
      const unsigned n = static_cast<unsigned>(l[j]);
      ok &= n < 512;
      o[j] = palette[n < 512 ? n : 0];
    }
    bad_rows += !ok;
  }
  if (bad_rows) throw bad("labels", "values must lie in 0..511 (see label_id)");
}

cv::Mat segmentation_guide(const cv::Mat& labels) {
  cv::Mat out;
  segmentation_guide(labels, out);
  return out;
}

cv::Mat appearance_guide(const cv::Mat& rgba, const cv::Mat& labels, double sigma_space) {
  cv::Mat out;
  appearance_guide(rgba, labels, sigma_space, out);
  return out;
}

void appearance_guide(const cv::Mat& rgba, const cv::Mat& labels, double sigma_space, cv::Mat& out) {
  if (rgba.type() != CV_32FC4) throw bad("rgba", "must be H x W x 4 float32 (straight alpha)");
  if (labels.type() != CV_32SC1 || labels.size() != rgba.size())
    throw bad("labels", "must be an int32 label image the size of rgba");
  if (!std::isfinite(sigma_space)) throw bad("sigma_space", "must be finite");
  if (out.data == rgba.data) throw bad("out", "must not be the input image");
  out.create(rgba.size(), CV_32FC4);
  out.setTo(cv::Scalar::all(0));
  // Bounding box of every label.
  std::map<int, cv::Rect> boxes;
  for (int i = 0; i < labels.rows; ++i) {
    const int* l = labels.ptr<int>(i);
    for (int j = 0; j < labels.cols; ++j) {
      if (l[j] == 0) continue;
      auto it = boxes.find(l[j]);
      if (it == boxes.end()) boxes.emplace(l[j], cv::Rect(j, i, 1, 1));
      else it->second |= cv::Rect(j, i, 1, 1);
    }
  }
  if (sigma_space <= 0) {
    rgba.copyTo(out, labels != 0);
    return;
  }
  const int radius = static_cast<int>(std::ceil(3 * sigma_space));
  const cv::Mat kernel = cv::getGaussianKernel(2 * radius + 1, sigma_space, CV_32F);
  const cv::Rect frame(cv::Point(0, 0), rgba.size());
  std::vector<std::pair<int, cv::Rect>> todo(boxes.begin(), boxes.end());
#pragma omp parallel for schedule(dynamic)
  for (int n = 0; n < int(todo.size()); ++n) {
    const int label = todo[n].first;
    const cv::Rect crop = (todo[n].second + cv::Size(2 * radius, 2 * radius) - cv::Point(radius, radius)) & frame;
    // Normalised convolution restricted to this label: blur(mask * premultiplied) / blur(mask).
    cv::Mat masked(crop.size(), CV_32FC4), mask(crop.size(), CV_32FC1);
    for (int i = 0; i < crop.height; ++i) {
      const int* l = labels.ptr<int>(crop.y + i) + crop.x;
      const cv::Vec4f* p = rgba.ptr<cv::Vec4f>(crop.y + i) + crop.x;
      cv::Vec4f* m4 = masked.ptr<cv::Vec4f>(i);
      float* m1 = mask.ptr<float>(i);
      for (int j = 0; j < crop.width; ++j) {
        const bool in = l[j] == label;
        m1[j] = in ? 1.0f : 0.0f;
        m4[j] = in ? cv::Vec4f(p[j][0] * p[j][3], p[j][1] * p[j][3], p[j][2] * p[j][3], p[j][3]) : cv::Vec4f(0, 0, 0, 0);
      }
    }
    cv::Mat blurred, weight;
    cv::sepFilter2D(masked, blurred, CV_32F, kernel, kernel, cv::Point(-1, -1), 0, cv::BORDER_CONSTANT);
    cv::sepFilter2D(mask, weight, CV_32F, kernel, kernel, cv::Point(-1, -1), 0, cv::BORDER_CONSTANT);
    for (int i = 0; i < crop.height; ++i) {
      const int* l = labels.ptr<int>(crop.y + i) + crop.x;
      const cv::Vec4f* b = blurred.ptr<cv::Vec4f>(i);
      const float* w = weight.ptr<float>(i);
      cv::Vec4f* o = out.ptr<cv::Vec4f>(crop.y + i) + crop.x;
      for (int j = 0; j < crop.width; ++j) {
        if (l[j] != label || w[j] <= 0) continue;
        const float a = b[j][3] / w[j];
        o[j] = a > 0 ? cv::Vec4f(b[j][0] / b[j][3], b[j][1] / b[j][3], b[j][2] / b[j][3], a) : cv::Vec4f(0, 0, 0, 0);
      }
    }
  }
}

}  // namespace toonsynth
