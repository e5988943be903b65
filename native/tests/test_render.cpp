// Posing, rasterising and the guides G_seg, G_app (render.hpp).
#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <iostream>
#include <opencv2/imgproc.hpp>
#include <opencv2/ximgproc.hpp>
#include <random>

#include "lattice_fixture.hpp"
#include "test_support.hpp"
#include "toonsynth/render.hpp"

namespace toonsynth {
namespace {

constexpr double kPi = 3.14159265358979323846;

using testing::Lattice;

// A lattice covering [x0, x1] x [y0, y1] with spacing h.
Lattice lattice(double x0, double y0, double x1, double y1, double h) {
  return testing::lattice(int(std::round((x1 - x0) / h)), int(std::round((y1 - y0) / h)), h, {x0, y0});
}

cv::Mat flat_rgba(cv::Size size, cv::Rect box, cv::Vec4f colour) {
  cv::Mat m(size, CV_32FC4, cv::Scalar::all(0));
  m(box).setTo(cv::Scalar(colour[0], colour[1], colour[2], colour[3]));
  return m;
}

MeshVertices transform(const MeshVertices& v, const Eigen::Matrix2d& a, const Eigen::Vector2d& t) {
  MeshVertices out(v.rows(), 2);
  for (Eigen::Index i = 0; i < v.rows(); ++i) out.row(i) = (a * v.row(i).transpose() + t).transpose();
  return out;
}

Eigen::Matrix2d rotation(double angle) {
  Eigen::Matrix2d r;
  r << std::cos(angle), -std::sin(angle), std::sin(angle), std::cos(angle);
  return r;
}

// An arm: shoulder (root) -> elbow -> wrist along y = 50, upper arm and forearm layers joined at the elbow.
struct Arm {
  MeshVertices template_joints{3, 2};
  std::vector<int> parents{-1, 0, 1};
  std::vector<PuppetLayer> layers;
  std::vector<LayerJunction> junctions;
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

TEST(PuppetPoser, TemplateSkeletonGivesTheRestMeshes) {
  const Arm arm;
  const PuppetPoser poser = arm.poser();
  const auto posed = poser.pose({arm.layers[0].rest, arm.layers[1].rest}, arm.template_joints);
  for (int l = 0; l < 2; ++l) EXPECT_LE((posed[l] - arm.layers[l].rest).cwiseAbs().maxCoeff(), 1e-6);
}

TEST(PuppetPoser, RigidSkeletonMotionMovesTheLayersRigidly) {
  const Arm arm;
  const PuppetPoser poser = arm.poser();
  const Eigen::Matrix2d r = rotation(2.2);
  const Eigen::Vector2d t(300, -40);
  const auto posed = poser.pose({arm.layers[0].rest, arm.layers[1].rest}, transform(arm.template_joints, r, t));
  for (int l = 0; l < 2; ++l) EXPECT_LE((posed[l] - transform(arm.layers[l].rest, r, t)).cwiseAbs().maxCoeff(), 1e-4);
}

TEST(PuppetPoser, ArapIterationsCloseTheJunctionWhenABoneGrows) {
  // Upper arm 10% longer and the elbow bent 90 degrees: bone frames alone leave a 3 px gap at the elbow.
  const Arm arm;
  MeshVertices target(3, 2);
  target << 20, 50, 86, 50, 86, 110;
  auto gap_and_attachment_error = [&](int iterations) {
    PoseOptions options;
    options.iterations = iterations;
    const PuppetPoser poser = arm.poser(options);
    const auto posed = poser.pose({arm.layers[0].rest, arm.layers[1].rest}, target);
    auto at = [&](int l, Eigen::Vector2d p) {  // the template point p on posed layer l
      auto [tri, w] = poser.solver(l).locate(p);
      Eigen::Vector2d q = Eigen::Vector2d::Zero();
      for (int k = 0; k < 3; ++k) q += w[k] * posed[l].row(arm.layers[l].triangles(tri, k)).transpose();
      return q;
    };
    const double gap = (at(0, {80, 50}) - at(1, {80, 50})).norm();
    const double attach = std::max({(at(0, {20, 50}) - target.row(0).transpose()).norm(),
                                    (at(1, {140, 50}) - target.row(2).transpose()).norm(),
                                    (at(0, {80, 50}) - target.row(1).transpose()).norm()});
    return std::make_pair(gap, attach);
  };
  const auto [gap0, attach0] = gap_and_attachment_error(0);
  const auto [gap, attach] = gap_and_attachment_error(6);
  std::cout << "[ elbow gap ] bone frames only " << gap0 << " px, after ARAP " << gap << " px; attachment error "
            << attach0 << " -> " << attach << " px\n";
  EXPECT_NEAR(gap0, 3.0, 1e-6);
  EXPECT_LT(gap, 0.5);
  EXPECT_LT(attach, 1.0);
}

TEST(PuppetPoser, BadPuppetIsAClearError) {
  Arm arm;
  arm.layers[1].attachments.clear();
  try {
    arm.poser();
    FAIL() << "no error";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("layers[1]"), std::string::npos) << e.what();
  }
  Arm arm2;
  arm2.junctions[0].layer_b = 5;
  EXPECT_THROW(arm2.poser(), std::invalid_argument);
  Arm arm3;
  arm3.layers[0].sublabels = cv::Mat(arm3.layers[0].texture.size(), CV_8UC1, cv::Scalar(15));
  EXPECT_THROW(arm3.poser(), std::invalid_argument);
}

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
  MeshVertices posed() const { return transform(mesh.v, a, t); }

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

TEST(RenderLayers, KnownDeformationReproducesTheWarpedImage) {
  const WarpedDisk disk;
  LayerDraw draw;
  draw.rest = &disk.mesh.v;
  draw.triangles = &disk.mesh.t;
  draw.posed = disk.posed();
  draw.texture = disk.texture;
  draw.residual = disk.residual;
  draw.layer_index = 2;
  disk.expect_reproduced(render_layers({draw}, disk.size), 2, "known warp");
}

TEST(TargetGuides, ReproducesTheExemplarFrameAtItsOwnPose) {
  // The exemplar: the template warped by a non-rigid P_d plus a residual P_r, its stylized skeleton
  // S_p = the deformed attachment points. Voting that single frame and posing it on S_p itself must
  // give back the exemplar frame.
  const WarpedDisk disk;
  MeshVertices template_joints(2, 2);
  template_joints << 40, 64, 90, 64;
  PuppetLayer layer{disk.mesh.v, disk.mesh.t, {{0, {40, 64}}, {1, {90, 64}}}, disk.texture, cv::Mat()};
  const PuppetPoser poser({layer}, {}, template_joints, {-1, 0});
  VotedFrames vote;
  vote.weights = {1.0};
  vote.source_joints = {transform(template_joints, disk.a, disk.t)};
  vote.meshes = {{disk.posed()}};
  vote.residuals = {{disk.residual}};
  vote.textures = {{disk.texture}};
  GuideOptions options;
  options.size = disk.size;
  const TargetGuides out = target_guides(poser, vote, vote.source_joints[0], options);
  EXPECT_LE((out.posed[0] - disk.posed()).cwiseAbs().maxCoeff(), 1e-4);
  disk.expect_reproduced(out.render, 0, "exemplar round trip");
}

TEST(ComposedMap, IsTheMeshAffineMapAfterTheField) {
  // P affine (so exact on any triangle), u a known field: M(x) = A (x + u(x)) + t at pixel centres.
  const WarpedDisk disk;
  const cv::Rect grid(20, 30, 60, 40);
  const cv::Mat m = composed_map(disk.mesh.v, disk.mesh.t, disk.posed(), grid, disk.residual, {0, 0});
  ASSERT_EQ(m.size(), grid.size());
  double worst = 0;
  for (int i = 0; i < m.rows; ++i)
    for (int j = 0; j < m.cols; ++j) {
      const Eigen::Vector2d x(grid.x + j + 0.5, grid.y + i + 0.5);
      const cv::Vec2f u = disk.residual.at<cv::Vec2f>(grid.y + i, grid.x + j);
      const Eigen::Vector2d want = disk.a * (x + Eigen::Vector2d(u[0], u[1])) + disk.t;
      const cv::Vec2f got = m.at<cv::Vec2f>(i, j);
      worst = std::max(worst, (want - Eigen::Vector2d(got[0], got[1])).norm());
    }
  EXPECT_LE(worst, 1e-3);  // float32 storage of positions ~200 px
  // Just off the mesh (the lattice spans 4..124) the nearest triangle's map is extended (here the same
  // affine map); more than 32 px off, NaN.
  const cv::Mat near = composed_map(disk.mesh.v, disk.mesh.t, disk.posed(), cv::Rect(0, 0, 2, 2));
  const Eigen::Vector2d want = disk.a * Eigen::Vector2d(0.5, 0.5) + disk.t;
  EXPECT_NEAR(near.at<cv::Vec2f>(0, 0)[0], want.x(), 1e-3);
  EXPECT_NEAR(near.at<cv::Vec2f>(0, 0)[1], want.y(), 1e-3);
  const cv::Mat off = composed_map(disk.mesh.v, disk.mesh.t, disk.posed(), cv::Rect(160, 160, 2, 2));
  EXPECT_TRUE(std::isnan(off.at<cv::Vec2f>(0, 0)[0]));
  EXPECT_THROW(composed_map(disk.mesh.v, disk.mesh.t, disk.posed().topRows(3), grid), std::invalid_argument);
}

TEST(TargetGuides, SampledExemplarReproducesThePaintedLayerExactly) {
  // The painted frame is the ground-truth warp of the textured disk; its composed map is built from the
  // same P_d and P_r. Rendered at its own pose, sampling the painted layer gives back its pixels (one
  // interpolation at pixel centres), where a rectified P_t image resampled again does not.
  const WarpedDisk disk;
  cv::Mat painted(disk.size, CV_32FC4, cv::Scalar::all(0));
  const Eigen::Matrix2d a_inv = disk.a.inverse();
  for (int r = 0; r < painted.rows; ++r)
    for (int c = 0; c < painted.cols; ++c) {
      const Eigen::Vector2d y = a_inv * (Eigen::Vector2d(c + 0.5, r + 0.5) - disk.t);
      Eigen::Vector2d x = y;
      for (int k = 0; k < 50; ++k) x = y - WarpedDisk::residual_at(x);
      const cv::Vec3f g = WarpedDisk::texture_at(x.x(), x.y());
      if ((x - disk.centre).norm() < disk.radius) painted.at<cv::Vec4f>(r, c) = cv::Vec4f(g[0], g[1], g[2], 1.0f);
    }
  MeshVertices template_joints(2, 2);
  template_joints << 40, 64, 90, 64;
  PuppetLayer layer{disk.mesh.v, disk.mesh.t, {{0, {40, 64}}, {1, {90, 64}}}, disk.texture, cv::Mat()};
  const PuppetPoser poser({layer}, {}, template_joints, {-1, 0});
  const cv::Rect crop(0, 0, 128, 128);
  VotedFrames vote;
  vote.weights = {1.0};
  vote.source_joints = {transform(template_joints, disk.a, disk.t)};
  vote.meshes = {{disk.posed()}};
  vote.residuals = {{disk.residual}};
  vote.crops = {crop};
  ExemplarLayer ex;
  ex.image = painted;
  ex.map = composed_map(disk.mesh.v, disk.mesh.t, disk.posed(), crop, disk.residual, crop.tl());
  vote.exemplars = {{ex}};
  GuideOptions options;
  options.size = disk.size;
  const TargetGuides out = target_guides(poser, vote, vote.source_joints[0], options);
  // Wherever the painted layer is opaque and the render covers it, the pixel is the painted pixel.
  double sq = 0;
  int n = 0, agree = 0, fg = 0;
  for (int r = 0; r < painted.rows; ++r)
    for (int c = 0; c < painted.cols; ++c) {
      const cv::Vec4f p = painted.at<cv::Vec4f>(r, c), o = out.render.rgba.at<cv::Vec4f>(r, c);
      const bool in_truth = p[3] >= 0.5f, in_render = out.render.labels.at<int>(r, c) != 0;
      fg += in_truth || in_render;
      agree += in_truth && in_render;
      if (p[3] == 1.0f && o[3] == 1.0f) {
        for (int ch = 0; ch < 3; ++ch) sq += (o[ch] - p[ch]) * (o[ch] - p[ch]);
        ++n;
      }
    }
  const double psnr = 10 * std::log10(1.0 / (sq / (3.0 * n)));
  std::cout << "[ sampled exemplar ] PSNR " << psnr << " dB over " << n << " px, label agreement "
            << 100.0 * agree / fg << " %\n";
  EXPECT_GT(n, 5000);
  EXPECT_GE(psnr, 60.0);
  EXPECT_GE(double(agree) / fg, 0.999);
  // A map of the wrong size is a clear error.
  vote.exemplars[0][0].map = ex.map(cv::Rect(0, 0, 10, 10)).clone();
  EXPECT_THROW(target_guides(poser, vote, vote.source_joints[0], options), std::invalid_argument);
}

TEST(PuppetPoser, OffsetsKeepAFramesOwnMeshOnItsOwnSkeleton) {
  // Two layers meet at the elbow, but in the painted frame the forearm's elbow point sits 4 px below
  // the upper arm's: the stylized elbow S_p is their mean. Posing on S_p pulls both onto it; with the
  // frame's own offsets the frame's meshes stay as they were.
  const Arm arm;
  const PuppetPoser poser = arm.poser();
  std::vector<MeshVertices> frame = {arm.layers[0].rest, arm.layers[1].rest};
  for (Eigen::Index v = 0; v < frame[1].rows(); ++v) frame[1](v, 1) += 4;
  MeshVertices sp = arm.template_joints;
  sp(1, 1) += 2;  // the elbow: mean of the two layers' elbow points
  sp(2, 1) += 4;
  std::vector<MeshVertices> local;
  for (int l = 0; l < 2; ++l) local.push_back(poser.to_local(l, sp).apply(frame[l]));
  const PoseOffsets offsets = poser.blend_offsets({{frame[0]}, {frame[1]}}, {sp}, {1.0});
  const auto kept = poser.pose(local, sp, &offsets);
  const auto pulled = poser.pose(local, sp);
  double kept_err = 0, pulled_err = 0;
  for (int l = 0; l < 2; ++l) {
    kept_err = std::max(kept_err, (kept[l] - frame[l]).cwiseAbs().maxCoeff());
    pulled_err = std::max(pulled_err, (pulled[l] - frame[l]).cwiseAbs().maxCoeff());
  }
  std::cout << "[ own skeleton ] max vertex change with offsets " << kept_err << " px, without " << pulled_err << " px\n";
  EXPECT_LE(kept_err, 1e-6);
  EXPECT_GT(pulled_err, 1.0);
}

TEST(RenderLayers, AFoldShowsTheOpaqueSideWhateverTheTriangleOrder) {
  // A strip folded in half: its left (opaque) half is mirrored onto its right (transparent) half. Both
  // cover the same pixels; the opaque sample wins for either triangle order.
  const Lattice strip = lattice(0, 0, 40, 20, 4);
  cv::Mat tex = flat_rgba(cv::Size(48, 24), cv::Rect(0, 0, 20, 20), {1, 0, 0, 1});
  MeshVertices folded = strip.v;
  for (Eigen::Index v = 0; v < folded.rows(); ++v) folded(v, 0) = 20 + std::abs(folded(v, 0) - 20) + 10;
  const MeshTriangles reversed = strip.t.colwise().reverse();
  for (const MeshTriangles* tris : {&strip.t, &reversed}) {
    LayerDraw d;
    d.rest = &strip.v;
    d.triangles = tris;
    d.posed = folded;
    d.texture = tex;
    const RenderResult out = render_layers({d}, cv::Size(80, 30));
    int red = 0, holes = 0;
    for (int r = 2; r < 18; ++r)
      for (int c = 32; c < 48; ++c) {
        const cv::Vec4f p = out.rgba.at<cv::Vec4f>(r, c);
        red += p[3] == 1.0f && p[0] == 1.0f;
        holes += p[3] < 1.0f;
      }
    EXPECT_EQ(holes, 0);
    EXPECT_EQ(red, 16 * 16);
  }
}

TEST(RenderLayers, LaterLayersAreDrawnOnTop) {
  const Arm arm;
  std::vector<LayerDraw> draws;
  for (int l : {1, 0}) {
    LayerDraw d;
    d.rest = &arm.layers[l].rest;
    d.triangles = &arm.layers[l].triangles;
    d.posed = arm.layers[l].rest;
    d.texture = arm.layers[l].texture;
    d.layer_index = l;
    draws.push_back(d);
  }
  const RenderResult out = render_layers(draws, cv::Size(160, 100));
  EXPECT_EQ(out.labels.at<int>(50, 80), label_id(0, 0));  // the overlap shows the upper arm, drawn last
  EXPECT_EQ(out.labels.at<int>(50, 120), label_id(1, 0));
  EXPECT_EQ(out.labels.at<int>(10, 10), 0);
  EXPECT_FLOAT_EQ(out.rgba.at<cv::Vec4f>(50, 80)[0], 1.0f);
  EXPECT_FLOAT_EQ(out.rgba.at<cv::Vec4f>(50, 80)[2], 0.0f);
}

// Two flat-coloured layers with soft edges (alpha ramps across x for the back one, across y for the
// front one) at their rest pose: every output pixel is the analytic straight-alpha "over" of the two,
// the partly transparent rim and overlap included (an opaque-only comparison cannot see premultiplied
// colour left in the output, nor a wrong depth order where the front layer is partly transparent).
TEST(RenderLayers, SoftEdgesGiveTheAnalyticStraightAlphaOver) {
  const cv::Size size(60, 40);
  const Lattice grid = lattice(0, 0, 60, 40, 5);
  const cv::Vec3f back_colour(0.9f, 0.5f, 0.2f), front_colour(0.1f, 0.3f, 0.8f);
  auto back_alpha = [](int c) { return std::clamp((c - 5) / 30.0f, 0.0f, 1.0f); };
  auto front_alpha = [](int r) { return r < 20 ? 0.0f : std::min(0.15f * (r - 19), 0.9f); };  // never opaque
  cv::Mat back(size, CV_32FC4), front(size, CV_32FC4);
  for (int r = 0; r < size.height; ++r)
    for (int c = 0; c < size.width; ++c) {
      back.at<cv::Vec4f>(r, c) = cv::Vec4f(back_colour[0], back_colour[1], back_colour[2], back_alpha(c));
      front.at<cv::Vec4f>(r, c) = cv::Vec4f(front_colour[0], front_colour[1], front_colour[2], front_alpha(r));
    }
  std::vector<LayerDraw> draws(2);
  for (int l = 0; l < 2; ++l) {
    draws[l].rest = &grid.v;
    draws[l].triangles = &grid.t;
    draws[l].posed = grid.v;
    draws[l].texture = l ? front : back;
    draws[l].layer_index = l;
  }
  const RenderResult out = render_layers(draws, size);  // draws[1] (front) last: on top
  int partial = 0;
  double worst_colour = 0, worst_alpha = 0;
  for (int r = 0; r < size.height; ++r)
    for (int c = 0; c < size.width; ++c) {
      const float ab = back_alpha(c), af = front_alpha(r), a = af + ab * (1 - af);
      const cv::Vec4f o = out.rgba.at<cv::Vec4f>(r, c);
      worst_alpha = std::max(worst_alpha, double(std::abs(o[3] - a)));
      if (a <= 0) continue;
      partial += a < 1;
      for (int ch = 0; ch < 3; ++ch) {
        const float want = (front_colour[ch] * af + back_colour[ch] * ab * (1 - af)) / a;
        worst_colour = std::max(worst_colour, double(std::abs(o[ch] - want)));
      }
    }
  EXPECT_GT(partial, 1000);
  EXPECT_LT(worst_alpha, 1e-5);
  EXPECT_LT(worst_colour, 1e-4);
}

TEST(SegmentationGuide, PaletteColoursAreFarApart) {
  cv::Mat labels(1, 512, CV_32SC1);
  for (int n = 0; n < 512; ++n) labels.at<int>(0, n) = n;
  const cv::Mat seg = segmentation_guide(labels);
  int min_pair = 255, min_background = 255;
  for (int a = 1; a < 512; ++a) {
    const cv::Vec3b ca = seg.at<cv::Vec3b>(0, a);
    for (int ch = 0; ch < 3; ++ch) min_background = std::min(min_background, int(ca[ch]));
    for (int b = a + 1; b < 512; ++b) {
      const cv::Vec3b cb = seg.at<cv::Vec3b>(0, b);
      int largest = 0;
      for (int ch = 0; ch < 3; ++ch) largest = std::max(largest, std::abs(int(ca[ch]) - int(cb[ch])));
      min_pair = std::min(min_pair, largest);
    }
  }
  EXPECT_EQ(seg.at<cv::Vec3b>(0, 0), cv::Vec3b(0, 0, 0));
  EXPECT_GE(min_pair, 32);
  EXPECT_GE(min_background, 31);
  labels.at<int>(0, 3) = 512;
  EXPECT_THROW(segmentation_guide(labels), std::invalid_argument);
}

TEST(AppearanceGuide, NeverMixesTwoLayers) {
  // Two layers side by side, each textured in its own channel only: after filtering, no pixel of one
  // layer may carry any of the other layer's channel.
  const cv::Size size(80, 60);
  cv::Mat rgba(size, CV_32FC4), labels(size, CV_32SC1);
  std::mt19937 rng(7);
  std::uniform_real_distribution<float> noise(0.2f, 0.8f);
  for (int i = 0; i < size.height; ++i)
    for (int j = 0; j < size.width; ++j) {
      const bool left = j < 37 + (i % 7);  // a ragged border
      labels.at<int>(i, j) = left ? label_id(0, 0) : label_id(1, 0);
      rgba.at<cv::Vec4f>(i, j) = left ? cv::Vec4f(noise(rng), 0, 0, 1) : cv::Vec4f(0, 0, noise(rng), 1);
    }
  const cv::Mat app = appearance_guide(rgba, labels, 5.0);
  for (int i = 0; i < size.height; ++i)
    for (int j = 0; j < size.width; ++j) {
      const cv::Vec4f p = app.at<cv::Vec4f>(i, j);
      const bool left = labels.at<int>(i, j) == label_id(0, 0);
      EXPECT_EQ(left ? p[2] : p[0], 0.0f) << i << "," << j;
      EXPECT_GE(left ? p[0] : p[2], 0.2f);
      EXPECT_LE(left ? p[0] : p[2], 0.8f);
      EXPECT_FLOAT_EQ(p[3], 1.0f);
    }
  // Flat layers stay exactly flat, and it did smooth: the noise's spread dropped.
  cv::Scalar mean_in, std_in, mean_out, std_out;
  cv::Mat red_in, red_out;
  cv::extractChannel(rgba(cv::Rect(0, 0, 30, 60)), red_in, 0);
  cv::extractChannel(app(cv::Rect(0, 0, 30, 60)), red_out, 0);
  cv::meanStdDev(red_in, mean_in, std_in);
  cv::meanStdDev(red_out, mean_out, std_out);
  EXPECT_LT(std_out[0], 0.25 * std_in[0]);
}

TEST(AppearanceGuide, MatchesOpenCvJointBilateralInsideOneLabel) {
  // Inside one label the joint image is constant: OpenCV's joint bilateral filter is then a spatial
  // Gaussian over a disk of diameter 6 sigma + 1, our filter one over the square window.
  const cv::Size size(120, 120);
  cv::Mat rgb(size, CV_32FC3);
  cv::randu(rgb, 0.0f, 1.0f);
  cv::GaussianBlur(rgb, rgb, cv::Size(0, 0), 2.0);
  cv::Mat rgba;
  cv::cvtColor(rgb, rgba, cv::COLOR_RGB2RGBA);
  const cv::Mat labels(size, CV_32SC1, cv::Scalar(label_id(3, 0)));
  const cv::Mat ours = appearance_guide(rgba, labels, 5.0);
  cv::Mat seg;
  segmentation_guide(labels).convertTo(seg, CV_32FC3);
  cv::Mat theirs;
  cv::ximgproc::jointBilateralFilter(seg, rgb, theirs, 31, 1.0, 5.0);
  double worst = 0;
  for (int i = 20; i < 100; ++i)
    for (int j = 20; j < 100; ++j)
      for (int ch = 0; ch < 3; ++ch)
        worst = std::max(worst, double(std::abs(ours.at<cv::Vec4f>(i, j)[ch] - theirs.at<cv::Vec3f>(i, j)[ch])));
  std::cout << "[ vs OpenCV jointBilateralFilter ] max difference " << worst << "\n";
  EXPECT_LT(worst, 0.01);
}

TEST(TargetGuides, FullModeWithTheTemplateAsOnlyExampleEqualsSkeletonOnly) {
  const Arm arm;
  const PuppetPoser poser = arm.poser();
  // Two voted frames showing the undeformed puppet in two different source poses.
  VotedFrames vote;
  vote.weights = {0.4, 0.6};
  for (double angle : {0.3, -0.5}) {
    const Eigen::Matrix2d r = rotation(angle);
    const Eigen::Vector2d t(30, 10);
    vote.source_joints.push_back(transform(arm.template_joints, r, t));
  }
  vote.meshes.resize(2);
  vote.residuals.resize(2);
  vote.textures.resize(2);
  for (int l = 0; l < 2; ++l)
    for (int k = 0; k < 2; ++k) {
      vote.meshes[l].push_back(poser.to_local(l, vote.source_joints[k]).inverse().apply(arm.layers[l].rest));
      vote.residuals[l].push_back(cv::Mat(arm.layers[l].texture.size(), CV_32FC2, cv::Scalar::all(0)));
      vote.textures[l].push_back(arm.layers[l].texture);
    }
  MeshVertices target(3, 2);
  target << 40, 60, 90, 90, 150, 70;
  GuideOptions options;
  options.size = cv::Size(200, 160);
  options.mode = BlendMode::SkeletonOnly;
  const TargetGuides base = target_guides(poser, vote, target, options);
  options.mode = BlendMode::Full;
  const TargetGuides full = target_guides(poser, vote, target, options);
  for (int l = 0; l < 2; ++l) EXPECT_LE((full.posed[l] - base.posed[l]).cwiseAbs().maxCoeff(), 1e-4);
  EXPECT_EQ(cv::countNonZero(full.render.labels != base.render.labels), 0);
  EXPECT_LE(cv::norm(full.app, base.app, cv::NORM_INF), 1e-4);
  EXPECT_GT(cv::countNonZero(full.render.labels), 1500);
  EXPECT_EQ(full.seg.type(), CV_8UC3);

  VotedFrames empty;
  try {
    target_guides(poser, empty, target, options);
    FAIL() << "no error";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("empty vote"), std::string::npos);
  }
  vote.weights = {0.4, 0.4};
  EXPECT_THROW(target_guides(poser, vote, target, options), std::invalid_argument);
}

TEST(TargetGuides, ByteIdenticalOnOneAndTwoThreads) {
  const Arm arm;
  const PuppetPoser poser = arm.poser();
  VotedFrames vote;
  vote.weights = {0.3, 0.7};
  vote.meshes.resize(2);
  vote.residuals.resize(2);
  vote.textures.resize(2);
  for (int k = 0; k < 2; ++k) {
    MeshVertices joints = arm.template_joints;
    joints(2, 1) += 10 * k;
    vote.source_joints.push_back(joints);
    for (int l = 0; l < 2; ++l) {
      MeshVertices bent = arm.layers[l].rest;
      for (Eigen::Index v = 0; v < bent.rows(); ++v) bent(v, 1) += 3 * std::sin(bent(v, 0) / 9.0 + k);
      vote.meshes[l].push_back(bent);
      vote.residuals[l].push_back(cv::Mat(arm.layers[l].texture.size(), CV_32FC2, cv::Scalar(0.5 * k, -0.7)));
      vote.textures[l].push_back(arm.layers[l].texture);
    }
  }
  MeshVertices target(3, 2);
  target << 30, 40, 95, 70, 120, 130;
  GuideOptions options;
  options.size = cv::Size(200, 160);
  const TargetGuides one = testing::on_threads(1, [&] { return target_guides(poser, vote, target, options); });
  const TargetGuides two = testing::on_threads(2, [&] { return target_guides(poser, vote, target, options); });
  EXPECT_EQ(cv::norm(one.app, two.app, cv::NORM_INF), 0.0);
  EXPECT_EQ(cv::norm(one.render.rgba, two.render.rgba, cv::NORM_INF), 0.0);
  EXPECT_EQ(cv::countNonZero(one.render.labels != two.render.labels), 0);
  EXPECT_GT(cv::countNonZero(one.render.labels), 1500);
}

TEST(CompositeLayers, TopLayerWithAlphaAtLeastHalfLabelsThePixel) {
  cv::Mat back(4, 4, CV_8UC4, cv::Scalar(255, 0, 0, 255)), front(4, 4, CV_8UC4, cv::Scalar(0, 0, 255, 0));
  front(cv::Rect(0, 0, 2, 4)).setTo(cv::Scalar(0, 0, 255, 128));
  cv::Mat sub(4, 4, CV_8UC1, cv::Scalar(3));
  const RenderResult out = composite_layers({back, front}, {cv::Mat(), sub});
  EXPECT_EQ(out.labels.at<int>(0, 0), label_id(1, 3));
  EXPECT_EQ(out.labels.at<int>(0, 3), label_id(0, 0));
  EXPECT_NEAR(out.rgba.at<cv::Vec4f>(0, 0)[0], 127.0 / 255.0, 1e-3);  // half red under half blue
  EXPECT_NEAR(out.rgba.at<cv::Vec4f>(0, 0)[3], 1.0, 1e-6);
}

TEST(CompositeLayers, PartlyTransparentLayersGiveTheAnalyticStraightAlphaOver) {
  // Nothing opaque anywhere: the straight colour of the composite is (sum of premultiplied) / alpha.
  cv::Mat back(1, 3, CV_8UC4, cv::Scalar(200, 100, 40, 102)), front(1, 3, CV_8UC4, cv::Scalar(20, 60, 220, 0));
  front.at<cv::Vec4b>(0, 1) = cv::Vec4b(20, 60, 220, 51);
  front.at<cv::Vec4b>(0, 2) = cv::Vec4b(20, 60, 220, 153);
  const RenderResult out = composite_layers({back, front}, {});
  const double ab = 102 / 255.0;
  for (int c = 0; c < 3; ++c) {
    const double af = front.at<cv::Vec4b>(0, c)[3] / 255.0, a = af + ab * (1 - af);
    const cv::Vec4f o = out.rgba.at<cv::Vec4f>(0, c);
    EXPECT_NEAR(o[3], a, 1e-6) << c;
    for (int ch = 0; ch < 3; ++ch)
      EXPECT_NEAR(o[ch], (front.at<cv::Vec4b>(0, c)[ch] * af + back.at<cv::Vec4b>(0, c)[ch] * ab * (1 - af)) / (255.0 * a),
                  1e-5) << c << " " << ch;
  }
}

}  // namespace
}  // namespace toonsynth
