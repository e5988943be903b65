// Test fixtures shared by the posing, raster and target-frame tests: an arm of two joined layers, and a
// textured disk layer warped by a known non-rigid map.
#pragma once

#include <Eigen/Dense>
#include <cmath>
#include <iostream>
#include <opencv2/core.hpp>
#include <vector>

#include "lattice_fixture.hpp"
#include "toonsynth/posing.hpp"
#include "toonsynth/raster.hpp"

namespace toonsynth::testing {

constexpr double kPi = 3.14159265358979323846;

// A lattice covering [x0, x1] x [y0, y1] with spacing h.
inline Lattice lattice(double x0, double y0, double x1, double y1, double h) {
  return testing::lattice(int(std::round((x1 - x0) / h)), int(std::round((y1 - y0) / h)), h, {x0, y0});
}

inline cv::Mat flat_rgba(cv::Size size, cv::Rect box, cv::Vec4f colour) {
  cv::Mat m(size, CV_32FC4, cv::Scalar::all(0));
  m(box).setTo(cv::Scalar(colour[0], colour[1], colour[2], colour[3]));
  return m;
}

inline Points transform(const Points& v, const Eigen::Matrix2d& a, const Eigen::Vector2d& t) {
  Points out(v.rows(), 2);
  for (Eigen::Index i = 0; i < v.rows(); ++i) out.row(i) = (a * v.row(i).transpose() + t).transpose();
  return out;
}

inline Eigen::Matrix2d rotation(double angle) {
  Eigen::Matrix2d r;
  r << std::cos(angle), -std::sin(angle), std::sin(angle), std::cos(angle);
  return r;
}

// An arm: shoulder (root) -> elbow -> wrist along y = 50, upper arm and forearm layers joined at the elbow.
struct Arm {
  Points template_joints{3, 2};
  std::vector<int> parents{-1, 0, 1};
  std::vector<PuppetLayer> layers;
  std::vector<Junction> junctions;
  Arm() {
    template_joints << 20, 50, 80, 50, 140, 50;
    const cv::Size canvas(160, 100);
    Lattice upper = lattice(10, 40, 90, 60, 5), fore = lattice(70, 40, 150, 60, 5);
    layers.push_back({upper.v, upper.t, {{0, {20, 50}}, {1, {80, 50}}},
                      flat_rgba(canvas, cv::Rect(12, 42, 76, 16), {1, 0, 0, 1}), cv::Mat()});
    layers.push_back({fore.v, fore.t, {{1, {80, 50}}, {2, {140, 50}}},
                      flat_rgba(canvas, cv::Rect(72, 42, 76, 16), {0, 0, 1, 1}), cv::Mat()});
    junctions.push_back({0, 1, {80, 50}, {80, 50}});
  }
  PuppetPoser poser(PoseOptions options = {}) const { return PuppetPoser(layers, junctions, template_joints, parents, options); }
};

// A textured disk layer on a 128 x 128 template, warped by a known non-rigid map
// z = A (x + u(x)) + t (a scaled, sheared rotation of the lattice plus a smooth residual u).
struct WarpedDisk {
  static cv::Vec3f texture_at(double x, double y) {
    return cv::Vec3f(float(0.5 + 0.4 * std::sin(x / 7) * std::cos(y / 9)), float(0.5 + 0.4 * std::cos(x / 11 + y / 13)),
                     float(0.3 + 0.2 * std::sin((x - y) / 10)));
  }
  static Eigen::Vector2d residual_at(const Eigen::Vector2d& p) {
    return Eigen::Vector2d(2.5 * std::sin(p.y() / 20), 2.0 * std::cos(p.x() / 25));
  }
  const Eigen::Vector2d centre{64, 64};
  const double radius = 45;
  const cv::Size size{256, 256};  // output
  cv::Mat texture, residual;
  Lattice mesh = lattice(4, 4, 124, 124, 8);
  Eigen::Matrix2d a;
  Eigen::Vector2d t{40, 20};

  WarpedDisk() : texture(128, 128, CV_32FC4), residual(128, 128, CV_32FC2) {
    for (int i = 0; i < texture.rows; ++i)
      for (int j = 0; j < texture.cols; ++j) {
        const Eigen::Vector2d p(j + 0.5, i + 0.5);
        const cv::Vec3f c = texture_at(p.x(), p.y());
        texture.at<cv::Vec4f>(i, j) = cv::Vec4f(c[0], c[1], c[2], (p - centre).norm() < radius ? 1.0f : 0.0f);
        const Eigen::Vector2d u = residual_at(p);
        residual.at<cv::Vec2f>(i, j) = cv::Vec2f(float(u.x()), float(u.y()));
      }
    Eigen::Matrix2d shear;
    shear << 1, 0.15, 0, 1;
    a = 1.1 * rotation(25 * kPi / 180) * shear;
  }
  Points posed() const { return transform(mesh.v, a, t); }

  // Compares a render with the analytic warp: PSNR over pixels 1.5 px inside the disk, and the
  // fraction of all pixels whose label is right.
  void expect_reproduced(const RenderResult& out, int layer, const char* what) const {
    const Eigen::Matrix2d a_inv = a.inverse();
    double sq = 0;
    int n_inside = 0, agree = 0;
    for (int r = 0; r < size.height; ++r)
      for (int c = 0; c < size.width; ++c) {
        const Eigen::Vector2d y = a_inv * (Eigen::Vector2d(c + 0.5, r + 0.5) - t);
        Eigen::Vector2d x = y;
        for (int k = 0; k < 50; ++k) x = y - residual_at(x);
        const double d = (x - centre).norm();
        agree += out.labels.at<int>(r, c) == (d < radius ? label_id(layer, 0) : 0);
        if (d < radius - 1.5) {
          const cv::Vec3f g = texture_at(x.x(), x.y());
          const cv::Vec4f o = out.rgba.at<cv::Vec4f>(r, c);
          for (int ch = 0; ch < 3; ++ch) sq += (o[ch] - g[ch]) * (o[ch] - g[ch]);
          ++n_inside;
        }
      }
    const double psnr = 10 * std::log10(1.0 / (sq / (3.0 * n_inside)));
    const double agreement = double(agree) / size.area();
    std::cout << "[ " << what << " ] PSNR inside " << psnr << " dB over " << n_inside << " px, label agreement "
              << 100 * agreement << " %\n";
    EXPECT_GT(n_inside, 5000);
    EXPECT_GE(psnr, 35.0);
    EXPECT_GE(agreement, 0.99);
  }
};

}  // namespace toonsynth::testing
