#include <pybind11/stl.h>

#include "bind_common.hpp"
#include "bind_puppet.hpp"
#include "bind_stages.hpp"
#include "toonsynth/elastic.hpp"

namespace toonsynth::bind {

namespace {
cv::Mat optional_mat(const py::object& a, const std::string& name) {
  if (a.is_none()) return cv::Mat();
  return mat_from_array(py::array::ensure(a), name, 1, 1);
}

py::dict residual_dict(const elastic::LayerResidual& r) {
  py::dict d;
  d["crop"] = py::make_tuple(r.crop.x, r.crop.y, r.crop.width, r.crop.height);
  d["field"] = array_from_mat(r.field);
  d["map"] = array_from_mat(r.map);
  d["texture"] = array_from_mat(r.texture);
  return d;
}
}  // namespace

void bind_elastic(py::module_& m) {
  using elastic::ResidualParams;
  py::class_<ResidualParams> residual(m, "ResidualParams",
                                      "Parameters of the residual elastic registration P_r (see docs/elastic.md)");
  residual.def(py::init<>());
  using P = ResidualParams;
  def_fields(residual, TOONSYNTH_FIELD(P, cells), TOONSYNTH_FIELD(P, min_spacing), TOONSYNTH_FIELD(P, levels),
             TOONSYNTH_FIELD(P, iterations), TOONSYNTH_FIELD(P, band), TOONSYNTH_FIELD(P, bending),
             TOONSYNTH_FIELD(P, robust), TOONSYNTH_FIELD(P, sublabel_weight), TOONSYNTH_FIELD(P, sample_stride),
             TOONSYNTH_FIELD(P, field_margin), TOONSYNTH_FIELD(P, texture_weight));

  m.def(
      "rectify",
      [](const py::array& frame_layer, const py::array& map, bool nearest) {
        cv::Mat frame = mat_from_array(frame_layer, "frame_layer");
        cv::Mat d = mat_from_array(map, "map", 2, 2);
        py::gil_scoped_release nogil;
        cv::Mat out = elastic::rectify(frame, d, nearest ? elastic::Interp::Nearest : elastic::Interp::Linear);
        py::gil_scoped_acquire gil;
        return array_from_mat(out);
      },
      py::arg("frame_layer"), py::arg("map"), py::arg("nearest") = false,
      "Pull a frame layer (H_f x W_f x C) back into template space through map (H x W x 2 float32 frame\n"
      "positions, NaN invalid): bilinear with colour premultiplied by alpha, or nearest (labels).\n"
      "Invalid or outside positions give 0.");
  m.def(
      "identity_map",
      [](int rows, int cols, int left, int top) {
        if (rows <= 0 || cols <= 0) fail("rows/cols", "must be positive");
        return array_from_mat(elastic::identity_map(rows, cols, left, top));
      },
      py::arg("rows"), py::arg("cols"), py::arg("left") = 0,
      py::arg("top") = 0, "The H x W x 2 map of template pixel centres of a crop at (left, top).");
  m.def(
      "residual_field",
      [](const py::array& template_mask, const py::array& rectified_mask, const ResidualParams& params,
         const py::object& template_labels, const py::object& rectified_labels) {
        cv::Mat t = mat_from_array(template_mask, "template_mask", 1, 1);
        cv::Mat r = mat_from_array(rectified_mask, "rectified_mask", 1, 1);
        cv::Mat tl = optional_mat(template_labels, "template_labels");
        cv::Mat rl = optional_mat(rectified_labels, "rectified_labels");
        py::gil_scoped_release nogil;
        cv::Mat u = elastic::residual_field(t, r, params, tl, rl);
        py::gil_scoped_acquire gil;
        return array_from_mat(u);
      },
      py::arg("template_mask"), py::arg("rectified_mask"), py::arg("params") = ResidualParams(),
      py::arg("template_labels") = py::none(), py::arg("rectified_labels") = py::none(),
      "Residual elastic field u (H x W x 2 float32) with template(x) ~ rectified(x + u(x)), from two\n"
      "H x W masks (uint8 >= 128 or float32 >= 0.5 inside) and optional sub-label maps (0 = none).");
  m.def(
      "compose",
      [](const py::array& map, const py::array& field) {
        cv::Mat d = mat_from_array(map, "map", 2, 2);
        cv::Mat u = mat_from_array(field, "field", 2, 2);
        py::gil_scoped_release nogil;
        cv::Mat out = elastic::compose(d, u);
        py::gil_scoped_acquire gil;
        return array_from_mat(out);
      },
      py::arg("map"), py::arg("field"), "The full map D(x + u(x)), H x W x 2 float32, NaN where D is invalid.");
  m.def(
      "layer_crop",
      [](const py::array& template_mask, int margin) {
        cv::Rect r = elastic::layer_crop(mat_from_array(template_mask, "template_mask", 1, 1), margin);
        return py::make_tuple(r.x, r.y, r.width, r.height);
      },
      py::arg("template_mask"), py::arg("margin") = 16,
      "(x, y, width, height) of the layer's crop: bounding box of the template mask + margin, clipped.");
  m.def(
      "residual_batch",
      [](const py::list& layers, const ResidualParams& params, int crop_margin, const py::object& progress,
         CancelFlag* cancel) {
        std::vector<elastic::LayerInput> inputs;
        std::vector<py::array> keep;  // the arrays the input views read (no copies of frame-sized images)
        for (size_t l = 0; l < layers.size(); ++l) {
          const std::string name = "layers[" + std::to_string(l) + "]";
          if (!py::isinstance<py::dict>(layers[l])) fail(name, "expected a dict");
          py::dict d = layers[l].cast<py::dict>();
          auto get = [&](const char* key, int lo, int hi, bool required) {
            if (!d.contains(key)) {
              if (required) fail(name, std::string("missing key '") + key + "'");
              return cv::Mat();
            }
            py::array a = py::array::ensure(d[key]);
            if (!a) fail(name + "." + key, "expected an array");
            return mat_view_from_array(a, name + "." + key, lo, hi, keep);
          };
          elastic::LayerInput in;
          in.map = get("map", 2, 2, true);
          if (d.contains("map_origin")) {
            try {
              const auto o = d["map_origin"].cast<std::pair<int, int>>();
              in.map_origin = cv::Point(o.first, o.second);
            } catch (const py::cast_error&) {
              fail(name + ".map_origin", "expected (x, y) integers");
            }
          }
          in.template_mask = get("template_mask", 1, 1, true);
          in.frame_layer = get("frame_layer", 1, 4, true);
          in.template_labels = get("template_labels", 1, 1, false);
          in.frame_labels = get("frame_labels", 1, 1, false);
          in.template_layer = get("template_layer", 1, 4, false);
          in.frame_hidden = get("frame_hidden", 1, 1, false);
          inputs.push_back(std::move(in));
        }
        Progress p = make_progress(progress, cancel);
        std::vector<elastic::LayerResidual> results;
        {
          py::gil_scoped_release nogil;
          results = elastic::residual_batch(inputs, params, crop_margin, p);
        }
        py::list out;
        for (const auto& r : results) out.append(residual_dict(r));
        return out;
      },
      py::arg("layers"), py::arg("params") = ResidualParams(), py::arg("crop_margin") = 16,
      py::arg("progress") = py::none(), py::arg("cancel") = nullptr,
      "Rectify, fit P_r and compose for every layer in parallel. layers: list of dicts with 'map' (D,\n"
      "H x W x 2 float32, NaN outside the layer; or a crop of it holding the layer's crop, with\n"
      "'map_origin' (x, y) its top-left template pixel), 'template_mask' (H x W), 'frame_layer' (frame\n"
      "RGBA or gray+alpha), optional 'template_labels' / 'frame_labels' and 'template_layer' (the template\n"
      "layer as the frame layer is typed: its interior texture is matched too), 'frame_hidden' (uint8,\n"
      "frame pixels covered by layers in front: matched as the template has them). Returns per layer a dict with 'crop'\n"
      "(x, y, w, h in template space), 'field' (u), 'map' (D(x + u(x))) and 'texture' (rectified P_t).");
}

}  // namespace toonsynth::bind
