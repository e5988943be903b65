#include "bind_skeleton.hpp"

#include "bind_stages.hpp"
#include "toonsynth/motion.hpp"

namespace toonsynth::bind {

void bind_skeleton(py::module_& m) {
  m.def(
      "pose_representation",
      [](const py::array& frames, const std::vector<int>& parents) {
        const Skeleton2D s = make_skeleton(parents, std::nullopt, "parents");
        const Frames x = frames_from_array(frames, "frames");
        check_frames(s, x, "frames");
        const int F = static_cast<int>(x.rows()), J = s.joint_count();
        Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor> root(F, 2), len(F, J), ang(F, J);
        for (int f = 0; f < F; ++f) {
          const Pose2D p = pose_from_positions(s, frame_positions(x, f));
          root.row(f) = p.root.transpose();
          len.row(f) = p.length.transpose();
          ang.row(f) = p.angle.transpose();
        }
        return py::make_tuple(array_from_matrix(root), array_from_matrix(len), array_from_matrix(ang));
      },
      py::arg("frames"), py::arg("parents"),
      "(root (F,2), length (F,J), angle (F,J)) of F x J x 2 joint positions: bone lengths and angles\n"
      "relative to the parent bone in (-pi, pi] (absolute for children of the root; image axes, y down).");
  m.def(
      "forward_kinematics",
      [](const py::array& root, const py::array& length, const py::array& angle, const std::vector<int>& parents) {
        const Skeleton2D s = make_skeleton(parents, std::nullopt, "parents");
        const int J = s.joint_count();
        const auto r = matrix_arg(root, "root", -1, 2);
        const auto l = matrix_arg(length, "length", r.rows(), J), a = matrix_arg(angle, "angle", r.rows(), J);
        Frames out(r.rows(), 2 * J);
        for (Eigen::Index f = 0; f < r.rows(); ++f) {
          Pose2D p;
          p.root = r.row(f).transpose();
          p.length = l.row(f).transpose();
          p.angle = a.row(f).transpose();
          set_frame_positions(out, static_cast<int>(f), forward_kinematics(s, p));
        }
        return array_from_frames(out);
      },
      py::arg("root"), py::arg("length"), py::arg("angle"), py::arg("parents"),
      "F x J x 2 joint positions from pose_representation()'s arrays (exact inverse).");
  m.def(
      "pose_differences",
      [](const py::array& stylized, const py::array& original, const std::vector<int>& parents) {
        const Skeleton2D s = make_skeleton(parents, std::nullopt, "parents");
        const Frames st = frames_from_array(stylized, "stylized"), o = frames_from_array(original, "original");
        return dict_from_differences(source_pose_differences(s, o, st), s.joint_count());
      },
      py::arg("stylized"), py::arg("original"), py::arg("parents"),
      "P_p = S_p - S_o per frame as a dict: d_root (F,2), d_length (F,J), length_ratio (F,J),\n"
      "d_angle (F,J) (wrapped to (-pi, pi]).");
  m.def(
      "blend_voted_differences",
      [](const py::dict& diffs, const py::array& vote_source, const py::array& vote_weight) {
        const std::vector<PoseDifference> d = differences_from_dict(diffs, "diffs", -1);
        Vote v;
        v.source = int_matrix_arg(vote_source, "vote_source", -1, -1);
        v.weight = matrix_arg(vote_weight, "vote_weight", v.source.rows(), v.source.cols());
        const int J = d.empty() ? 0 : static_cast<int>(d[0].d_angle.size());
        return dict_from_differences(blend_voted_differences(v, d), J);
      },
      py::arg("diffs"), py::arg("vote_source"), py::arg("vote_weight"),
      "Blend per-source-frame differences (dict as from pose_differences) by a vote: row t of\n"
      "vote_source (T,W) int, -1 padded, and vote_weight (T,W). Lengths linearly, angles circularly.");
  m.def(
      "apply_pose_differences",
      [](const py::array& target, const std::vector<int>& parents, const py::dict& diffs, const std::string& length_mode,
         double root_scale, double min_length) {
        const Skeleton2D s = make_skeleton(parents, std::nullopt, "parents");
        const Frames t = frames_from_array(target, "target");
        check_frames(s, t, "target");
        const ApplyOptions o = apply_options_arg(length_mode, root_scale, min_length);
        return array_from_frames(apply_pose_differences(s, t, differences_from_dict(diffs, "diffs", s.joint_count()), o));
      },
      py::arg("target"), py::arg("parents"), py::arg("diffs"), py::arg("length_mode") = "difference",
      py::arg("root_scale") = ApplyOptions{}.root_scale, py::arg("min_length") = ApplyOptions{}.min_length,
      "Stylized F x J x 2 target: angle = wrap(angle^T + d_angle), length = max(min_length,\n"
      "length^T + d_length) or, with length_mode='ratio', length^T * length_ratio; root + root_scale * d_root.");
}

}  // namespace toonsynth::bind
