#include "toonsynth/skeleton.hpp"

#include <cmath>
#include <stdexcept>

namespace toonsynth {
namespace {

constexpr double kPi = 3.14159265358979323846;

[[noreturn]] void invalid(const std::string& what, const std::string& msg) {
  throw std::invalid_argument(what + ": " + msg);
}

std::string joint_label(const Skeleton2D& s, int j) {
  std::string label = "joint " + std::to_string(j);
  if (j < static_cast<int>(s.names.size()) && !s.names[j].empty()) label += " (" + s.names[j] + ")";
  return label;
}

void check_joint_count(const Skeleton2D& skeleton, Eigen::Index rows, const char* what) {
  if (rows != skeleton.joint_count())
    invalid(what, std::to_string(rows) + " joints, skeleton has " + std::to_string(skeleton.joint_count()));
}

}  // namespace

void Skeleton2D::validate(const std::string& what) const {
  const int J = joint_count();
  if (J == 0) invalid(what, "no joints");
  if (!names.empty() && static_cast<int>(names.size()) != J)
    invalid(what, std::to_string(names.size()) + " names for " + std::to_string(J) + " parents");
  if (parents[0] != -1) invalid(what, "joint 0 must be the root (parent -1), got parent " + std::to_string(parents[0]));
  for (int j = 1; j < J; ++j)
    if (parents[j] < 0 || parents[j] >= j)
      invalid(what, joint_label(*this, j) + " has parent " + std::to_string(parents[j]) +
                        "; need one root (joint 0) and parents listed before their children");
}

void check_same_topology(const Skeleton2D& a, const std::string& a_name, const Skeleton2D& b,
                         const std::string& b_name) {
  a.validate(a_name);
  b.validate(b_name);
  if (a.joint_count() != b.joint_count())
    invalid(b_name, std::to_string(b.joint_count()) + " joints, " + a_name + " has " + std::to_string(a.joint_count()));
  for (int j = 0; j < a.joint_count(); ++j) {
    if (a.parents[j] != b.parents[j])
      invalid(b_name, "different topology: " + joint_label(b, j) + " has parent " + std::to_string(b.parents[j]) +
                          ", in " + a_name + " " + std::to_string(a.parents[j]));
    if (!a.names.empty() && !b.names.empty() && a.names[j] != b.names[j])
      invalid(b_name, "joint " + std::to_string(j) + " is '" + b.names[j] + "', in " + a_name + " '" + a.names[j] + "'");
  }
}

void check_frames(const Skeleton2D& skeleton, const Frames& frames, const std::string& what) {
  if (frames.rows() < 1) invalid(what, "no frames");
  if (frames.cols() != 2 * skeleton.joint_count())
    invalid(what, std::to_string(frames.cols() / 2) + " joints per frame, skeleton has " +
                      std::to_string(skeleton.joint_count()));
  for (Eigen::Index f = 0; f < frames.rows(); ++f)
    for (Eigen::Index c = 0; c < frames.cols(); ++c)
      if (!std::isfinite(frames(f, c)))
        invalid(what, "frame " + std::to_string(f) + " " + joint_label(skeleton, static_cast<int>(c / 2)) +
                          " is not finite");
}

double wrap_angle(double a) {
  a = std::remainder(a, 2 * kPi);  // [-pi, pi]
  return a <= -kPi ? a + 2 * kPi : a;
}

Pose2D pose_from_positions(const Skeleton2D& skeleton, const Points& positions) {
  check_joint_count(skeleton, positions.rows(), "positions");
  const int J = skeleton.joint_count();
  Pose2D pose;
  pose.root = positions.row(0).transpose();
  pose.length = Eigen::VectorXd::Zero(J);
  pose.angle = Eigen::VectorXd::Zero(J);
  std::vector<double> absolute(J, 0.0);  // absolute bone angle ending at joint j
  for (int j = 1; j < J; ++j) {
    const int p = skeleton.parents[j];
    const Eigen::Vector2d bone = (positions.row(j) - positions.row(p)).transpose();
    pose.length[j] = bone.norm();
    absolute[j] = std::atan2(bone.y(), bone.x());
    // Children of the root have no parent bone: their angle is absolute.
    pose.angle[j] = p == 0 ? absolute[j] : wrap_angle(absolute[j] - absolute[p]);
  }
  return pose;
}

Points forward_kinematics(const Skeleton2D& skeleton, const Pose2D& pose) {
  const int J = skeleton.joint_count();
  check_joint_count(skeleton, pose.length.size(), "pose lengths");
  check_joint_count(skeleton, pose.angle.size(), "pose angles");
  Points x(J, 2);
  x.row(0) = pose.root.transpose();
  std::vector<double> absolute(J, 0.0);
  for (int j = 1; j < J; ++j) {
    const int p = skeleton.parents[j];
    absolute[j] = p == 0 ? pose.angle[j] : pose.angle[j] + absolute[p];
    x(j, 0) = x(p, 0) + pose.length[j] * std::cos(absolute[j]);
    x(j, 1) = x(p, 1) + pose.length[j] * std::sin(absolute[j]);
  }
  return x;
}

PoseDifference pose_difference(const Skeleton2D& skeleton, const Points& stylized,
                               const Points& original, double min_length) {
  const Pose2D s = pose_from_positions(skeleton, stylized);
  const Pose2D o = pose_from_positions(skeleton, original);
  const int J = skeleton.joint_count();
  PoseDifference d;
  d.d_root = s.root - o.root;
  d.d_length = s.length - o.length;
  d.length_ratio = Eigen::VectorXd::Ones(J);
  d.d_angle = Eigen::VectorXd::Zero(J);
  for (int j = 1; j < J; ++j) {
    if (o.length[j] >= min_length) d.length_ratio[j] = s.length[j] / o.length[j];
    d.d_angle[j] = wrap_angle(s.angle[j] - o.angle[j]);
  }
  return d;
}

PoseDifference blend_pose_differences(const std::vector<const PoseDifference*>& diffs,
                                      const std::vector<double>& weights) {
  if (diffs.empty() || diffs.size() != weights.size())
    throw std::invalid_argument("weights: need one weight per pose difference (and at least one)");
  double total = 0;
  for (double w : weights) {
    if (!(w >= 0) || !std::isfinite(w)) throw std::invalid_argument("weights: must be finite and >= 0");
    total += w;
  }
  if (!(total > 0)) throw std::invalid_argument("weights: sum must be > 0");
  const Eigen::Index J = diffs[0]->d_angle.size();
  PoseDifference out;
  out.d_length = Eigen::VectorXd::Zero(J);
  out.length_ratio = Eigen::VectorXd::Zero(J);
  Eigen::VectorXd sum_sin = Eigen::VectorXd::Zero(J), sum_cos = Eigen::VectorXd::Zero(J);
  for (size_t k = 0; k < diffs.size(); ++k) {
    const PoseDifference& d = *diffs[k];
    if (d.d_angle.size() != J || d.d_length.size() != J || d.length_ratio.size() != J)
      throw std::invalid_argument("diffs: pose differences have different joint counts");
    const double w = weights[k] / total;
    out.d_root += w * d.d_root;
    out.d_length += w * d.d_length;
    out.length_ratio += w * d.length_ratio;
    sum_sin += w * d.d_angle.array().sin().matrix();
    sum_cos += w * d.d_angle.array().cos().matrix();
  }
  out.d_angle = Eigen::VectorXd(J);
  for (Eigen::Index j = 0; j < J; ++j) out.d_angle[j] = std::atan2(sum_sin[j], sum_cos[j]);
  out.d_angle[0] = 0;
  return out;
}

PoseDifference mix_pose_differences(const PoseDifference& a, const PoseDifference& b,
                                    const Eigen::VectorXd& share) {
  const Eigen::Index J = a.d_angle.size();
  if (b.d_angle.size() != J || share.size() != J)
    throw std::invalid_argument("share: need one share per joint of both pose differences");
  PoseDifference out;
  out.d_root = share[0] * a.d_root + (1 - share[0]) * b.d_root;
  out.d_length = (share.array() * a.d_length.array() + (1 - share.array()) * b.d_length.array()).matrix();
  out.length_ratio =
      (share.array() * a.length_ratio.array() + (1 - share.array()) * b.length_ratio.array()).matrix();
  out.d_angle = Eigen::VectorXd(J);
  for (Eigen::Index j = 0; j < J; ++j) {
    const double s = share[j];
    out.d_angle[j] = s == 1 ? a.d_angle[j]
                     : s == 0 ? b.d_angle[j]
                              : std::atan2(s * std::sin(a.d_angle[j]) + (1 - s) * std::sin(b.d_angle[j]),
                                           s * std::cos(a.d_angle[j]) + (1 - s) * std::cos(b.d_angle[j]));
  }
  return out;
}

Points apply_pose_difference(const Skeleton2D& skeleton, const Points& target,
                                     const PoseDifference& diff, const ApplyOptions& options) {
  const int J = skeleton.joint_count();
  if (diff.d_angle.size() != J || diff.d_length.size() != J || diff.length_ratio.size() != J)
    throw std::invalid_argument("diff: " + std::to_string(diff.d_angle.size()) + " joints, skeleton has " +
                                std::to_string(J));
  Pose2D pose = pose_from_positions(skeleton, target);
  pose.root += options.root_scale * diff.d_root;
  for (int j = 1; j < J; ++j) {
    pose.angle[j] = wrap_angle(pose.angle[j] + diff.d_angle[j]);
    const double l = options.length_mode == LengthMode::Ratio ? pose.length[j] * diff.length_ratio[j]
                                                              : pose.length[j] + diff.d_length[j];
    pose.length[j] = std::max(options.min_length, l);
  }
  return forward_kinematics(skeleton, pose);
}

Points frame_positions(const Frames& frames, int f) {
  Points x(frames.cols() / 2, 2);
  for (Eigen::Index j = 0; j < x.rows(); ++j) x.row(j) << frames(f, 2 * j), frames(f, 2 * j + 1);
  return x;
}

void set_frame_positions(Frames& frames, int f, const Points& positions) {
  for (Eigen::Index j = 0; j < positions.rows(); ++j) {
    frames(f, 2 * j) = positions(j, 0);
    frames(f, 2 * j + 1) = positions(j, 1);
  }
}

}  // namespace toonsynth
