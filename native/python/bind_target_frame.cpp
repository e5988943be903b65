#include <pybind11/stl.h>

#include "bind_common.hpp"
#include "bind_mesh.hpp"
#include "bind_raster.hpp"
#include "bind_stages.hpp"
#include "bind_target_frame.hpp"
#include "toonsynth/target_frame.hpp"

namespace toonsynth::bind {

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
  vote.source_joints = points_list(source_joints, "source_joints");
  for (size_t l = 0; l < meshes.size(); ++l)
    vote.meshes.push_back(points_list(meshes[l].cast<py::sequence>(), "meshes[" + std::to_string(l) + "]"));
  if (!residuals.is_none())
    for (auto r : residuals.cast<py::sequence>()) vote.residuals.push_back(image_list(r.cast<py::sequence>(), "residuals", 2, 2));
  if (!textures.is_none())
    for (auto t : textures.cast<py::sequence>()) vote.textures.push_back(image_list(t.cast<py::sequence>(), "textures", 4, 4));
  return vote;
}

void bind_target_frame(py::module_& m) {
  py::enum_<BlendMode>(m, "BlendMode", "The paper's ablation: what a target frame's puppet is made of")
      .value("SKELETON_ONLY", BlendMode::SkeletonOnly)
      .value("ARAP_BLEND", BlendMode::ArapBlend)
      .value("ARAP_BLEND_RESIDUAL", BlendMode::ArapBlendResidual)
      .value("FULL", BlendMode::Full);
  py::class_<GuideOptions>(m, "GuideOptions", "Target guide settings: the ablation mode and G_app's sigma_space (boiling)")
      .def(py::init<>())
      .def_readwrite("mode", &GuideOptions::mode)
      .def_readwrite("sigma_space", &GuideOptions::sigma_space);

  py::class_<PaintedFrame, std::shared_ptr<PaintedFrame>>(
      m, "PaintedFrame", "A painted exemplar frame's layers and composed maps, as target_guides samples them.")
      .def(py::init([](const PuppetPoser& p, const py::sequence& frame_layers, const py::sequence& deformed,
                       const py::object& residuals, const py::sequence& crops, const py::object& frame_labels) {
             const int nl = p.num_layers();
             if (int(frame_layers.size()) != nl || int(deformed.size()) != nl || int(crops.size()) != nl)
               fail("PaintedFrame", "needs frame_layers, deformed and crops for each of the puppet's " + std::to_string(nl) + " layers");
             std::vector<Points> meshes = points_list(deformed, "deformed");
             std::vector<cv::Mat> fields;
             if (!residuals.is_none()) fields = image_list(residuals.cast<py::sequence>(), "residuals", 2, 2);
             std::vector<cv::Rect> rects;
             for (size_t l = 0; l < crops.size(); ++l) {
               auto r = crops[l].cast<std::vector<int>>();
               if (r.size() != 4 || r[2] <= 0 || r[3] <= 0) fail("crops", "entries are (x, y, width, height), positive size");
               rects.emplace_back(r[0], r[1], r[2], r[3]);
             }
             std::vector<py::array> keep;  // the arrays the views below read, alive for the call
             std::vector<cv::Mat> images(nl), labels(nl);
             py::sequence label_seq;
             if (!frame_labels.is_none()) {
               label_seq = frame_labels.cast<py::sequence>();
               if (int(label_seq.size()) != nl) fail("frame_labels", "needs one entry (or None) per layer");
             }
             for (int l = 0; l < nl; ++l) {
               keep.emplace_back();
               images[l] = mat_view_from_array(frame_layers[l].cast<py::array>(), "frame_layers[" + std::to_string(l) + "]",
                                               4, 4, keep.back());
               if (frame_labels.is_none() || label_seq[l].is_none()) continue;
               keep.emplace_back();
               labels[l] = mat_view_from_array(label_seq[l].cast<py::array>(), "frame_labels[" + std::to_string(l) + "]",
                                               1, 1, keep.back());
             }
             py::gil_scoped_release nogil;
             return std::make_shared<PaintedFrame>(painted_frame(p, images, labels, meshes, rects, fields));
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
        Points target = points_from_array(target_joints, "target_joints");
        Progress prog = make_progress(progress, cancel);
        TargetGuides g;
        {
          py::gil_scoped_release nogil;
          g = target_guides(p, vote, target, o, prog);
        }
        py::dict out = result_dict(g.render);
        py::list posed;
        for (const auto& v : g.posed) posed.append(array_from_points(v));
        out["posed"] = posed;
        out["seg"] = array_from_mat(g.seg);
        out["app"] = array_from_mat(g.app);
        return out;
      },
      py::arg("poser"), py::arg("weights"), py::arg("source_joints"), py::arg("meshes"),
      py::arg("residuals") = py::none(), py::arg("textures") = py::none(), py::arg("crops") = py::none(),
      py::arg("painted") = py::none(), py::arg("target_joints"),
      py::arg("size"), py::arg("mode") = GuideOptions{}.mode, py::arg("sigma_space") = GuideOptions{}.sigma_space,
      py::arg("draw_order") = std::vector<int>{}, py::arg("layer_weights") = py::none(), py::arg("progress") = py::none(),
      py::arg("cancel") = nullptr,
      "Blend the voted frames (weights (K,), source_joints K x (J, 2), meshes [layer][k] (V, 2),\n"
      "residuals [layer][k] (H, W, 2) float32, textures [layer][k] (H, W, 4); with crops [(x, y, w, h)] per layer\n"
      "they cover only that template rectangle; painted: K PaintedFrame, which replace textures in FULL mode),\n"
      "layer_weights [layer][k] (optional) a weight set per layer instead of weights (split body), pose onto target_joints,\n"
      "render at size (width, height), and build the guides. Returns dict rgba (H, W, 4) float32 straight,\n"
      "labels (H, W) int32, seg (G_seg, (H, W, 3) uint8), app (G_app, (H, W, 4) float32 straight), posed.");

}

}  // namespace toonsynth::bind
