#include <gtest/gtest.h>

#include <cmath>
#include <random>

#include "procedural_motion.hpp"
#include "toonsynth/skeleton.hpp"

using namespace toonsynth;

namespace {
constexpr double kPi = 3.14159265358979323846;

Points random_pose(std::mt19937& rng, int J) {
  std::uniform_real_distribution<double> u(-200, 200);
  Points x(J, 2);
  for (int j = 0; j < J; ++j) x.row(j) << u(rng), u(rng);
  return x;
}

// root -> a -> b -> c, all on a vertical line (bones pointing straight down, relative angles 0).
Skeleton2D chain() { return {{"root", "a", "b", "c"}, {-1, 0, 1, 2}}; }
Points straight_down() {
  Points x(4, 2);
  x << 0, 0, 0, 10, 0, 20, 0, 30;
  return x;
}
}  // namespace

TEST(Skeleton, WrapAngleRange) {
  EXPECT_DOUBLE_EQ(wrap_angle(kPi), kPi);
  EXPECT_DOUBLE_EQ(wrap_angle(-kPi), kPi);
  EXPECT_NEAR(wrap_angle(3 * kPi / 2), -kPi / 2, 1e-15);
  EXPECT_NEAR(wrap_angle(-7 * kPi / 2), kPi / 2, 1e-14);
  EXPECT_NEAR(wrap_angle(0.25), 0.25, 0);
}

TEST(Skeleton, ForwardKinematicsInvertsPoseExactly) {
  std::mt19937 rng(7);
  const Skeleton2D s = test::canonical_skeleton();
  for (int trial = 0; trial < 20; ++trial) {
    const Points x = random_pose(rng, s.joint_count());
    const Pose2D p = pose_from_positions(s, x);
    for (int j = 1; j < s.joint_count(); ++j) {
      EXPECT_GT(p.angle[j], -kPi);
      EXPECT_LE(p.angle[j], kPi);
    }
    EXPECT_LT((forward_kinematics(s, p) - x).cwiseAbs().maxCoeff(), 1e-9);
  }
}

TEST(Skeleton, RootChildrenUseAbsoluteAnglesOthersRelative) {
  const Skeleton2D s = chain();
  Points x = straight_down();
  x.row(2) << 10, 10;  // bone a->b points +x: 90 degrees counter-clockwise of "down" in y-down terms
  const Pose2D p = pose_from_positions(s, x);
  EXPECT_NEAR(p.angle[1], kPi / 2, 1e-15);   // root child: absolute, pointing down (+y)
  EXPECT_NEAR(p.angle[2], -kPi / 2, 1e-15);  // relative to the parent bone
  EXPECT_NEAR(p.length[2], 10, 1e-12);
  EXPECT_EQ(p.length[0], 0);
}

TEST(Skeleton, ZeroLengthBoneRoundTrips) {
  const Skeleton2D s = chain();
  Points x = straight_down();
  x.row(2) = x.row(1);
  EXPECT_LT((forward_kinematics(s, pose_from_positions(s, x)) - x).cwiseAbs().maxCoeff(), 1e-12);
}

TEST(Skeleton, DifferenceAppliedToItsOwnOriginalGivesTheStylizedPose) {
  std::mt19937 rng(3);
  const Skeleton2D s = test::canonical_skeleton();
  const Points o = random_pose(rng, 18), st = random_pose(rng, 18);
  const PoseDifference d = pose_difference(s, st, o);
  EXPECT_LT((apply_pose_difference(s, o, d) - st).cwiseAbs().maxCoeff(), 1e-9);
  ApplyOptions ratio;
  ratio.length_mode = LengthMode::Ratio;
  EXPECT_LT((apply_pose_difference(s, o, d, ratio) - st).cwiseAbs().maxCoeff(), 1e-9);
}

TEST(Skeleton, RatioModeScalesWithTheRig) {
  // A difference learned on a rig applied to the same pose at twice the size: ratio mode gives the
  // stylized pose at twice the size, difference mode does not.
  std::mt19937 rng(5);
  const Skeleton2D s = test::canonical_skeleton();
  const Points o = random_pose(rng, 18), st = random_pose(rng, 18);
  const PoseDifference d = pose_difference(s, st, o);
  ApplyOptions ratio;
  ratio.length_mode = LengthMode::Ratio;
  ratio.root_scale = 2;
  EXPECT_LT((apply_pose_difference(s, 2 * o, d, ratio) - 2 * st).cwiseAbs().maxCoeff(), 1e-9);
  EXPECT_GT((apply_pose_difference(s, 2 * o, d) - 2 * st).cwiseAbs().maxCoeff(), 1);
}

