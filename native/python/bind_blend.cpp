#include <pybind11/stl.h>

#include "bind_common.hpp"
#include "bind_mesh.hpp"
#include "bind_stages.hpp"
#include "toonsynth/blend.hpp"

namespace toonsynth::bind {

void bind_blend(py::module_& m) {
  py::class_<Similarity2>(m, "Similarity2",
                          "x -> scale * R(angle) * x + translation (a bone frame; rigid when scale == 1)")
      .def(py::init([](double scale, double angle, std::pair<double, double> t) {
             Similarity2 s;
             s.scale = scale;
             s.angle = angle;
             s.translation = Eigen::Vector2d(t.first, t.second);
             return s;
           }),
           py::arg("scale") = 1.0, py::arg("angle") = 0.0, py::arg("translation") = std::make_pair(0.0, 0.0))
      .def_readwrite("scale", &Similarity2::scale)
      .def_readwrite("angle", &Similarity2::angle)
      .def_property(
          "translation", [](const Similarity2& s) { return py::make_tuple(s.translation.x(), s.translation.y()); },
          [](Similarity2& s, std::pair<double, double> t) { s.translation = Eigen::Vector2d(t.first, t.second); })
      .def(
          "apply", [](const Similarity2& s, const py::array& p) { return array_from_points(s.apply(points_from_array(p, "points"))); },
          py::arg("points"), "Transform an (N, 2) float64 point array.")
      .def("inverse", &Similarity2::inverse);

  m.def(
      "fit_similarity",
      [](const py::array& from, const py::array& to, bool allow_scale) {
        return fit_similarity(points_from_array(from, "from_points"), points_from_array(to, "to_points"), allow_scale);
      },
      py::arg("from_points"), py::arg("to_points"), py::arg("allow_scale") = false,
      "Least-squares rigid (or similarity) transform mapping from_points (N, 2) onto to_points (N, 2).");

  py::class_<BlendSolver>(m, "BlendSolver",
                          "N-way ARAP interpolation of one layer's mesh (Baxter et al. 2009), prefactored once.")
      .def(py::init([](const py::array& rest, const py::array& triangles) {
             return BlendSolver(points_from_array(rest, "rest"), triangles_from_array(triangles, "triangles"));
           }),
           py::arg("rest"), py::arg("triangles"),
           "rest: (V, 2) float64 template-space vertices; triangles: (T, 3) int32.")
      .def_property_readonly("num_vertices", &BlendSolver::num_vertices)
      .def_property_readonly("num_triangles", &BlendSolver::num_triangles)
      .def_property_readonly("num_components", &BlendSolver::num_components)
      .def(
          "blend",
          [](const BlendSolver& s, const py::sequence& examples, const std::vector<double>& weights,
             const std::vector<Similarity2>& to_local, const py::object& example_triangles) {
            std::vector<Points> ex = points_list(examples, "examples");
            std::vector<Triangles> tri;
            if (!example_triangles.is_none()) {
              auto seq = example_triangles.cast<py::sequence>();
              for (size_t i = 0; i < seq.size(); ++i)
                tri.push_back(triangles_from_array(seq[i].cast<py::array>(), "example_triangles[" + std::to_string(i) + "]"));
            }
            Points out;
            {
              py::gil_scoped_release nogil;
              out = s.blend(ex, weights, to_local, tri);
            }
            return array_from_points(out);
          },
          py::arg("examples"), py::arg("weights"), py::arg("to_local") = std::vector<Similarity2>{},
          py::arg("example_triangles") = py::none(),
          "Blend K example meshes ((V, 2) each) with weights summing to 1; to_local: optional K\n"
          "Similarity2 (inverse bone frames). Returns (V, 2). ValueError on bad input.")
      .def(
          "rotation_stretch",
          [](const BlendSolver& s, const py::array& deformed) {
            const Points v = points_from_array(deformed, "deformed");
            if (v.rows() != s.num_vertices()) fail("deformed", "vertex count differs from the rest mesh");
            const auto split = s.rotation_stretch(v);
            py::array_t<double> angles(static_cast<py::ssize_t>(split.size()));
            py::array_t<double> stretch({static_cast<py::ssize_t>(split.size()), py::ssize_t(2), py::ssize_t(2)});
            auto a = angles.mutable_unchecked<1>();
            auto st = stretch.mutable_unchecked<3>();
            for (size_t t = 0; t < split.size(); ++t) {
              a(t) = split[t].angle;
              for (int r = 0; r < 2; ++r)
                for (int c = 0; c < 2; ++c) st(t, r, c) = split[t].stretch(r, c);
            }
            return py::make_tuple(angles, stretch);
          },
          py::arg("deformed"), "Per-triangle (angles (T,), stretches (T, 2, 2)) of A = R(angle) S.");

  // Both image blends: convert the list, blend without the GIL, return the array.
  auto image_blend = [](cv::Mat (*blend)(const std::vector<cv::Mat>&, const std::vector<double>&, cv::Rect),
                        const char* name, int channels) {
    return [blend, name, channels](const py::sequence& images, const std::vector<double>& weights) {
      std::vector<cv::Mat> in = image_list(images, name, channels, channels);
      cv::Mat out;
      {
        py::gil_scoped_release nogil;
        out = blend(in, weights, cv::Rect());
      }
      return array_from_mat(out);
    };
  };
  m.def("blend_fields", image_blend(&blend_fields, "fields", 2),
      py::arg("fields"), py::arg("weights"),
      "Sum_k w_k u_k of residual fields (H, W, 2) float32; NaN counts as no displacement.");

  m.def("blend_textures", image_blend(&blend_textures, "textures", 4),
      py::arg("textures"), py::arg("weights"),
      "Blend RGBA textures (H, W, 4) uint8/float32, straight alpha, in premultiplied alpha.\n"
      "Returns (H, W, 4) float32 with STRAIGHT alpha.");
}

}  // namespace toonsynth::bind
