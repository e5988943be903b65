#include <pybind11/stl.h>

#include "bind_common.hpp"
#include "bind_mesh.hpp"
#include "bind_stages.hpp"
#include "toonsynth/render.hpp"

namespace toonsynth::bind {
namespace {

Eigen::Vector2d point_from(const py::handle& h, const std::string& name) {
  auto p = h.cast<std::pair<double, double>>();
  if (!std::isfinite(p.first) || !std::isfinite(p.second)) fail(name, "point must be finite");
  return Eigen::Vector2d(p.first, p.second);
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

py::dict result_dict(const RenderResult& r) {
  py::dict out;
  out["rgba"] = array_from_mat(r.rgba);
  out["labels"] = array_from_mat(r.labels);
  return out;
}

}  // namespace

void bind_render(py::module_& m) {
  py::enum_<BlendMode>(m, "BlendMode", "The paper's ablation: what a target frame's puppet is made of")
      .value("SKELETON_ONLY", BlendMode::SkeletonOnly)
      .value("ARAP_BLEND", BlendMode::ArapBlend)
      .value("ARAP_BLEND_RESIDUAL", BlendMode::ArapBlendResidual)
      .value("FULL", BlendMode::Full);

  m.def("label_id", &label_id, py::arg("layer"), py::arg("sublabel") = 0,
        "Label id 1 + 16 * layer + sublabel (layer 0..31, sublabel 0..14) used in label images.");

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

  m.def(
      "target_guides",
      [](const PuppetPoser& p, const std::vector<double>& weights, const py::sequence& source_joints,
         const py::sequence& meshes, const py::object& residuals, const py::object& textures,
         const py::object& crops, const py::array& target_joints, std::pair<int, int> size, BlendMode mode,
         double sigma_space, const std::vector<int>& draw_order, const py::object& progress, CancelFlag* cancel) {
        VotedFrames vote;
        if (!crops.is_none())
          for (auto c : crops.cast<py::sequence>()) {
            auto r = c.cast<std::vector<int>>();
            if (r.size() != 4 || r[2] <= 0 || r[3] <= 0) fail("crops", "entries are (x, y, width, height), positive size");
            vote.crops.emplace_back(r[0], r[1], r[2], r[3]);
          }
        vote.weights = weights;
        vote.source_joints = vertices_list(source_joints, "source_joints");
        for (size_t l = 0; l < meshes.size(); ++l)
          vote.meshes.push_back(vertices_list(meshes[l].cast<py::sequence>(), "meshes[" + std::to_string(l) + "]"));
        if (!residuals.is_none())
          for (auto r : residuals.cast<py::sequence>()) vote.residuals.push_back(image_list(r.cast<py::sequence>(), "residuals", 2, 2));
        if (!textures.is_none())
          for (auto t : textures.cast<py::sequence>()) vote.textures.push_back(image_list(t.cast<py::sequence>(), "textures", 4, 4));
        GuideOptions o;
        o.mode = mode;
        o.size = cv::Size(size.first, size.second);
        o.sigma_space = sigma_space;
        o.draw_order = draw_order;
        MeshVertices target = vertices_from_array(target_joints, "target_joints");
        Progress prog = make_progress(progress, cancel);
        TargetGuides g;
        {
          py::gil_scoped_release nogil;
          g = target_guides(p, vote, target, o, prog);
        }
        py::dict out = result_dict(g.render);
        py::list posed;
        for (const auto& v : g.posed) posed.append(array_from_vertices(v));
        out["posed"] = posed;
        out["seg"] = array_from_mat(g.seg);
        out["app"] = array_from_mat(g.app);
        return out;
      },
      py::arg("poser"), py::arg("weights"), py::arg("source_joints"), py::arg("meshes"),
      py::arg("residuals") = py::none(), py::arg("textures") = py::none(), py::arg("crops") = py::none(),
      py::arg("target_joints"),
      py::arg("size"), py::arg("mode") = BlendMode::Full, py::arg("sigma_space") = 5.0,
      py::arg("draw_order") = std::vector<int>{}, py::arg("progress") = py::none(), py::arg("cancel") = nullptr,
      "Blend the voted frames (weights (K,), source_joints K x (J, 2), meshes [layer][k] (V, 2),\n"
      "residuals [layer][k] (H, W, 2) float32, textures [layer][k] (H, W, 4); with crops [(x, y, w, h)] per layer\n"
      "they cover only that template rectangle), pose onto target_joints,\n"
      "render at size (width, height), and build the guides. Returns dict rgba (H, W, 4) float32 straight,\n"
      "labels (H, W) int32, seg (G_seg, (H, W, 3) uint8), app (G_app, (H, W, 4) float32 straight), posed.");

  m.def(
      "segmentation_guide",
      [](const py::array& labels) { return array_from_mat(segmentation_guide(mat_from_array(labels, "labels", 1, 1))); },
      py::arg("labels"), "G_seg: (H, W) int32 labels -> (H, W, 3) uint8 RGB palette colours.");
  m.def(
      "appearance_guide",
      [](const py::array& rgba, const py::array& labels, double sigma_space) {
        cv::Mat img = mat_from_array(rgba, "rgba", 4, 4), lab = mat_from_array(labels, "labels", 1, 1);
        if (img.depth() == CV_8U) img.convertTo(img, CV_32F, 1.0 / 255.0);
        cv::Mat out;
        {
          py::gil_scoped_release nogil;
          out = appearance_guide(img, lab, sigma_space);
        }
        return array_from_mat(out);
      },
      py::arg("rgba"), py::arg("labels"), py::arg("sigma_space") = 5.0,
      "G_app: joint bilateral smoothing of rgba (H, W, 4) with joint image G_seg, per label (layers never\n"
      "mix). Returns (H, W, 4) float32 straight alpha, zero on the background.");
  m.def(
      "composite_layers",
      [](const py::sequence& layers, const py::object& sublabels) {
        std::vector<cv::Mat> ls = image_list(layers, "layers", 4, 4), subs;
        if (!sublabels.is_none())
          for (auto s : sublabels.cast<py::sequence>())
            subs.push_back(s.is_none() ? cv::Mat() : mat_from_array(s.cast<py::array>(), "sublabels", 1, 1));
        return result_dict(composite_layers(ls, subs));
      },
      py::arg("layers"), py::arg("sublabels") = py::none(),
      "Labels and composite of a segmented exemplar frame (layers back to front): dict rgba, labels.");
}

}  // namespace toonsynth::bind
