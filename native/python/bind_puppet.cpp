#include "bind_puppet.hpp"

#include <pybind11/eigen.h>
#include <pybind11/stl.h>

#include "bind_stages.hpp"

namespace toonsynth::bind {

cv::Mat mat_view_from_array(const py::array& a, const std::string& name, int min_channels, int max_channels,
                            std::vector<py::array>& keep) {
  keep.emplace_back();
  return mat_view_from_array(a, name, min_channels, max_channels, keep.back());
}

Puppet puppet_from_python(int height, int width, const py::list& layers, const py::list& junctions, int joint_count) {
  Puppet p;
  p.height = height;
  p.width = width;
  p.joint_count = joint_count;
  for (size_t i = 0; i < layers.size(); ++i) {
    const std::string where = "layers[" + std::to_string(i) + "]";
    py::dict d = layers[i].cast<py::dict>();
    Layer l;
    l.name = d.contains("name") ? d["name"].cast<std::string>() : where;
    if (!d.contains("rgba")) fail(where, "has no 'rgba' image");
    py::array rgba = d["rgba"].cast<py::array>();
    if (!py::isinstance<py::array_t<uint8_t>>(rgba) || rgba.ndim() != 3 || rgba.shape(2) != 4)
      fail("layer '" + l.name + "'", "rgba must be an H x W x 4 uint8 array, got shape " + shape_str(rgba));
    l.rgba = mat_from_array(rgba, "layer '" + l.name + "' rgba", 4, 4);
    if (d.contains("labels") && !d["labels"].is_none()) {
      py::array lab = d["labels"].cast<py::array>();
      if (!py::isinstance<py::array_t<int32_t>>(lab) || lab.ndim() != 2)
        fail("layer '" + l.name + "'", "labels must be an H x W int32 array, got shape " + shape_str(lab));
      l.labels = mat_from_array(lab, "layer '" + l.name + "' labels", 1, 1);
    }
    l.depth = d.contains("depth") ? d["depth"].cast<double>() : 0.0;
    if (d.contains("attachments"))
      for (auto item : d["attachments"].cast<py::list>()) {
        auto t = item.cast<py::tuple>();
        if (t.size() != 3) fail("layer '" + l.name + "'", "an attachment must be (joint, x, y)");
        l.attachments.push_back({t[0].cast<int>(), checked_point(t[1].cast<double>(), t[2].cast<double>(),
                                                                 "layer '" + l.name + "' attachment")});
      }
    p.layers.push_back(std::move(l));
  }
  for (auto item : junctions) {
    auto t = item.cast<py::tuple>();
    if (t.size() != 4) fail("junctions", "each junction must be (layer_a, layer_b, (xa, ya), (xb, yb))");
    auto pa = t[2].cast<std::pair<double, double>>(), pb = t[3].cast<std::pair<double, double>>();
    p.junctions.push_back({t[0].cast<int>(), t[1].cast<int>(), checked_point(pa.first, pa.second, "junctions"),
                           checked_point(pb.first, pb.second, "junctions")});
  }
  try {
    validate_puppet(p);
  } catch (const std::invalid_argument& e) {
    throw py::value_error(e.what());
  }
  return p;
}

void bind_puppet(py::module_& m) {
  py::class_<LatticeMesh>(m, "LatticeMesh",
                          "Lattice mesh of one puppet layer (square cells with lattice expansion).")
      .def(py::init([](const py::array& rgba, int cell_size, int dilate_px, const std::string& name) {
             cv::Mat img = mat_from_array(rgba, "rgba", 4, 4);
             if (img.depth() != CV_8U) fail("rgba", "must be uint8");
             py::gil_scoped_release nogil;
             return build_lattice_mesh(img, cell_size, dilate_px, name);
           }),
           py::arg("rgba"), py::arg("cell_size") = 0, py::arg("dilate_px") = 2, py::arg("name") = "layer",
           "Build the mesh of an H x W x 4 uint8 layer; cell_size 0 = clamp(min(bbox)/8, 6, 16).")
      .def_readonly("cell_size", &LatticeMesh::cell_size)
      .def_property_readonly("rest", [](const LatticeMesh& m) { return m.rest; }, "(V, 2) float64 rest vertices")
      .def_property_readonly("cells", [](const LatticeMesh& m) { return m.cells; },
                             "(C, 4) int32 corners: top-left, top-right, bottom-right, bottom-left")
      .def_property_readonly("triangles", [](const LatticeMesh& m) { return m.triangles; },
                             "(T, 3) int32, two per cell, positive signed area in y-down coordinates")
      .def_property_readonly("cell_of_pixel", [](const LatticeMesh& m) { return array_from_mat(m.cell_of_pixel); },
                             "(H, W) int32 cell index of each covered pixel, -1 outside")
      .def(
          "dense_map",
          [](const LatticeMesh& m, const py::array& deformed, const py::object& crop, double extend) {
            Points d = points_from_array(deformed, "deformed", m.rest.rows());
            if (!(extend >= 0)) fail("extend", "must be >= 0 pixels, got " + std::to_string(extend));
            cv::Rect rect(0, 0, m.cell_of_pixel.cols, m.cell_of_pixel.rows);
            if (!crop.is_none()) {
              std::vector<int> c;
              try {
                c = crop.cast<std::vector<int>>();
              } catch (const py::cast_error&) {
                fail("crop", "expected (x, y, width, height) integers");
              }
              if (c.size() != 4) fail("crop", "expected (x, y, width, height), got " + std::to_string(c.size()) + " values");
              rect = cv::Rect(c[0], c[1], c[2], c[3]);
              if (rect.empty() || (rect & cv::Rect(0, 0, m.cell_of_pixel.cols, m.cell_of_pixel.rows)) != rect)
                fail("crop", "(" + std::to_string(c[0]) + ", " + std::to_string(c[1]) + ", " + std::to_string(c[2]) +
                                 ", " + std::to_string(c[3]) + ") is empty or leaves the " +
                                 std::to_string(m.cell_of_pixel.cols) + " x " + std::to_string(m.cell_of_pixel.rows) + " canvas");
            }
            cv::Mat map;
            {
              py::gil_scoped_release nogil;
              map = dense_map(m, d, rect, extend);
            }
            return array_from_mat(map);
          },
          py::arg("deformed"), py::arg("crop") = py::none(), py::arg("extend") = 0.0,
          "(H, W, 2) float32: frame position D(x) of every template pixel the mesh covers, NaN elsewhere;\n"
          "with crop = (x, y, w, h) only that part of the canvas, (h, w, 2); extend > 0 also maps the pixels\n"
          "up to that many pixels off the mesh, by their nearest covered pixel's cell, extrapolated.")
      .def(
          "deform_points",
          [](const LatticeMesh& m, const py::array& deformed, const py::array& points) {
            Points d = points_from_array(deformed, "deformed", m.rest.rows());
            Points p = points_from_array(points, "points");
            Points out(p.rows(), 2);
            for (Eigen::Index i = 0; i < p.rows(); ++i)
              out.row(i) = deform_point(m, d, locate(m, p.row(i).transpose())).transpose();
            return out;
          },
          py::arg("deformed"), py::arg("points"),
          "Frame positions of (N, 2) template points (extrapolated from the nearest cell off the mesh).")
      .def(
          "render",
          [](const LatticeMesh& m, const py::array& rgba, const py::array& deformed, int frame_h, int frame_w) {
            cv::Mat img = mat_from_array(rgba, "rgba", 4, 4);
            if (img.depth() != CV_8U) fail("rgba", "must be uint8");
            if (img.size() != m.cell_of_pixel.size()) fail("rgba", "size differs from the mesh's layer");
            if (frame_h <= 0 || frame_w <= 0) fail("frame_h/frame_w", "must be positive");
            Points d = points_from_array(deformed, "deformed", m.rest.rows());
            cv::Mat out;
            {
              py::gil_scoped_release nogil;
              out = render_layer(m, img, d, frame_h, frame_w);
            }
            return array_from_mat(out);
          },
          py::arg("rgba"), py::arg("deformed"), py::arg("frame_h"), py::arg("frame_w"),
          "Forward-render the deformed layer: (frame_h, frame_w, 4) float32 straight RGBA.");
}

}  // namespace toonsynth::bind
