#include <pybind11/stl.h>


#include "bind_common.hpp"
#include "bind_mesh.hpp"
#include "bind_render.hpp"
#include "bind_stages.hpp"
#include "toonsynth/render.hpp"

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

py::dict result_dict(const RenderResult& r) {
  py::dict out;
  out["rgba"] = array_from_mat(r.rgba);
  out["labels"] = array_from_mat(r.labels);
  return out;
}

}  // namespace

VotedFrames voted_frames_from_python(const PuppetPoser& p, const std::vector<double>& weights,
                                     const py::sequence& source_joints, const py::sequence& meshes,
                                     const py::object& residuals, const py::object& textures, const py::object& crops,
                                     const py::object& painted, const py::object& layer_weights) {
  VotedFrames vote;
  if (!layer_weights.is_none()) vote.layer_weights = layer_weights.cast<std::vector<std::vector<double>>>();
  if (!painted.is_none()) {
    std::vector<std::shared_ptr<PaintedFrame>> frames;
    for (auto f : painted.cast<py::sequence>()) frames.push_back(f.cast<std::shared_ptr<PaintedFrame>>());
    if (frames.size() != weights.size()) fail("painted", "needs one PaintedFrame per weight");
    vote.exemplars.resize(p.num_layers());
    for (const auto& f : frames) {
      if (f->layers.size() != vote.exemplars.size()) fail("painted", "a PaintedFrame of another puppet");
      for (size_t l = 0; l < f->layers.size(); ++l) vote.exemplars[l].push_back(f->layers[l]);
    }
  }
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
  return vote;
}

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

  py::class_<PaintedFrame, std::shared_ptr<PaintedFrame>>(
      m, "PaintedFrame", "A painted exemplar frame's layers and composed maps, as target_guides samples them.")
      .def(py::init([](const PuppetPoser& p, const py::sequence& frame_layers, const py::sequence& deformed,
                       const py::object& residuals, const py::sequence& crops, const py::object& frame_labels) {
             const int nl = p.num_layers();
             if (int(frame_layers.size()) != nl || int(deformed.size()) != nl || int(crops.size()) != nl)
               fail("PaintedFrame", "needs frame_layers, deformed and crops for each of the puppet's " + std::to_string(nl) + " layers");
             std::vector<MeshVertices> meshes = vertices_list(deformed, "deformed");
             std::vector<cv::Mat> fields;
             if (!residuals.is_none()) fields = image_list(residuals.cast<py::sequence>(), "residuals", 2, 2);
             if (!fields.empty() && int(fields.size()) != nl) fail("residuals", "needs one field per layer");
             std::vector<cv::Rect> rects;
             for (size_t l = 0; l < crops.size(); ++l) {
               auto r = crops[l].cast<std::vector<int>>();
               if (r.size() != 4 || r[2] <= 0 || r[3] <= 0) fail("crops", "entries are (x, y, width, height), positive size");
               rects.emplace_back(r[0], r[1], r[2], r[3]);
               if (!fields.empty() && fields[l].size() != rects.back().size())
                 fail("residuals[" + std::to_string(l) + "]", "must have the crop's size");
             }
             std::vector<py::array> keep;  // the arrays the views below read, alive for the call
             std::vector<cv::Mat> images(nl), labels(nl);
             py::sequence label_seq;
             if (!frame_labels.is_none()) {
               label_seq = frame_labels.cast<py::sequence>();
               if (int(label_seq.size()) != nl) fail("frame_labels", "needs one entry (or None) per layer");
             }
             for (int l = 0; l < nl; ++l) {
               const std::string name = "frame_layers[" + std::to_string(l) + "]";
               keep.emplace_back();
               images[l] = mat_view_from_array(frame_layers[l].cast<py::array>(), name, 4, 4, keep.back());
               if (images[l].size() != images[0].size()) fail(name, "size differs from layer 0");
               if (frame_labels.is_none() || label_seq[l].is_none()) continue;
               const std::string lname = "frame_labels[" + std::to_string(l) + "]";
               keep.emplace_back();
               labels[l] = mat_view_from_array(label_seq[l].cast<py::array>(), lname, 1, 1, keep.back());
               if (labels[l].size() != images[l].size()) fail(lname, "must be an (H, W) map of the layer image's size");
             }
             auto out = std::make_shared<PaintedFrame>();
             py::gil_scoped_release nogil;
             for (int l = 0; l < nl; ++l)
               out->layers.push_back(exemplar_layer(p.layer(l), images[l], labels[l], meshes[l], rects[l],
                                                    fields.empty() ? cv::Mat() : fields[l]));
             return out;
           }),
           py::arg("poser"), py::arg("frame_layers"), py::arg("deformed"), py::arg("residuals"), py::arg("crops"),
           py::arg("frame_labels") = py::none(),
           "frame_layers: per layer the painted (H, W, 4) RGBA layer; deformed: per layer P_d (V, 2);\n"
           "residuals: per layer P_r over crops[l] (h, w, 2) float32 (or None); crops: per layer (x, y, w, h);\n"
           "frame_labels: optional per layer (H, W) sub-label map or None (values clipped to 0..14).")
      .def_property_readonly("num_layers", [](const PaintedFrame& f) { return int(f.layers.size()); })
      .def(
          "map", [](const PaintedFrame& f, int l) {
            if (l < 0 || l >= int(f.layers.size())) fail("layer", "out of range");
            return array_from_mat(f.layers[l].map);
          },
          py::arg("layer"), "The composed map P_d(x + P_r(x)) of a layer over its crop, (h, w, 2) float32.");

  m.def(
      "composed_map",
      [](const py::array& rest, const py::array& triangles, const py::array& deformed, const std::vector<int>& grid,
         const py::object& field, std::pair<int, int> field_origin) {
        if (grid.size() != 4) fail("grid", "is (x, y, width, height)");
        MeshVertices r = vertices_from_array(rest, "rest"), d = vertices_from_array(deformed, "deformed");
        MeshTriangles t = triangles_from_array(triangles, "triangles");
        cv::Mat f = field.is_none() ? cv::Mat() : mat_from_array(field.cast<py::array>(), "field", 2, 2);
        cv::Mat out;
        {
          py::gil_scoped_release nogil;
          out = composed_map(r, t, d, cv::Rect(grid[0], grid[1], grid[2], grid[3]), f,
                             cv::Point(field_origin.first, field_origin.second));
        }
        return array_from_mat(out);
      },
      py::arg("rest"), py::arg("triangles"), py::arg("deformed"), py::arg("grid"), py::arg("field") = py::none(),
      py::arg("field_origin") = std::make_pair(0, 0),
      "M(x) = P(x + u(x)) at the template pixel centres of grid (x, y, w, h): (h, w, 2) float32 positions,\n"
      "NaN off the mesh. P: rest -> deformed piecewise affine; u: optional field with its template origin.");

  m.def(
      "target_guides",
      [](const PuppetPoser& p, const std::vector<double>& weights, const py::sequence& source_joints,
         const py::sequence& meshes, const py::object& residuals, const py::object& textures,
         const py::object& crops, const py::object& painted, const py::array& target_joints, std::pair<int, int> size,
         BlendMode mode, double sigma_space, const std::vector<int>& draw_order, const py::object& layer_weights,
         const py::object& progress, CancelFlag* cancel) {
        VotedFrames vote = voted_frames_from_python(p, weights, source_joints, meshes, residuals, textures, crops,
                                                    painted, layer_weights);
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
      py::arg("painted") = py::none(), py::arg("target_joints"),
      py::arg("size"), py::arg("mode") = BlendMode::Full, py::arg("sigma_space") = 5.0,
      py::arg("draw_order") = std::vector<int>{}, py::arg("layer_weights") = py::none(), py::arg("progress") = py::none(),
      py::arg("cancel") = nullptr,
      "Blend the voted frames (weights (K,), source_joints K x (J, 2), meshes [layer][k] (V, 2),\n"
      "residuals [layer][k] (H, W, 2) float32, textures [layer][k] (H, W, 4); with crops [(x, y, w, h)] per layer\n"
      "they cover only that template rectangle; painted: K PaintedFrame, which replace textures in FULL mode),\n"
      "layer_weights [layer][k] (optional) a weight set per layer instead of weights (split body), pose onto target_joints,\n"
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
