#include <pybind11/eigen.h>
#include <pybind11/stl.h>

#include "bind_puppet.hpp"
#include "bind_stages.hpp"
#include "toonsynth/registration.hpp"

namespace toonsynth::bind {

namespace {

std::vector<Points> deformed_from_list(const PreparedPuppet& pp, const py::list& list, const std::string& name) {
  if (list.size() != pp.meshes.size())
    fail(name, "expected " + std::to_string(pp.meshes.size()) + " vertex arrays (one per layer), got " +
                   std::to_string(list.size()));
  std::vector<Points> out;
  for (size_t l = 0; l < list.size(); ++l)
    out.push_back(points_from_array(list[l].cast<py::array>(), name + "[" + std::to_string(l) + "]",
                                    pp.meshes[l].rest.rows()));
  return out;
}

}  // namespace

void bind_registration(py::module_& m) {
  py::class_<RegistrationParams> registration(m, "RegistrationParams", "Parameters of the layered ARAP registration");
  registration.def(py::init<>());
  using P = RegistrationParams;
  def_fields(registration, TOONSYNTH_FIELD(P, levels), TOONSYNTH_FIELD(P, search_radius),
             TOONSYNTH_FIELD(P, fine_search_radius), TOONSYNTH_FIELD(P, regularize_passes),
             TOONSYNTH_FIELD(P, max_iterations), TOONSYNTH_FIELD(P, untangle_passes), TOONSYNTH_FIELD(P, stop_push),
             TOONSYNTH_FIELD(P, stop_count), TOONSYNTH_FIELD(P, stop_quantile), TOONSYNTH_FIELD(P, stall_count),
             TOONSYNTH_FIELD(P, displacement_penalty), TOONSYNTH_FIELD(P, color_weight),
             TOONSYNTH_FIELD(P, label_weight), TOONSYNTH_FIELD(P, edge_threshold), TOONSYNTH_FIELD(P, affine_start),
             TOONSYNTH_FIELD(P, affine_reference), TOONSYNTH_FIELD(P, affine_max_stretch),
             TOONSYNTH_FIELD(P, aperture_damping), TOONSYNTH_FIELD(P, junction_tolerance), TOONSYNTH_FIELD(P, outline_stretch), TOONSYNTH_FIELD(P, texture_stretch));

  py::class_<PreparedPuppet>(m, "PreparedPuppet",
                             "A validated template puppet with its lattice meshes, ready to register frames.")
      .def(py::init([](int height, int width, const py::list& layers, const py::list& junctions, int joint_count,
                       int cell_size, int levels) {
             Puppet p = puppet_from_python(height, width, layers, junctions, joint_count);
             py::gil_scoped_release nogil;
             return prepare_puppet(p, cell_size, levels);
           }),
           py::arg("height"), py::arg("width"), py::arg("layers"), py::arg("junctions") = py::list(),
           py::arg("joint_count") = 18, py::arg("cell_size") = 0, py::arg("levels") = RegistrationParams{}.levels,
           "layers: list of dicts {name, rgba (H,W,4) uint8, labels (H,W) int32 or None, depth,\n"
           "attachments [(joint, x, y)]}; junctions: [(layer_a, layer_b, (xa, ya), (xb, yb))].")
      .def_property_readonly("meshes", [](const PreparedPuppet& pp) { return pp.meshes; },
                             "List of LatticeMesh, one per layer (copies)")
      .def_property_readonly("layer_names",
                             [](const PreparedPuppet& pp) {
                               std::vector<std::string> names;
                               for (const Layer& l : pp.puppet.layers) names.push_back(l.name);
                               return names;
                             })
      .def_property_readonly("joint_count", [](const PreparedPuppet& pp) { return pp.puppet.joint_count; })
      .def_property_readonly("template_joints", [](const PreparedPuppet& pp) { return template_joints(pp.puppet); },
                             "(J, 2) float64: each joint at the mean of the attachment points on it, NaN where none")
      .def_property_readonly("attachment_weights", [](const PreparedPuppet& pp) { return pp.attachment_weight; },
                             "Per layer, per attachment (puppet order): its weight in S_p (1 on the layer, less far off it)")
      .def(
          "initial_deformation",
          [](const PreparedPuppet& pp, const py::array& source_joints) {
            return initial_deformation(pp, points_from_array(source_joints, "source_joints", pp.puppet.joint_count, /*allow_nan=*/true));
          },
          py::arg("source_joints"), "Per-layer similarity start from the attachments onto S_o(i)")
      .def(
          "stylized_joints",
          [](const PreparedPuppet& pp, const py::list& deformed) {
            return stylized_joints(pp, deformed_from_list(pp, deformed, "deformed"));
          },
          py::arg("deformed"), "S_p: (J, 2) mean deformed attachment point per joint, NaN where none")
      .def(
          "register_frame",
          [](const PreparedPuppet& pp, const py::list& frame_layers, const py::array& source_joints,
             const py::list& pins, const py::object& frame_labels, const py::object& init,
             const RegistrationParams& params, const py::object& progress, CancelFlag* cancel) {
            std::vector<cv::Mat> layers, labels;
            std::vector<py::array> keep;  // the arrays the layer views read (no copies)
            if (frame_layers.size() != pp.puppet.layers.size())
              fail("frame_layers", "the puppet has " + std::to_string(pp.puppet.layers.size()) +
                                       " layers, got " + std::to_string(frame_layers.size()) + " images");
            for (size_t l = 0; l < frame_layers.size(); ++l) {
              const std::string name = "frame_layers[" + std::to_string(l) + "]";
              py::array a = frame_layers[l].cast<py::array>();
              if (!py::isinstance<py::array_t<uint8_t>>(a) || a.ndim() != 3 || a.shape(2) != 4)
                fail(name, "must be an H x W x 4 uint8 array, got shape " + shape_str(a));
              layers.push_back(mat_view_from_array(a, name, 4, 4, keep));
            }
            if (!frame_labels.is_none()) {
              py::list ll = frame_labels.cast<py::list>();
              if (ll.size() != layers.size()) fail("frame_labels", "expected one entry (or None) per layer");
              for (size_t l = 0; l < ll.size(); ++l) {
                if (ll[l].is_none()) {
                  labels.emplace_back();
                  continue;
                }
                py::array a = ll[l].cast<py::array>();
                if (!py::isinstance<py::array_t<int32_t>>(a) || a.ndim() != 2)
                  fail("frame_labels[" + std::to_string(l) + "]", "must be an H x W int32 array");
                labels.push_back(mat_view_from_array(a, "frame_labels", 1, 1, keep));
              }
            }
            std::vector<Pin> pin_list;
            for (auto item : pins) {
              auto t = item.cast<py::tuple>();
              if (t.size() != 3) fail("pins", "each pin must be (layer, vertex, (x, y))");
              auto pos = t[2].cast<std::pair<double, double>>();
              pin_list.push_back({t[0].cast<int>(), t[1].cast<int>(), checked_point(pos.first, pos.second, "pins")});
            }
            const Points so = points_from_array(source_joints, "source_joints", pp.puppet.joint_count, /*allow_nan=*/true);
            std::vector<Points> start;
            if (!init.is_none()) start = deformed_from_list(pp, init.cast<py::list>(), "init");
            Progress prog = make_progress(progress, cancel);
            FrameRegistration r;
            {
              py::gil_scoped_release nogil;
              r = register_frame(pp, layers, labels, so, pin_list, params, start, prog);
            }
            py::dict out;
            out["deformed"] = r.deformed;
            out["stylized_joints"] = r.stylized_joints;
            out["iterations"] = r.iterations;
            out["level_iterations"] = r.level_iterations;
            out["final_mean_push"] = r.final_mean_push;
            out["junction_held"] = r.junction_held;
            py::list hidden;
            for (const cv::Mat& h : r.hidden) hidden.append(h.empty() ? py::object(py::none()) : py::object(array_from_mat(h)));
            out["hidden"] = hidden;
            return out;
          },
          py::arg("frame_layers"), py::arg("source_joints"), py::arg("pins") = py::list(),
          py::arg("frame_labels") = py::none(), py::arg("init") = py::none(),
          py::arg("params") = RegistrationParams(), py::arg("progress") = py::none(),
          py::arg("cancel") = nullptr,
          "Register the puppet to one frame -> {deformed: [(V,2)] per layer (P_d), stylized_joints (J,2)\n"
          "(S_p), iterations, level_iterations (per level, coarsest first), final_mean_push, junction_held (per junction), hidden (per layer: H x W uint8,\n"
          "the frame pixels it does not show because a layer in front covers them, or None)}. pins: [(layer, vertex, (x, y))] held fixed.");
}

}  // namespace toonsynth::bind
