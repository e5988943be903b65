// Posing the puppet on a skeleton (posing.hpp).
#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <iostream>
#include <opencv2/imgproc.hpp>

#include "render_fixture.hpp"
#include "test_support.hpp"
#include "toonsynth/posing.hpp"
#include "toonsynth/registration.hpp"

namespace toonsynth {
namespace {

using namespace testing;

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
  Points target(3, 2);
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

TEST(PuppetPoser, OffsetsKeepAFramesOwnMeshOnItsOwnSkeleton) {
  // Two layers meet at the elbow, but in the painted frame the forearm's elbow point sits 4 px below
  // the upper arm's: the stylized elbow S_p is their mean. Posing on S_p pulls both onto it; with the
  // frame's own offsets the frame's meshes stay as they were.
  const Arm arm;
  const PuppetPoser poser = arm.poser();
  std::vector<Points> frame = {arm.layers[0].rest, arm.layers[1].rest};
  for (Eigen::Index v = 0; v < frame[1].rows(); ++v) frame[1](v, 1) += 4;
  Points sp = arm.template_joints;
  sp(1, 1) += 2;  // the elbow: mean of the two layers' elbow points
  sp(2, 1) += 4;
  std::vector<Points> local;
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

// The arm as a template puppet (8-bit layers, sub-labels int32) for the poser built from its prepared form.
Puppet arm_puppet() {
  Puppet p;
  p.height = 100;
  p.width = 160;
  p.joint_count = 3;
  const cv::Rect boxes[2] = {cv::Rect(12, 42, 76, 16), cv::Rect(72, 42, 76, 16)};
  for (int l = 0; l < 2; ++l) {
    Layer layer;
    layer.name = l ? "fore" : "upper";
    layer.rgba = cv::Mat(100, 160, CV_8UC4, cv::Scalar::all(0));
    layer.rgba(boxes[l]).setTo(cv::Scalar(255 * (1 - l), 0, 255 * l, 255));
    layer.labels = cv::Mat(100, 160, CV_32SC1, cv::Scalar(0));
    layer.labels(boxes[l]).setTo(cv::Scalar(3 + l));
    layer.attachments = {{l, {20.0 + 60 * l, 50}}, {l + 1, {80.0 + 60 * l, 50}}};
    p.layers.push_back(layer);
  }
  p.junctions = {{0, 1, {80, 50}, {80, 50}}};
  return p;
}

TEST(PuppetPoser, BuiltFromThePreparedPuppetHoldsItsMeshesImagesAndSkeleton) {
  const PreparedPuppet prepared = prepare_puppet(arm_puppet());
  const PuppetPoser poser(prepared, {-1, 0, 1});
  ASSERT_EQ(poser.num_layers(), 2);
  std::vector<Points> rest;
  for (int l = 0; l < 2; ++l) {
    const PuppetLayer& layer = poser.layer(l);
    EXPECT_EQ(layer.rest, prepared.meshes[l].rest);
    EXPECT_EQ(layer.triangles, prepared.meshes[l].triangles);
    EXPECT_EQ(layer.texture.data, prepared.puppet.layers[l].rgba.data);  // shared, not copied
    ASSERT_EQ(layer.sublabels.type(), CV_8UC1);
    EXPECT_EQ(cv::countNonZero((layer.sublabels != 3 + l) & (prepared.puppet.layers[l].labels != 0)), 0);
    EXPECT_EQ(cv::countNonZero(layer.sublabels), cv::countNonZero(prepared.puppet.layers[l].labels));
    rest.push_back(layer.rest);
  }
  // Its template skeleton is the attachment points' (shoulder, elbow, wrist): posed on it, the rest meshes.
  Points joints(3, 2);
  joints << 20, 50, 80, 50, 140, 50;
  const std::vector<Points> posed = poser.pose(rest, joints);
  for (int l = 0; l < 2; ++l) EXPECT_LE((posed[l] - rest[l]).cwiseAbs().maxCoeff(), 1e-6);
  // Moved along with a translated skeleton.
  const std::vector<Points> moved = poser.pose(rest, joints.rowwise() + Eigen::RowVector2d(30, -10));
  for (int l = 0; l < 2; ++l)
    EXPECT_LE(((moved[l].rowwise() - Eigen::RowVector2d(30, -10)) - rest[l]).cwiseAbs().maxCoeff(), 1e-6);
}

TEST(PuppetPoser, APreparedPuppetOutsideThePaletteIsAClearError) {
  Puppet p = arm_puppet();
  p.layers[1].labels.at<int>(50, 100) = 15;
  EXPECT_EQ(testing::error_message([&] { PuppetPoser(prepare_puppet(p), {-1, 0, 1}); }),
            "layer 'fore': at most 14 sub-labels are supported, got 15");
  p.layers[1].labels.at<int>(50, 100) = -2;
  EXPECT_EQ(testing::error_message([&] { PuppetPoser(prepare_puppet(p), {-1, 0, 1}); }),
            "layer 'fore': sub-label -2 is negative");
  EXPECT_NE(testing::error_message([&] { PuppetPoser(prepare_puppet(arm_puppet()), {-1, 0}); }).find("parents"),
            std::string::npos);
}

}  // namespace
}  // namespace toonsynth
