// One target frame: blend, pose, render and both guides (target_frame.hpp).
#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <iostream>
#include <opencv2/imgproc.hpp>

#include "render_fixture.hpp"
#include "test_support.hpp"
#include "toonsynth/target_frame.hpp"

namespace toonsynth {
namespace {

using namespace testing;

// The warped disk (render_fixture.hpp) as a one-layer puppet on a two-joint skeleton along its axis.
struct DiskPuppet {
  WarpedDisk disk;
  Points template_joints = (Points(2, 2) << 40, 64, 90, 64).finished();
  PuppetLayer layer{disk.mesh.v, disk.mesh.t, {{0, {40, 64}}, {1, {90, 64}}}, disk.texture, cv::Mat()};
  PuppetPoser poser{{layer}, {}, template_joints, {-1, 0}};
};

TEST(TargetGuides, ReproducesTheExemplarFrameAtItsOwnPose) {
  // The exemplar: the template warped by a non-rigid P_d plus a residual P_r, its stylized skeleton
  // S_p = the deformed attachment points. Voting that single frame and posing it on S_p itself must
  // give back the exemplar frame.
  const DiskPuppet puppet;
  const auto& [disk, template_joints, layer, poser] = puppet;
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

TEST(TargetGuides, SampledExemplarReproducesThePaintedLayerExactly) {
  // The painted frame is the ground-truth warp of the textured disk; its composed map is built from the
  // same P_d and P_r. Rendered at its own pose, sampling the painted layer gives back its pixels (one
  // interpolation at pixel centres), where a rectified P_t image resampled again does not.
  const DiskPuppet puppet;
  const auto& [disk, template_joints, layer, poser] = puppet;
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
  Points target(3, 2);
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
    Points joints = arm.template_joints;
    joints(2, 1) += 10 * k;
    vote.source_joints.push_back(joints);
    for (int l = 0; l < 2; ++l) {
      Points bent = arm.layers[l].rest;
      for (Eigen::Index v = 0; v < bent.rows(); ++v) bent(v, 1) += 3 * std::sin(bent(v, 0) / 9.0 + k);
      vote.meshes[l].push_back(bent);
      vote.residuals[l].push_back(cv::Mat(arm.layers[l].texture.size(), CV_32FC2, cv::Scalar(0.5 * k, -0.7)));
      vote.textures[l].push_back(arm.layers[l].texture);
    }
  }
  Points target(3, 2);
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

TEST(PaintedFrame, IsTheExemplarLayerOfEachPuppetLayer) {
  const DiskPuppet puppet;
  const auto& [disk, template_joints, layer, poser] = puppet;
  cv::Mat painted(disk.size, CV_8UC4, cv::Scalar::all(0));
  painted(cv::Rect(60, 50, 90, 70)).setTo(cv::Scalar(10, 200, 30, 255));
  const cv::Rect crop(0, 0, 128, 128);
  const PaintedFrame frame = painted_frame(poser, {painted}, {}, {disk.posed()}, {crop}, {disk.residual});
  ASSERT_EQ(frame.layers.size(), 1u);
  const ExemplarLayer want = exemplar_layer(layer, painted, cv::Mat(), disk.posed(), crop, disk.residual);
  EXPECT_EQ(cv::norm(frame.layers[0].map, want.map, cv::NORM_INF), 0.0);
  EXPECT_EQ(frame.layers[0].origin, cv::Point(59, 49));  // the painted box + 1 px for the bilinear taps
  EXPECT_EQ(cv::norm(frame.layers[0].image, want.image, cv::NORM_INF), 0.0);
  EXPECT_EQ(testing::error_message([&] { painted_frame(poser, {painted, painted}, {}, {disk.posed()}, {crop}); }),
            "PaintedFrame: needs frame_layers, deformed and crops for each of the puppet's 1 layers");
  EXPECT_EQ(testing::error_message([&] { painted_frame(poser, {painted}, {cv::Mat(5, 5, CV_8UC1)}, {disk.posed()}, {crop}); }),
            "frame_labels[0]: must be an (H, W) map of the layer image's size");
  EXPECT_EQ(testing::error_message([&] { painted_frame(poser, {painted}, {}, {disk.posed()}, {crop}, {disk.residual(cv::Rect(0, 0, 9, 9))}); }),
            "residuals[0]: must have the crop's size");
}

}  // namespace
}  // namespace toonsynth
