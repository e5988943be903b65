#include <pybind11/stl.h>

#include "bind_common.hpp"
#include "bind_mesh.hpp"
#include "bind_raster.hpp"
#include "bind_stages.hpp"

namespace toonsynth::bind {

py::dict result_dict(const RenderResult& r) {
  py::dict out;
  out["rgba"] = array_from_mat(r.rgba);
  out["labels"] = array_from_mat(r.labels);
  return out;
}

void bind_raster(py::module_& m) {
  m.def("label_id", &label_id, py::arg("layer"), py::arg("sublabel") = 0,
        "Label id 1 + 16 * layer + sublabel (layer 0..31, sublabel 0..14) used in label images.");

  m.def(
      "composed_map",
      [](const py::array& rest, const py::array& triangles, const py::array& deformed, const std::vector<int>& grid,
         const py::object& field, std::pair<int, int> field_origin) {
        if (grid.size() != 4) fail("grid", "is (x, y, width, height)");
        Points r = points_from_array(rest, "rest"), d = points_from_array(deformed, "deformed");
        Triangles t = triangles_from_array(triangles, "triangles");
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
