// The benchmark scene of the posing, guides and target-frame benches: a 10-layer humanoid puppet on a
// 1024 x 1024 template, 9 voted source frames (the paper's N = 4 window), lattice cells of 12 px.
#pragma once

#include <cmath>
#include <memory>
#include <opencv2/imgproc.hpp>
#include <random>

#include "../tests/lattice_fixture.hpp"
#include "toonsynth/posing.hpp"
#include "toonsynth/target_frame.hpp"

namespace toonsynth::bench {

constexpr int kSize = 1024, kVoted = 9, kCell = 12;

struct Scene {
  std::unique_ptr<PuppetPoser> poser;
  VotedFrames vote;
  Points target;
  cv::Size size{kSize, kSize};

  GuideOptions guide_options() const {  // the defaults, at the scene's size
    GuideOptions options;
    options.size = size;
    return options;
  }
};

// The 18 canonical joints (in the pipeline's canonical order) of a standing figure in a 1024 x 1024 template.
inline Points template_skeleton() {
  Points j(18, 2);
  j << 512, 560, 512, 420, 512, 280, 512, 170,  // pelvis spine neck head
      432, 300, 400, 440, 390, 570,             // l shoulder elbow wrist
      592, 300, 624, 440, 634, 570,             // r shoulder elbow wrist
      462, 580, 452, 740, 447, 900, 430, 950,   // l hip knee ankle toe
      562, 580, 572, 740, 577, 900, 594, 950;   // r hip knee ankle toe
  return j;
}

// A lattice of roughly `half_width` around the segment a-b, in template space, with its texture.
inline PuppetLayer limb(const Points& joints, int a, int b, double half_width, cv::Scalar colour) {
  const Eigen::Vector2d p = joints.row(a).transpose(), q = joints.row(b).transpose();
  const Eigen::Vector2d lo = p.cwiseMin(q) - Eigen::Vector2d::Constant(half_width);
  const Eigen::Vector2d hi = p.cwiseMax(q) + Eigen::Vector2d::Constant(half_width);
  const int nx = int(std::ceil((hi.x() - lo.x()) / kCell)), ny = int(std::ceil((hi.y() - lo.y()) / kCell));
  PuppetLayer layer;
  testing::Lattice grid = testing::lattice(nx, ny, kCell, lo);
  layer.rest = std::move(grid.v);
  layer.triangles = std::move(grid.t);
  layer.attachments = {{a, p}, {b, q}};
  layer.texture = cv::Mat(kSize, kSize, CV_8UC4, cv::Scalar::all(0));
  cv::line(layer.texture, cv::Point(int(p.x()), int(p.y())), cv::Point(int(q.x()), int(q.y())), colour,
           int(1.6 * half_width), cv::LINE_AA);
  // Some texture for the filter to smooth.
  cv::Mat noise(kSize, kSize, CV_8UC4);
  cv::randu(noise, cv::Scalar::all(0), cv::Scalar(60, 60, 60, 0));
  cv::Mat mask;
  cv::extractChannel(layer.texture, mask, 3);
  cv::add(layer.texture, noise, layer.texture, mask);
  return layer;
}

inline Scene make_scene() {
  const Points joints = template_skeleton();
  const std::vector<int> parents = {-1, 0, 1, 2, 2, 4, 5, 2, 7, 8, 0, 10, 11, 12, 0, 14, 15, 16};
  std::vector<PuppetLayer> layers;
  const int bones[10][2] = {{0, 2}, {2, 3}, {4, 5}, {5, 6}, {7, 8}, {8, 9}, {10, 11}, {11, 12}, {14, 15}, {15, 16}};
  const double widths[10] = {90, 60, 32, 28, 32, 28, 40, 34, 40, 34};
  for (int l = 0; l < 10; ++l)
    layers.push_back(limb(joints, bones[l][0], bones[l][1], widths[l], cv::Scalar(40 + 20 * l, 200 - 15 * l, 120, 255)));
  std::vector<Junction> junctions = {{0, 1, {512, 280}, {512, 280}}, {0, 2, {432, 300}, {432, 300}},
                                          {2, 3, {400, 440}, {400, 440}}, {0, 4, {592, 300}, {592, 300}},
                                          {4, 5, {624, 440}, {624, 440}}, {0, 6, {462, 580}, {462, 580}},
                                          {6, 7, {452, 740}, {452, 740}}, {0, 8, {562, 580}, {562, 580}},
                                          {8, 9, {572, 740}, {572, 740}}};
  Scene s;
  s.poser = std::make_unique<PuppetPoser>(layers, junctions, joints, parents);
  std::mt19937 rng(1);
  std::normal_distribution<double> jitter(0.0, 6.0);
  s.vote.weights.assign(kVoted, 1.0 / kVoted);
  s.vote.meshes.resize(10);
  s.vote.residuals.resize(10);
  s.vote.textures.resize(10);
  for (int k = 0; k < kVoted; ++k) {
    Points src = joints;
    for (int j = 0; j < 18; ++j) src.row(j) += Eigen::RowVector2d(jitter(rng), jitter(rng));
    s.vote.source_joints.push_back(src);
    cv::Mat residual(kSize, kSize, CV_32FC2);
    cv::randu(residual, cv::Scalar::all(-1), cv::Scalar::all(1));
    cv::GaussianBlur(residual, residual, cv::Size(0, 0), 8);
    for (int l = 0; l < 10; ++l) {
      // P_d: the rest mesh, gently bent, carried into the source frame by the layer's bone frame.
      Points bent = layers[l].rest;
      for (Eigen::Index v = 0; v < bent.rows(); ++v) bent(v, 0) += 4 * std::sin(bent(v, 1) / 40.0 + k);
      s.vote.meshes[l].push_back(s.poser->to_local(l, src).inverse().apply(bent));
      s.vote.residuals[l].push_back(residual);
      s.vote.textures[l].push_back(layers[l].texture);
    }
  }
  s.target = joints;
  for (int j = 0; j < 18; ++j) s.target.row(j) += Eigen::RowVector2d(jitter(rng), jitter(rng));
  return s;
}

inline Scene& scene() {
  static Scene s = make_scene();
  return s;
}

// The template lattice of every layer: what posing starts from.
inline std::vector<Points> rest_meshes(const Scene& s) {
  std::vector<Points> rest;
  for (int l = 0; l < s.poser->num_layers(); ++l) rest.push_back(s.poser->layer(l).rest);
  return rest;
}

}  // namespace toonsynth::bench
