#include <pybind11/stl.h>

#include "bind_common.hpp"
#include "bind_mesh.hpp"
#include "bind_stages.hpp"
#include "toonsynth/posing.hpp"
#include "toonsynth/registration.hpp"

namespace toonsynth::bind {

void bind_posing(py::module_& m) {
  py::class_<PoseOptions>(m, "PoseOptions", "Posing settings of PuppetPoser (defaults: posing.hpp)")
      .def(py::init<>())
      .def_readwrite("allow_scale", &PoseOptions::allow_scale, "similarity bone frames instead of rigid ones")
      .def_readwrite("iterations", &PoseOptions::iterations, "ARAP iterations after the bone-frame placement")
      .def_readwrite("attachment_weight", &PoseOptions::attachment_weight,
                     "soft-constraint weight of attachments, relative to the mean Laplacian diagonal")
      .def_readwrite("junction_weight", &PoseOptions::junction_weight, "the same for junctions");

  py::class_<PuppetPoser>(m, "PuppetPoser",
                          "Per-puppet prefactored blend solvers and pose systems (build once, reuse per frame).")
      .def(py::init([](const PreparedPuppet& prepared, const std::vector<int>& parents, const PoseOptions& options) {
             py::gil_scoped_release nogil;
             return std::make_unique<PuppetPoser>(prepared, parents, options);
           }),
           py::arg("prepared"), py::arg("parents"), py::arg("options") = PoseOptions(),
           "The PreparedPuppet's layers (lattice meshes, attachments, rgba, labels as sub-labels 0..14) and\n"
           "junctions on its template skeleton (each joint at the mean of its attachment points); parents: one\n"
           "per joint (-1 = root).")
      .def_property_readonly("num_layers", &PuppetPoser::num_layers)
      .def(
          "to_local",
          [](const PuppetPoser& p, int layer, const py::array& joints) {
            if (layer < 0 || layer >= p.num_layers()) fail("layer", "out of range");
            return p.to_local(layer, points_from_array(joints, "joints"));
          },
          py::arg("layer"), py::arg("joints"), "Inverse bone frame of a layer in a (J, 2) skeleton pose.")
      .def(
          "blend",
          [](const PuppetPoser& p, int layer, const py::sequence& examples, const std::vector<double>& weights,
             const py::sequence& source_joints) {
            if (layer < 0 || layer >= p.num_layers()) fail("layer", "out of range");
            std::vector<Points> ex = points_list(examples, "examples");
            std::vector<Points> sj = points_list(source_joints, "source_joints");
            if (sj.size() != ex.size()) fail("source_joints", "needs one skeleton per example");
            Points out;
            {
              py::gil_scoped_release nogil;
              std::vector<Similarity2> to_local;
              for (const auto& j : sj) to_local.push_back(p.to_local(layer, j));
              out = p.solver(layer).blend(ex, weights, to_local);
            }
            return array_from_points(out);
          },
          py::arg("layer"), py::arg("examples"), py::arg("weights"), py::arg("source_joints"),
          "ARAP-blend one layer's P_d examples (source-frame pixels) in their bone frames; returns the\n"
          "blended mesh in template-aligned local coordinates (input of pose()).")
      .def(
          "pose",
          [](const PuppetPoser& p, const py::sequence& local, const py::array& target_joints) {
            std::vector<Points> l = points_list(local, "local");
            Points t = points_from_array(target_joints, "target_joints");
            std::vector<Points> out;
            {
              py::gil_scoped_release nogil;
              out = p.pose(l, t);
            }
            py::list r;
            for (const auto& v : out) r.append(array_from_points(v));
            return r;
          },
          py::arg("local"), py::arg("target_joints"),
          "Pose local-frame layer meshes onto a (J, 2) target skeleton; returns output-pixel meshes.");

}

}  // namespace toonsynth::bind
