// Conversions shared by bind_skeleton.cpp and bind_motion.cpp: F x J x 2 joint arrays, skeleton
// tables and pose-difference dicts. Shapes and dtypes are checked here; no algorithms.
#pragma once

#include <pybind11/stl.h>

#include <cmath>
#include <cstdint>
#include <optional>

#include "bind_common.hpp"
#include "toonsynth/skeleton.hpp"

namespace toonsynth::bind {

// F x J x 2 float array -> Frames (F x 2J).
inline Frames frames_from_array(const py::array& a, const std::string& name) {
  if (a.ndim() != 3 || a.shape(2) != 2)
    fail(name, "expected an F x J x 2 array of joint positions, got shape " + shape_str(a));
  if (a.shape(0) < 1 || a.shape(1) < 1) fail(name, "no frames or no joints, shape " + shape_str(a));
  auto c = checked_f64(a, name, {-1, -1, 2});
  // NaN and infinities are reported by the stages' own checks, which name the joint; a finite value
  // far off any canvas is refused here.
  const double* v = c.data();
  for (py::ssize_t i = 0; i < c.size(); ++i)
    if (std::isfinite(v[i]) && std::abs(v[i]) > kMaxCoordinate)
      fail(name, "frame " + std::to_string(i / (2 * a.shape(1))) + " joint " + std::to_string(i / 2 % a.shape(1)) +
                     ": coordinate " + std::to_string(v[i]) + " is beyond +-1e6 px");
  return Eigen::Map<const Frames>(c.data(), a.shape(0), 2 * a.shape(1));
}

inline py::array_t<double> array_from_frames(const Frames& f) {
  py::array_t<double> out({f.rows(), f.cols() / 2, static_cast<Eigen::Index>(2)});
  Eigen::Map<Frames>(out.mutable_data(), f.rows(), f.cols()) = f;
  return out;
}

inline Skeleton2D make_skeleton(const std::vector<int>& parents, const std::optional<std::vector<std::string>>& names,
                                const std::string& what) {
  Skeleton2D s{names.value_or(std::vector<std::string>{}), parents};
  try {
    s.validate(what);
  } catch (const std::invalid_argument& e) {
    throw py::value_error(e.what());
  }
  return s;
}

// A matrix argument of the given shape (-1 = any) as Eigen, row-major copy.
inline Frames matrix_arg(
    const py::array& a, const std::string& name, py::ssize_t rows, py::ssize_t cols) {
  auto c = checked_f64(a, name, {rows, cols});
  return Eigen::Map<const Frames>(c.data(), a.shape(0),
                                                                                                 a.shape(1));
}

using IntMatrix = Eigen::Matrix<int32_t, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

// An integer matrix argument (any integer dtype; values must fit int32).
inline IntMatrix int_matrix_arg(const py::array& a, const std::string& name, py::ssize_t rows, py::ssize_t cols) {
  if (a.ndim() != 2) fail(name, "expected a 2-D integer array, got shape " + shape_str(a));
  if ((rows >= 0 && a.shape(0) != rows) || (cols >= 0 && a.shape(1) != cols))
    fail(name, "expected shape (" + (rows >= 0 ? std::to_string(rows) : std::string("any")) + ", " +
                   (cols >= 0 ? std::to_string(cols) : std::string("any")) + "), got " + shape_str(a));
  const char kind = a.dtype().kind();
  if (kind != 'i' && kind != 'u') fail(name, "expected an integer array, got dtype " + std::string(py::str(a.dtype())));
  auto c = py::array_t<int64_t, py::array::c_style | py::array::forcecast>::ensure(a);
  IntMatrix out(a.shape(0), a.shape(1));
  for (py::ssize_t i = 0; i < out.size(); ++i) {
    const int64_t v = c.data()[i];
    if (v < INT32_MIN || v > INT32_MAX) fail(name, "value " + std::to_string(v) + " out of range");
    out.data()[i] = static_cast<int32_t>(v);
  }
  return out;
}

inline py::array_t<int32_t> array_from_int_matrix(const IntMatrix& m) {
  py::array_t<int32_t> out({m.rows(), m.cols()});
  Eigen::Map<IntMatrix>(out.mutable_data(), m.rows(), m.cols()) = m;
  return out;
}

inline ApplyOptions apply_options_arg(const std::string& length_mode, double root_scale, double min_length) {
  ApplyOptions o;
  if (length_mode == "difference") o.length_mode = LengthMode::Difference;
  else if (length_mode == "ratio") o.length_mode = LengthMode::Ratio;
  else fail("length_mode", "expected 'difference' or 'ratio', got '" + length_mode + "'");
  if (!std::isfinite(root_scale)) fail("root_scale", "must be finite");
  if (!(min_length > 0)) fail("min_length", "must be > 0");
  o.root_scale = root_scale;
  o.min_length = min_length;
  return o;
}

inline py::array_t<double> array_from_matrix(const Frames& m) {
  py::array_t<double> out({m.rows(), m.cols()});
  Eigen::Map<Frames>(out.mutable_data(), m.rows(), m.cols()) = m;
  return out;
}

// Per-frame pose differences <-> dict of arrays d_root (F, 2), d_length, length_ratio, d_angle (F, J).
inline py::dict dict_from_differences(const std::vector<PoseDifference>& diffs, int J) {
  const Eigen::Index F = static_cast<Eigen::Index>(diffs.size());
  Frames root(F, 2), len(F, J), ratio(F, J), ang(F, J);
  for (Eigen::Index f = 0; f < F; ++f) {
    root.row(f) = diffs[f].d_root.transpose();
    len.row(f) = diffs[f].d_length.transpose();
    ratio.row(f) = diffs[f].length_ratio.transpose();
    ang.row(f) = diffs[f].d_angle.transpose();
  }
  py::dict d;
  d["d_root"] = array_from_matrix(root);
  d["d_length"] = array_from_matrix(len);
  d["length_ratio"] = array_from_matrix(ratio);
  d["d_angle"] = array_from_matrix(ang);
  return d;
}

// J < 0: the joint count is taken from d_angle.
inline std::vector<PoseDifference> differences_from_dict(const py::dict& d, const std::string& name, int J) {
  auto entry = [&](const char* key) {
    if (!d.contains(key)) fail(name, std::string("missing key '") + key + "'");
    py::array a = py::array::ensure(d[key]);
    if (!a) fail(name + "['" + key + "']", "not an array");
    return a;
  };
  const auto root = matrix_arg(entry("d_root"), name + "['d_root']", -1, 2);
  if (J < 0) J = entry("d_angle").ndim() == 2 ? static_cast<int>(entry("d_angle").shape(1)) : 0;
  const auto len = matrix_arg(entry("d_length"), name + "['d_length']", root.rows(), J);
  const auto ratio = matrix_arg(entry("length_ratio"), name + "['length_ratio']", root.rows(), J);
  const auto ang = matrix_arg(entry("d_angle"), name + "['d_angle']", root.rows(), J);
  std::vector<PoseDifference> out(root.rows());
  for (Eigen::Index f = 0; f < root.rows(); ++f) {
    out[f].d_root = root.row(f).transpose();
    out[f].d_length = len.row(f).transpose();
    out[f].length_ratio = ratio.row(f).transpose();
    out[f].d_angle = ang.row(f).transpose();
  }
  return out;
}

}  // namespace toonsynth::bind