TEST(Skeleton, LengthsNeverGoBelowEpsilon) {
  const Skeleton2D s = chain();
  PoseDifference d = pose_difference(s, straight_down(), straight_down());
  d.d_length[2] = -50;
  const Pose2D p = pose_from_positions(s, apply_pose_difference(s, straight_down(), d));
  EXPECT_NEAR(p.length[2], ApplyOptions{}.min_length, 1e-12);
}

TEST(Skeleton, AngleBlendCrossesPlusMinusPi) {
  // Original: the chain hangs straight down. Stylized frames A and B flip bone a->b to point
  // (almost) straight up, turning by +(pi - 0.1) and -(pi - 0.1). Their differences straddle the
  // wrap at +-pi; the circular mean is pi (straight up), a linear mean would give 0 (down).
  const Skeleton2D s = chain();
  const Points down = straight_down();
  auto flipped = [&](double turn) {
    Pose2D p = pose_from_positions(s, down);
    p.angle[2] = turn;
    return forward_kinematics(s, p);
  };
  const PoseDifference a = pose_difference(s, flipped(kPi - 0.1), down);
  const PoseDifference b = pose_difference(s, flipped(-(kPi - 0.1)), down);
  EXPECT_NEAR(a.d_angle[2], kPi - 0.1, 1e-12);
  EXPECT_NEAR(b.d_angle[2], -(kPi - 0.1), 1e-12);
  const PoseDifference m = blend_pose_differences({&a, &b}, {0.5, 0.5});
  EXPECT_NEAR(std::abs(m.d_angle[2]), kPi, 1e-12);
  const Points up = apply_pose_difference(s, down, m);
  // b is straight above a; the last bone keeps its relative angle 0, so it continues upwards.
  EXPECT_NEAR(up(2, 0), 0, 1e-9);
  EXPECT_NEAR(up(2, 1), 0, 1e-9);
  EXPECT_NEAR(up(3, 1), -10, 1e-9);
  // Unequal weights: the mean leans towards the heavier one, still across the wrap.
  const PoseDifference w = blend_pose_differences({&a, &b}, {3, 1});
  EXPECT_NEAR(w.d_angle[2], std::atan2(0.75 * std::sin(kPi - 0.1) - 0.25 * std::sin(kPi - 0.1), std::cos(kPi - 0.1)),
              1e-12);
  EXPECT_GT(w.d_angle[2], kPi / 2);
}

TEST(Skeleton, BlendIsLinearForRootAndLengths) {
  const Skeleton2D s = chain();
  PoseDifference a = pose_difference(s, straight_down(), straight_down()), b = a;
  a.d_root << 2, 4;
  b.d_root << 6, 0;
  a.d_length[1] = 1;
  b.d_length[1] = 5;
  const PoseDifference m = blend_pose_differences({&a, &b}, {1, 3});
  EXPECT_NEAR(m.d_root.x(), 5, 1e-12);
  EXPECT_NEAR(m.d_root.y(), 1, 1e-12);
  EXPECT_NEAR(m.d_length[1], 4, 1e-12);
}

TEST(Skeleton, BadInputIsAClearError) {
  Skeleton2D s = chain();
  s.parents[2] = 3;
  EXPECT_THROW(s.validate(), std::invalid_argument);
  s.parents = {0, 0, 1, 2};
  EXPECT_THROW(s.validate(), std::invalid_argument);
  const Skeleton2D c = chain();
  Skeleton2D other = c;
  other.parents[3] = 1;
  try {
    check_same_topology(c, "source", other, "target");
    FAIL();
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("topology"), std::string::npos) << e.what();
  }
  const PoseDifference d = pose_difference(c, straight_down(), straight_down());
  EXPECT_THROW(blend_pose_differences({&d}, {0.0}), std::invalid_argument);
  EXPECT_THROW(blend_pose_differences({&d}, {-1.0}), std::invalid_argument);
  EXPECT_THROW(pose_from_positions(test::canonical_skeleton(), straight_down()), std::invalid_argument);
}
