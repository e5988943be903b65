#include <pybind11/stl.h>

#include "bind_common.hpp"
#include "bind_mesh.hpp"
#include "bind_stages.hpp"
#include "toonsynth/posing.hpp"

namespace toonsynth::bind {
namespace {

Eigen::Vector2d point_from(const py::handle& h, const std::string& name) {
  auto p = h.cast<std::pair<double, double>>();
  return checked_point(p.first, p.second, name);
}

PuppetLayer layer_from_dict(const py::dict& d, const std::string& name) {
  for (const char* key : {"rest", "triangles", "attachments", "texture"})
    if (!d.contains(key)) fail(name, std::string("missing key '") + key + "'");
  PuppetLayer layer;
  layer.rest = vertices_from_array(d["rest"].cast<py::array>(), name + ".rest");
  layer.triangles = triangles_from_array(d["triangles"].cast<py::array>(), name + ".triangles");
  for (auto a : d["attachments"].cast<py::sequence>()) {
    auto t = a.cast<py::tuple>();
    if (t.size() != 2) fail(name + ".attachments", "entries are (joint, (x, y))");
    layer.attachments.push_back({t[0].cast<int>(), point_from(t[1], name + ".attachments")});
  }
  layer.texture = mat_from_array(d["texture"].cast<py::array>(), name + ".texture", 4, 4);
  if (d.contains("sublabels") && !d["sublabels"].is_none())
    layer.sublabels = mat_from_array(d["sublabels"].cast<py::array>(), name + ".sublabels", 1, 1);
  return layer;
}

}  // namespace

void bind_posing(py::module_& m) {
  py::class_<PuppetPoser>(m, "PuppetPoser",
                          "Per-puppet prefactored blend solvers and pose systems (build once, reuse per frame).")
      .def(py::init([](const py::sequence& layers, const py::sequence& junctions, const py::array& template_joints,
                       const std::vector<int>& parents, bool allow_scale, int iterations, double attachment_weight,
                       double junction_weight) {
             std::vector<PuppetLayer> ls;
             for (size_t i = 0; i < layers.size(); ++i)
               ls.push_back(layer_from_dict(layers[i].cast<py::dict>(), "layers[" + std::to_string(i) + "]"));
             std::vector<LayerJunction> js;
             for (size_t i = 0; i < junctions.size(); ++i) {
               const std::string name = "junctions[" + std::to_string(i) + "]";
               auto t = junctions[i].cast<py::tuple>();
               if (t.size() != 4) fail(name, "entries are (layer_a, (xa, ya), layer_b, (xb, yb))");
               js.push_back({t[0].cast<int>(), t[2].cast<int>(), point_from(t[1], name), point_from(t[3], name)});
             }
             PoseOptions o;
             o.allow_scale = allow_scale;
             o.iterations = iterations;
             o.attachment_weight = attachment_weight;
             o.junction_weight = junction_weight;
             MeshVertices tj = vertices_from_array(template_joints, "template_joints");
             py::gil_scoped_release nogil;
             return std::make_unique<PuppetPoser>(std::move(ls), std::move(js), std::move(tj), parents, o);
           }),
           py::arg("layers"), py::arg("junctions"), py::arg("template_joints"), py::arg("parents"),
           py::arg("allow_scale") = false, py::arg("iterations") = 6, py::arg("attachment_weight") = 100.0,
           py::arg("junction_weight") = 100.0,
           "layers: dicts {rest (V,2) f64, triangles (T,3) i32, attachments [(joint, (x, y))], texture (H,W,4),\n"
           "sublabels (H,W) uint8 optional}; junctions: [(layer_a, (xa, ya), layer_b, (xb, yb))];\n"
           "template_joints (J, 2) template space (NaN = absent); parents (J,).")
      .def_property_readonly("num_layers", &PuppetPoser::num_layers)
      .def(
          "to_local",
          [](const PuppetPoser& p, int layer, const py::array& joints) {
            if (layer < 0 || layer >= p.num_layers()) fail("layer", "out of range");
            return p.to_local(layer, vertices_from_array(joints, "joints"));
          },
          py::arg("layer"), py::arg("joints"), "Inverse bone frame of a layer in a (J, 2) skeleton pose.")
      .def(
          "blend",
          [](const PuppetPoser& p, int layer, const py::sequence& examples, const std::vector<double>& weights,
             const py::sequence& source_joints) {
            if (layer < 0 || layer >= p.num_layers()) fail("layer", "out of range");
            std::vector<MeshVertices> ex = vertices_list(examples, "examples");
            std::vector<MeshVertices> sj = vertices_list(source_joints, "source_joints");
            if (sj.size() != ex.size()) fail("source_joints", "needs one skeleton per example");
            MeshVertices out;
            {
              py::gil_scoped_release nogil;
              std::vector<Similarity2> to_local;
              for (const auto& j : sj) to_local.push_back(p.to_local(layer, j));
              out = p.solver(layer).blend(ex, weights, to_local);
            }
            return array_from_vertices(out);
          },
          py::arg("layer"), py::arg("examples"), py::arg("weights"), py::arg("source_joints"),
          "ARAP-blend one layer's P_d examples (source-frame pixels) in their bone frames; returns the\n"
          "blended mesh in template-aligned local coordinates (input of pose()).")
      .def(
          "pose",
          [](const PuppetPoser& p, const py::sequence& local, const py::array& target_joints) {
            std::vector<MeshVertices> l = vertices_list(local, "local");
            MeshVertices t = vertices_from_array(target_joints, "target_joints");
            std::vector<MeshVertices> out;
            {
              py::gil_scoped_release nogil;
              out = p.pose(l, t);
            }
            py::list r;
            for (const auto& v : out) r.append(array_from_vertices(v));
            return r;
          },
          py::arg("local"), py::arg("target_joints"),
          "Pose local-frame layer meshes onto a (J, 2) target skeleton; returns output-pixel meshes.");

}

}  // namespace toonsynth::bind
