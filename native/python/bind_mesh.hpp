// numpy <-> mesh conversions shared by the bindings: vertices float64 (V, 2),
// triangles int32 (T, 3), skeleton joints float64 (J, 2). Shapes are checked, arrays copied.
#pragma once

#include "bind_common.hpp"
#include "toonsynth/points.hpp"

namespace toonsynth::bind {

// An N x 2 float64 array (N = rows, or any when rows < 0) as Points, every value finite and within
// +-1e6 px; with allow_nan, NaN rows mark joints a frame lacks.
inline Points points_from_array(const py::array& a, const std::string& name, py::ssize_t rows = -1,
                                bool allow_nan = false) {
  auto v = checked_f64(a, name, {rows, 2});
  Points out(v.shape(0), 2);
  std::memcpy(out.data(), v.data(), sizeof(double) * 2 * v.shape(0));
  check_coordinates(out.data(), out.size(), name, allow_nan);
  return out;
}

inline Triangles triangles_from_array(const py::array& a, const std::string& name) {
  if (a.ndim() != 2 || a.shape(1) != 3) fail(name, "expected a (T, 3) triangle index array, got shape " + shape_str(a));
  if (!py::isinstance<py::array_t<int32_t>>(a) && !py::isinstance<py::array_t<int64_t>>(a))
    fail(name, "expected int32 triangle indices, got dtype " + std::string(py::str(a.dtype())));
  auto t = py::array_t<int32_t, py::array::c_style | py::array::forcecast>::ensure(a);
  Triangles out(t.shape(0), 3);
  std::memcpy(out.data(), t.data(), sizeof(int32_t) * 3 * t.shape(0));
  return out;
}

inline py::array_t<double> array_from_points(const Points& v) {
  py::array_t<double> out({static_cast<py::ssize_t>(v.rows()), static_cast<py::ssize_t>(2)});
  std::memcpy(out.mutable_data(), v.data(), sizeof(double) * 2 * v.rows());
  return out;
}

inline std::vector<Points> points_list(const py::sequence& s, const std::string& name) {
  std::vector<Points> out;
  for (size_t i = 0; i < s.size(); ++i)
    out.push_back(points_from_array(s[i].cast<py::array>(), name + "[" + std::to_string(i) + "]"));
  return out;
}

inline std::vector<cv::Mat> image_list(const py::sequence& s, const std::string& name, int min_c, int max_c) {
  std::vector<cv::Mat> out;
  for (size_t i = 0; i < s.size(); ++i)
    out.push_back(mat_from_array(s[i].cast<py::array>(), name + "[" + std::to_string(i) + "]", min_c, max_c));
  return out;
}

}  // namespace toonsynth::bind
