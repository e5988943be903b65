// 2D skeleton and its pose representation (paper 3.1, Fig. 7).
//
// A pose is stored as joint positions (J x 2, output pixels, x right, y down) or, equivalently, as
//   root position r, per-joint bone length l_j = |x_j - x_parent(j)| and per-joint angle a_j.
// Angles are atan2(dy, dx) in image coordinates (y down, so a positive angle turns clockwise on
// screen). a_j is the bone's angle relative to its parent bone, wrapped to (-pi, pi]. A joint whose
// parent is the root has no parent bone: its a_j is the absolute bone angle. The root's own length
// and angle are 0 and never used. forward_kinematics() inverts pose_from_positions() exactly (up to
// rounding), zero-length bones included.
#pragma once

#include <Eigen/Core>
#include <string>
#include <vector>

#include "toonsynth/points.hpp"

namespace toonsynth {

// One pose: J x 2 joint positions (Points, points.hpp).
// An animation: F x 2J, row f = (x_0, y_0, x_1, y_1, ...) of frame f (numpy F x J x 2, C order).
using Frames = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

// Joint names and parents (-1 = root). Exactly one root, joint 0, and every parent precedes its
// child (parents[j] < j), so a single forward pass visits parents first.
struct Skeleton2D {
  std::vector<std::string> names;
  std::vector<int> parents;

  int joint_count() const { return static_cast<int>(parents.size()); }
  // Throws std::invalid_argument("<what>: ...") when the tables are inconsistent.
  void validate(const std::string& what = "skeleton") const;
};

// Throws std::invalid_argument unless `b` has the same joints (names and parents) as `a`.
void check_same_topology(const Skeleton2D& a, const std::string& a_name, const Skeleton2D& b,
                         const std::string& b_name);
// Throws std::invalid_argument unless `frames` is F x 2J (F >= 1) for this skeleton and finite.
void check_frames(const Skeleton2D& skeleton, const Frames& frames, const std::string& what);

// Wraps an angle to (-pi, pi].
double wrap_angle(double a);

// Root position, bone lengths and relative angles of one pose (see the file comment).
struct Pose2D {
  Eigen::Vector2d root = Eigen::Vector2d::Zero();
  Eigen::VectorXd length;  // J, length(0) = 0
  Eigen::VectorXd angle;   // J, angle(0) = 0, in (-pi, pi]
};

Pose2D pose_from_positions(const Skeleton2D& skeleton, const Points& positions);
Points forward_kinematics(const Skeleton2D& skeleton, const Pose2D& pose);

// P_p = S_p - S_o for one frame: root offset, length offset, wrapped angle offset, and the length
// ratio l^s / l^o (1 where l^o is below min_length) used by the ratio mode for rigs of another scale.
struct PoseDifference {
  Eigen::Vector2d d_root = Eigen::Vector2d::Zero();
  Eigen::VectorXd d_length;      // J
  Eigen::VectorXd length_ratio;  // J
  Eigen::VectorXd d_angle;       // J, in (-pi, pi]
};

PoseDifference pose_difference(const Skeleton2D& skeleton, const Points& stylized,
                               const Points& original, double min_length = 1e-9);

// Weighted blend of K differences (weights >= 0, sum > 0, normalised here): d_root, d_length,
// length_ratio linearly, d_angle as the circular mean atan2(sum w sin, sum w cos). When the sines
// and cosines cancel exactly (two opposite angles, equal weights) the mean angle is 0.
PoseDifference blend_pose_differences(const std::vector<const PoseDifference*>& diffs,
                                      const std::vector<double>& weights);

// Per-joint mix of two blended differences: joint j takes share[j] of `a` and 1 - share[j] of `b`
// (angles circularly); the root offset takes share[0]. Used to join upper- and lower-body matches.
PoseDifference mix_pose_differences(const PoseDifference& a, const PoseDifference& b,
                                    const Eigen::VectorXd& share);

enum class LengthMode {
  Difference,  // l = max(min_length, l^T + d_length)  [paper]
  Ratio,       // l = max(min_length, l^T * length_ratio): for a target rig of another scale
};

struct ApplyOptions {
  LengthMode length_mode = LengthMode::Difference;
  double root_scale = 1.0;   // r = r^T + root_scale * d_root (rig scale ratio in Ratio mode)
  double min_length = 1e-6;  // epsilon that keeps bones from inverting
};

// The stylized target pose: a = wrap(a^T + d_angle), l as per the length mode, r = r^T + d_root,
// then forward kinematics.
Points apply_pose_difference(const Skeleton2D& skeleton, const Points& target,
                                     const PoseDifference& diff, const ApplyOptions& options = {});

// Frame f of an F x 2J animation as J x 2 positions, and back.
Points frame_positions(const Frames& frames, int f);
void set_frame_positions(Frames& frames, int f, const Points& positions);

}  // namespace toonsynth
