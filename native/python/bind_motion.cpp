#include "bind_skeleton.hpp"
#include "bind_stages.hpp"
#include "toonsynth/motion.hpp"

namespace toonsynth::bind {

namespace {

using OptArray = std::optional<py::array>;
using Names = std::optional<std::vector<std::string>>;

Eigen::VectorXd vector_arg(const OptArray& a, const std::string& name) {
  if (!a) return {};
  auto c = checked_f64(*a, name, {-1});
  return Eigen::Map<const Eigen::VectorXd>(c.data(), a->shape(0));
}

Eigen::VectorXi index_vector_arg(const py::array& a, const std::string& name) {
  if (a.ndim() != 1) fail(name, "expected a 1-D integer array, got shape " + shape_str(a));
  py::array column = a;
  const IntMatrix m = int_matrix_arg(column.reshape({a.shape(0), py::ssize_t(1)}), name, -1, 1);
  return Eigen::Map<const Eigen::VectorXi>(m.data(), m.rows());
}

std::vector<Leg> legs_arg(const py::array& legs) {
  const IntMatrix m = int_matrix_arg(legs, "legs", -1, 4);
  std::vector<Leg> out;
  for (Eigen::Index l = 0; l < m.rows(); ++l) out.push_back({m(l, 0), m(l, 1), m(l, 2), m(l, 3)});
  return out;
}

std::vector<ContactPhase> phases_arg(const py::array& contacts) {
  const IntMatrix m = int_matrix_arg(contacts, "contacts", -1, 3);
  std::vector<ContactPhase> out;
  for (Eigen::Index p = 0; p < m.rows(); ++p) out.push_back({m(p, 0), m(p, 1), m(p, 2)});
  return out;
}

py::array_t<int32_t> array_from_phases(const std::vector<ContactPhase>& phases) {
  IntMatrix m(static_cast<Eigen::Index>(phases.size()), 3);
  for (size_t p = 0; p < phases.size(); ++p) m.row(p) << phases[p].leg, phases[p].first, phases[p].last;
  return array_from_int_matrix(m);
}

FootContactOptions feet_arg(const py::array& legs, double max_speed, double max_height, int min_frames,
                            double ground_radius, double max_stretch) {
  FootContactOptions o;
  o.legs = legs_arg(legs);
  if (!(max_speed >= 0)) fail("max_speed", "must be >= 0");
  if (!(max_height >= 0)) fail("max_height", "must be >= 0");
  if (!(ground_radius >= 0)) fail("ground_radius", "must be >= 0");
  if (!(max_stretch >= 0)) fail("max_stretch", "must be >= 0");
  o.max_speed = max_speed;
  o.max_height = max_height;
  o.min_frames = min_frames;
  o.ground_radius = ground_radius;
  o.max_stretch = max_stretch;
  return o;
}

SearchOptions search_arg(int window_radius, bool cyclic_source, const OptArray& joint_weights,
                         const OptArray& window_weights) {
  SearchOptions o;
  o.window_radius = window_radius;
  o.cyclic_source = cyclic_source;
  o.joint_weights = vector_arg(joint_weights, "joint_weights");
  o.window_weights = vector_arg(window_weights, "window_weights");
  return o;
}

py::array_t<int32_t> array_from_indices(const Eigen::VectorXi& v) {
  py::array_t<int32_t> out(v.size());
  std::copy(v.data(), v.data() + v.size(), out.mutable_data());
  return out;
}

py::array_t<double> array_from_vector(const Eigen::VectorXd& v) {
  py::array_t<double> out(v.size());
  std::copy(v.data(), v.data() + v.size(), out.mutable_data());
  return out;
}

}  // namespace

void bind_motion(py::module_& m) {
  // The structs' own defaults are the keyword defaults below: each is written once, in motion.hpp.
  const SearchOptions search_defaults;
  const FootContactOptions feet_defaults;
  const StyleTransferOptions transfer_defaults;
  const ApplyOptions apply_defaults;
  py::class_<SearchOptions> search(m, "SearchOptions",
                                   "Motion window search defaults (N = window_radius) [paper 3.2]");
  search.def(py::init<>());
  def_fields(search, TOONSYNTH_FIELD(SearchOptions, window_radius), TOONSYNTH_FIELD(SearchOptions, cyclic_source));
  py::class_<FootContactOptions> feet(m, "FootContactOptions", "Planted-foot detection and pinning defaults");
  feet.def(py::init<>());
  using F = FootContactOptions;
  def_fields(feet, TOONSYNTH_FIELD(F, max_speed), TOONSYNTH_FIELD(F, max_height), TOONSYNTH_FIELD(F, min_frames),
             TOONSYNTH_FIELD(F, ground_radius), TOONSYNTH_FIELD(F, max_stretch), TOONSYNTH_FIELD(F, follow_frames),
             TOONSYNTH_FIELD(F, blend_frames));
  py::class_<StyleTransferOptions> transfer(m, "StyleTransferOptions", "Motion style transfer switches");
  transfer.def(py::init<>());
  def_fields(transfer, TOONSYNTH_FIELD(StyleTransferOptions, foot_contacts),
             TOONSYNTH_FIELD(StyleTransferOptions, split_body));
  m.def(
      "motion_search",
      [](const py::array& source, const std::vector<int>& source_parents, const py::array& target,
         const std::vector<int>& target_parents, const Names& source_names, const Names& target_names,
         int window_radius, bool cyclic_source, const OptArray& joint_weights, const OptArray& window_weights,
         const py::object& progress, CancelFlag* cancel) {
        const Skeleton2D ss = make_skeleton(source_parents, source_names, "source_parents");
        const Skeleton2D ts = make_skeleton(target_parents, target_names, "target_parents");
        const Frames s = frames_from_array(source, "source"), t = frames_from_array(target, "target");
        const SearchOptions o = search_arg(window_radius, cyclic_source, joint_weights, window_weights);
        const Progress p = make_progress(progress, cancel);
        SearchResult r;
        {
          py::gil_scoped_release nogil;
          r = search_windows(ss, s, ts, t, o, p);
        }
        return py::make_tuple(array_from_indices(r.best_source), array_from_vector(r.distance));
      },
      py::arg("source"), py::arg("source_parents"), py::arg("target"), py::arg("target_parents"), py::kw_only(),
      py::arg("source_names") = py::none(), py::arg("target_names") = py::none(), py::arg("window_radius") = search_defaults.window_radius,
      py::arg("cyclic_source") = search_defaults.cyclic_source, py::arg("joint_weights") = py::none(), py::arg("window_weights") = py::none(),
      py::arg("progress") = py::none(), py::arg("cancel") = nullptr,
      "Best source frame i*(k) for every target frame: (best_source (T,) int32, distance (T,) float64 px^2).\n"
      "Window distance of Kovar et al. 2002 with translation only over 2N+1 frames (N = window_radius),\n"
      "truncated at the sequence ends; a cyclic source wraps. Ties go to the smallest source frame.");
  m.def(
      "motion_vote",
      [](const py::array& best_source, int source_frames, int window_radius, bool cyclic_source, bool taper) {
        const Eigen::VectorXi best = index_vector_arg(best_source, "best_source");
        const Vote v = vote_windows(best, source_frames, window_radius, cyclic_source,
                                    taper ? VoteWeights::Taper : VoteWeights::Uniform);
        return py::make_tuple(array_from_int_matrix(v.source), array_from_matrix(v.weight));
      },
      py::arg("best_source"), py::arg("source_frames"), py::kw_only(), py::arg("window_radius") = search_defaults.window_radius,
      py::arg("cyclic_source") = search_defaults.cyclic_source, py::arg("taper") = transfer_defaults.vote_weights == VoteWeights::Taper,
      "(source (T, 2N+1) int32, weight (T, 2N+1) float64): frame k gathers i*(k') + (k - k') for k' in\n"
      "[k-N, k+N]; duplicates summed, weights normalised, sorted by weight; padding source -1, weight 0.\n"
      "taper=False: uniform weights [paper]; taper=True: (N+1-|k-k'|)/(N+1).");
  m.def(
      "detect_foot_contacts",
      [](const py::array& frames, const std::vector<int>& parents, const py::array& legs, double max_speed,
         double max_height, int min_frames, double ground_radius) {
        const Skeleton2D s = make_skeleton(parents, std::nullopt, "parents");
        return array_from_phases(detect_foot_contacts(
            s, frames_from_array(frames, "frames"), feet_arg(legs, max_speed, max_height, min_frames, ground_radius, 0)));
      },
      py::arg("frames"), py::arg("parents"), py::arg("legs"), py::kw_only(), py::arg("max_speed") = feet_defaults.max_speed,
      py::arg("max_height") = feet_defaults.max_height, py::arg("min_frames") = feet_defaults.min_frames,
      py::arg("ground_radius") = feet_defaults.ground_radius,
      "Planted-foot phases (P, 3) int32 rows (leg, first frame, last frame). legs: (L, 4) joint indices\n"
      "hip, knee, ankle, toe. Planted: ankle and toe slower than max_speed * leg length per frame and\n"
      "within max_height * leg length of the local ground (the lowest foot point of the sequence within\n"
      "ground_radius * leg length horizontally).");
  m.def(
      "keep_feet_planted",
      [](const py::array& stylized, const py::array& target, const std::vector<int>& parents,
         const py::array& contacts, const py::array& legs, double max_stretch) {
        const Skeleton2D s = make_skeleton(parents, std::nullopt, "parents");
        Frames x = frames_from_array(stylized, "stylized");
        const FootGoals goals = keep_feet_planted(s, x, frames_from_array(target, "target"), phases_arg(contacts),
                                                  feet_arg(legs, 0, 0, 0, 0, max_stretch));
        const Eigen::Index F = goals.ankle.rows(), L = goals.pinned.cols();
        py::array_t<double> ankle({F, L, Eigen::Index(2)});
        py::array_t<bool> pinned({F, L});
        auto a = ankle.mutable_unchecked<3>();
        auto p = pinned.mutable_unchecked<2>();
        for (Eigen::Index f = 0; f < F; ++f)
          for (Eigen::Index l = 0; l < L; ++l) {
            a(f, l, 0) = goals.ankle(f, 2 * l);
            a(f, l, 1) = goals.ankle(f, 2 * l + 1);
            p(f, l) = goals.pinned(f, l);
          }
        return py::make_tuple(array_from_frames(x), ankle, pinned);
      },
      py::arg("stylized"), py::arg("target"), py::arg("parents"), py::arg("contacts"), py::arg("legs"),
      py::kw_only(), py::arg("max_stretch") = feet_defaults.max_stretch,
      "(planted (F,J,2), ankle goals (F,L,2), pinned (F,L) bool): a copy of stylized with each foot pinned\n"
      "over each contact phase by two-bone IK (hip-knee-ankle, the leg lengthened by up to max_stretch to\n"
      "reach), the toe pointing at its mean position; around a phase the foot eases to its stylized path\n"
      "no faster than the target's own foot moves.");
  m.def(
      "foot_drift",
      [](const py::array& frames, const py::array& contacts, const py::array& legs) {
        return array_from_vector(foot_drift(frames_from_array(frames, "frames"), phases_arg(contacts), legs_arg(legs)));
      },
      py::arg("frames"), py::arg("contacts"), py::arg("legs"),
      "Per contact phase (P,): the largest distance (px) of the ankle or toe from where it was at the\n"
      "phase's first frame.");
  m.def(
      "transfer_motion_style",
      [](const py::array& source, const py::array& source_stylized, const std::vector<int>& source_parents,
         const py::array& target, const std::vector<int>& target_parents, const Names& source_names,
         const Names& target_names, int window_radius, bool cyclic_source, const OptArray& joint_weights,
         const OptArray& window_weights, bool taper, const std::string& length_mode, double root_scale,
         double min_length, bool foot_contacts, const py::array& legs, double max_speed, double max_height,
         int min_frames, double ground_radius, double max_stretch, bool split_body, const std::vector<int>& upper_joints,
         const std::vector<int>& lower_joints, const py::object& progress, CancelFlag* cancel) {
        const Skeleton2D ss = make_skeleton(source_parents, source_names, "source_parents");
        const Skeleton2D ts = make_skeleton(target_parents, target_names, "target_parents");
        const Frames s = frames_from_array(source, "source"), sp = frames_from_array(source_stylized, "source_stylized");
        const Frames t = frames_from_array(target, "target");
        StyleTransferOptions o;
        o.search = search_arg(window_radius, cyclic_source, joint_weights, window_weights);
        o.vote_weights = taper ? VoteWeights::Taper : VoteWeights::Uniform;
        o.apply = apply_options_arg(length_mode, root_scale, min_length);
        o.foot_contacts = foot_contacts;
        o.feet = feet_arg(legs, max_speed, max_height, min_frames, ground_radius, max_stretch);
        o.split_body = split_body;
        o.upper_joints = upper_joints;
        o.lower_joints = lower_joints;
        const Progress p = make_progress(progress, cancel);
        StyleTransferResult r;
        {
          py::gil_scoped_release nogil;
          r = transfer_motion_style(ss, s, sp, ts, t, o, p);
        }
        py::dict d;
        d["stylized"] = array_from_frames(r.stylized);
        d["best_source"] = array_from_indices(r.match.best_source);
        d["distance"] = array_from_vector(r.match.distance);
        d["vote_source"] = array_from_int_matrix(r.vote.source);
        d["vote_weight"] = array_from_matrix(r.vote.weight);
        if (split_body) {
          d["best_source_lower"] = array_from_indices(r.match_lower.best_source);
          d["distance_lower"] = array_from_vector(r.match_lower.distance);
          d["vote_source_lower"] = array_from_int_matrix(r.vote_lower.source);
          d["vote_weight_lower"] = array_from_matrix(r.vote_lower.weight);
        }
        d["contacts"] = array_from_phases(r.contacts);
        return d;
      },
      py::arg("source"), py::arg("source_stylized"), py::arg("source_parents"), py::arg("target"),
      py::arg("target_parents"), py::kw_only(), py::arg("source_names") = py::none(),
      py::arg("target_names") = py::none(), py::arg("window_radius") = search_defaults.window_radius, py::arg("cyclic_source") = search_defaults.cyclic_source,
      py::arg("joint_weights") = py::none(), py::arg("window_weights") = py::none(), py::arg("taper") = transfer_defaults.vote_weights == VoteWeights::Taper,
      py::arg("length_mode") = "difference", py::arg("root_scale") = apply_defaults.root_scale, py::arg("min_length") = apply_defaults.min_length,
      py::arg("foot_contacts") = transfer_defaults.foot_contacts, py::arg("legs") = py::array_t<int32_t>(std::vector<py::ssize_t>{0, 4}),
      py::arg("max_speed") = feet_defaults.max_speed, py::arg("max_height") = feet_defaults.max_height, py::arg("min_frames") = feet_defaults.min_frames,
      py::arg("ground_radius") = feet_defaults.ground_radius, py::arg("max_stretch") = feet_defaults.max_stretch,
      py::arg("split_body") = transfer_defaults.split_body, py::arg("upper_joints") = std::vector<int>{},
      py::arg("lower_joints") = std::vector<int>{}, py::arg("progress") = py::none(), py::arg("cancel") = nullptr,
      "Search, vote, blend P_p = S_p - S_o and apply it to the target (paper 3.2, Fig. 7), then keep planted\n"
      "feet planted. Returns a dict: stylized (T,J,2), best_source (T,), distance (T,), vote_source (T,2N+1),\n"
      "vote_weight (T,2N+1), contacts (P,3) and, with split_body, the same *_lower for the lower body.");
}

}  // namespace toonsynth::bind
