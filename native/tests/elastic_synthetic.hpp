// Synthetic ground truth for the elastic stage, shared by test_elastic.cpp and bench_elastic.cpp:
// a blob with protrusions (and an "eye" sub-label) in template space, warped by a known smooth field.
#pragma once

#include <cmath>
#include <opencv2/core.hpp>
#include <random>
#include <vector>

namespace toonsynth::elastic::synthetic {

struct Shape {
  double cx, cy, radius;
  double lobe_amp[3], lobe_phase[3];          // radial lobes k = 2, 3, 5
  double limb_angle[2], limb_length[2];       // two capsule protrusions
  double eye_x, eye_y, eye_rx, eye_ry;        // elliptic sub-label inside the body
};

// Smooth displacement g(p) = sum of Gaussian bumps, scaled so max |g| over the image is `amplitude`.
struct Warp {
  std::vector<cv::Vec2d> centres, vectors;
  double sigma;
  cv::Vec2d at(double x, double y) const {
    cv::Vec2d g(0, 0);
    for (size_t k = 0; k < centres.size(); ++k) {
      const double dx = x - centres[k][0], dy = y - centres[k][1];
      g += vectors[k] * std::exp(-(dx * dx + dy * dy) / (2 * sigma * sigma));
    }
    return g;
  }
};

inline double uniform(std::mt19937& rng, double lo, double hi) {
  return lo + (hi - lo) * (static_cast<double>(rng()) / 4294967296.0);
}

inline Shape random_shape(int size, unsigned seed) {
  std::mt19937 rng(seed);
  Shape s;
  s.cx = size * uniform(rng, 0.42, 0.58);
  s.cy = size * uniform(rng, 0.42, 0.58);
  s.radius = size * uniform(rng, 0.2, 0.25);
  for (int k = 0; k < 3; ++k) {
    s.lobe_amp[k] = uniform(rng, 0.03, 0.12);
    s.lobe_phase[k] = uniform(rng, 0, 2 * M_PI);
  }
  for (int k = 0; k < 2; ++k) {
    s.limb_angle[k] = uniform(rng, 0, 2 * M_PI);
    s.limb_length[k] = s.radius * uniform(rng, 1.3, 1.7);
  }
  s.eye_x = s.cx + s.radius * uniform(rng, -0.3, 0.3);
  s.eye_y = s.cy + s.radius * uniform(rng, -0.3, 0.3);
  s.eye_rx = s.radius * uniform(rng, 0.12, 0.2);
  s.eye_ry = s.radius * uniform(rng, 0.08, 0.14);
  return s;
}

// 0 outside, 1 in the body, 2 in the eye.
inline int label_at(const Shape& s, double x, double y) {
  const double ex = (x - s.eye_x) / s.eye_rx, ey = (y - s.eye_y) / s.eye_ry;
  if (ex * ex + ey * ey < 1) return 2;
  const double dx = x - s.cx, dy = y - s.cy, th = std::atan2(dy, dx);
  const int lobes[3] = {2, 3, 5};
  double r = s.radius;
  for (int k = 0; k < 3; ++k) r += s.radius * s.lobe_amp[k] * std::cos(lobes[k] * th + s.lobe_phase[k]);
  if (dx * dx + dy * dy < r * r) return 1;
  for (int k = 0; k < 2; ++k) {  // capsule from the centre outwards, width radius/4
    const double ux = std::cos(s.limb_angle[k]), uy = std::sin(s.limb_angle[k]);
    const double t = std::min(std::max(dx * ux + dy * uy, 0.0), s.limb_length[k]);
    const double qx = dx - t * ux, qy = dy - t * uy;
    if (qx * qx + qy * qy < s.radius * s.radius / 16) return 1;
  }
  return 0;
}

// Bumps of width sigma = size * width (0.2: smooth over the layer; 0.1: several bends per limb).
inline Warp random_warp(int size, double amplitude, double width, unsigned seed) {
  std::mt19937 rng(seed);
  Warp w;
  w.sigma = size * width;
  for (int k = 0; k < 10; ++k) {
    w.centres.emplace_back(size * uniform(rng, 0.1, 0.9), size * uniform(rng, 0.1, 0.9));
    const double a = uniform(rng, 0, 2 * M_PI);
    w.vectors.emplace_back(std::cos(a), std::sin(a));
  }
  double peak = 0;
  for (int i = 0; i < size; i += 4)
    for (int j = 0; j < size; j += 4) peak = std::max(peak, cv::norm(w.at(j + 0.5, i + 0.5)));
  for (auto& v : w.vectors) v *= amplitude / peak;
  return w;
}

struct Case {
  cv::Mat template_mask, rectified_mask;      // uint8 0/255, or anti-aliased coverage
  cv::Mat template_labels, rectified_labels;  // uint8 0/1 (eye = 1)
  cv::Mat truth;                              // CV_32FC2 u: template(x) = rectified(x + u(x))
};

// Coverage (0..255) of a region by 4 x 4 sub-samples where the pixel centre and its 4-neighbour
// centres disagree (elsewhere the centre decides): what an anti-aliased painting gives.
template <typename Inside>
uchar coverage(Inside inside, double x, double y, bool antialias) {
  const bool c = inside(x, y);
  if (!antialias || (inside(x - 1, y) == c && inside(x + 1, y) == c && inside(x, y - 1) == c && inside(x, y + 1) == c))
    return c ? 255 : 0;
  int n = 0;
  for (int a = 0; a < 4; ++a)
    for (int b = 0; b < 4; ++b) n += inside(x - 0.375 + 0.25 * b, y - 0.375 + 0.25 * a);
  return static_cast<uchar>((n * 255 + 8) / 16);
}

// The rectified layer is the template seen through y -> y + g(y); the truth u solves x + u = y with
// y + g(y) = x, i.e. u(x) = -g(x + u(x)) (a contraction for smooth g, solved by fixed point).
inline Case make_case(int size, double amplitude, unsigned seed, double width = 0.2, bool antialias = false) {
  const Shape s = random_shape(size, seed);
  const Warp w = random_warp(size, amplitude, width, seed + 1000);
  auto in_template = [&](double x, double y) { return label_at(s, x, y) != 0; };
  auto in_rectified = [&](double x, double y) {
    const cv::Vec2d g = w.at(x, y);
    return label_at(s, x + g[0], y + g[1]) != 0;
  };
  Case c;
  c.template_mask.create(size, size, CV_8U);
  c.rectified_mask.create(size, size, CV_8U);
  c.template_labels.create(size, size, CV_8U);
  c.rectified_labels.create(size, size, CV_8U);
  c.truth.create(size, size, CV_32FC2);
  for (int i = 0; i < size; ++i)
    for (int j = 0; j < size; ++j) {
      const double x = j + 0.5, y = i + 0.5;
      const cv::Vec2d g = w.at(x, y);
      c.template_mask.at<uchar>(i, j) = coverage(in_template, x, y, antialias);
      c.rectified_mask.at<uchar>(i, j) = coverage(in_rectified, x, y, antialias);
      c.template_labels.at<uchar>(i, j) = label_at(s, x, y) == 2;
      c.rectified_labels.at<uchar>(i, j) = label_at(s, x + g[0], y + g[1]) == 2;
      cv::Vec2d u(0, 0);
      for (int it = 0; it < 12; ++it) u = -w.at(x + u[0], y + u[1]);
      c.truth.at<cv::Vec2f>(i, j) = cv::Vec2f(static_cast<float>(u[0]), static_cast<float>(u[1]));
    }
  return c;
}

// Mean endpoint error of a field against the truth over the template mask (alpha >= half).
inline double mean_epe(const cv::Mat& field, const cv::Mat& truth, const cv::Mat& mask) {
  double sum = 0;
  int n = 0;
  for (int i = 0; i < mask.rows; ++i)
    for (int j = 0; j < mask.cols; ++j)
      if (mask.at<uchar>(i, j) >= 128) {
        sum += cv::norm(field.at<cv::Vec2f>(i, j) - truth.at<cv::Vec2f>(i, j));
        ++n;
      }
  return n ? sum / n : 0;
}

}  // namespace toonsynth::elastic::synthetic
