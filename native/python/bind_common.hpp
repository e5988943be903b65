// Shared by the thin bindings: numpy <-> cv::Mat / Eigen conversion with shape and dtype checks,
// and the progress callback + cancel flag every long call takes. No algorithms here.
#pragma once

#include <pybind11/functional.h>
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include <atomic>
#include <cmath>
#include <memory>
#include <Eigen/Core>
#include <opencv2/core.hpp>
#include <string>

#include "toonsynth/progress.hpp"

namespace toonsynth::bind {
namespace py = pybind11;

// Set from any thread (a UI timer, a signal handler); polled by native loops.
struct CancelFlag {
  std::atomic<bool> flag{false};
  void set() { flag = true; }
  void clear() { flag = false; }
  bool is_set() const { return flag.load(); }
};

// Wraps an optional Python callable(fraction) and an optional CancelFlag into a Progress.
// The callable is invoked with the GIL re-acquired (long calls release it).
inline Progress make_progress(const py::object& callback, CancelFlag* cancel) {
  std::function<void(double)> fn;
  if (!callback.is_none()) {
    auto cb = std::make_shared<py::object>(callback);
    fn = [cb](double f) {
      py::gil_scoped_acquire gil;
      (*cb)(f);
    };
  }
  return Progress(fn, cancel ? &cancel->flag : nullptr);
}

// A parameter struct's fields bound read/write under their C++ names, each name written once:
//   def_fields(cls, TOONSYNTH_FIELD(Params, levels), TOONSYNTH_FIELD(Params, stop_push), ...);
#define TOONSYNTH_FIELD(Struct, name) #name, &Struct::name

template <class T>
void def_fields(py::class_<T>&) {}

template <class T, class Member, class... Rest>
void def_fields(py::class_<T>& cls, const char* name, Member T::*member, Rest... rest) {
  cls.def_readwrite(name, member);
  def_fields(cls, rest...);
}

[[noreturn]] inline void fail(const std::string& name, const std::string& what) {
  throw py::value_error(name + ": " + what);
}

inline std::string shape_str(const py::array& a) {
  std::string s = "(";
  for (py::ssize_t i = 0; i < a.ndim(); ++i) s += (i ? ", " : "") + std::to_string(a.shape(i));
  return s + (a.ndim() == 1 ? ",)" : ")");
}

inline int cv_depth_of(const py::array& a, const std::string& name) {
  if (py::isinstance<py::array_t<uint8_t>>(a)) return CV_8U;
  if (py::isinstance<py::array_t<uint16_t>>(a)) return CV_16U;
  if (py::isinstance<py::array_t<float>>(a)) return CV_32F;
  if (py::isinstance<py::array_t<double>>(a)) return CV_64F;
  if (py::isinstance<py::array_t<int32_t>>(a)) return CV_32S;
  fail(name, "unsupported dtype " + std::string(py::str(a.dtype())) + " (use uint8, uint16, float32)");
}

// An H x W or H x W x C array checked (shape, channels, dtype) and seen as a cv::Mat over its memory
// (made C-contiguous if it was not): valid while `keep` holds that array. No copy.
inline cv::Mat mat_view_from_array(const py::array& a, const std::string& name, int min_channels, int max_channels,
                                   py::array& keep) {
  if (a.ndim() != 2 && a.ndim() != 3)
    fail(name, "expected an H x W or H x W x C image array, got shape " + shape_str(a));
  const int h = static_cast<int>(a.shape(0)), w = static_cast<int>(a.shape(1));
  const int c = a.ndim() == 3 ? static_cast<int>(a.shape(2)) : 1;
  if (h <= 0 || w <= 0) fail(name, "image is empty, shape " + shape_str(a));
  if (c < min_channels || c > max_channels)
    fail(name, "expected " + std::to_string(min_channels) + " to " + std::to_string(max_channels) +
                   " channels, got shape " + shape_str(a));
  const int depth = cv_depth_of(a, name);
  keep = py::array::ensure(a, py::array::c_style);
  return cv::Mat(h, w, CV_MAKETYPE(depth, c), const_cast<void*>(keep.data()));
}

// The same as a copy, so the caller's buffer is never touched and the native side owns its memory
// while the GIL is released.
inline cv::Mat mat_from_array(const py::array& a, const std::string& name, int min_channels = 1,
                              int max_channels = 4) {
  py::array keep;
  return mat_view_from_array(a, name, min_channels, max_channels, keep).clone();
}

inline py::array array_from_mat(const cv::Mat& m) {
  std::vector<py::ssize_t> shape = {m.rows, m.cols};
  if (m.channels() > 1) shape.push_back(m.channels());
  py::dtype dt;
  switch (m.depth()) {
    case CV_8U: dt = py::dtype::of<uint8_t>(); break;
    case CV_16U: dt = py::dtype::of<uint16_t>(); break;
    case CV_32F: dt = py::dtype::of<float>(); break;
    case CV_64F: dt = py::dtype::of<double>(); break;
    case CV_32S: dt = py::dtype::of<int32_t>(); break;
    default: throw std::runtime_error("array_from_mat: unsupported depth");
  }
  py::array out(dt, shape);
  cv::Mat cont = m.isContinuous() ? m : m.clone();
  std::memcpy(out.mutable_data(), cont.data, cont.total() * cont.elemSize());
  return out;
}

// A float64 array of exactly the given shape (-1 = any size), copied as C-contiguous.
inline py::array_t<double, py::array::c_style> checked_f64(const py::array& a, const std::string& name,
                                                            std::initializer_list<py::ssize_t> shape) {
  if (a.ndim() != static_cast<py::ssize_t>(shape.size())) fail(name, "wrong number of dimensions, got shape " + shape_str(a));
  py::ssize_t i = 0;
  for (auto s : shape) {
    if (s >= 0 && a.shape(i) != s) fail(name, "dimension " + std::to_string(i) + " must be " + std::to_string(s) + ", got shape " + shape_str(a));
    ++i;
  }
  if (!py::isinstance<py::array_t<double>>(a) && !py::isinstance<py::array_t<float>>(a) &&
      !py::isinstance<py::array_t<int32_t>>(a) && !py::isinstance<py::array_t<int64_t>>(a))
    fail(name, "expected a numeric array, got dtype " + std::string(py::str(a.dtype())));
  return py::array_t<double, py::array::c_style | py::array::forcecast>::ensure(a);
}

// Pixel coordinates beyond this are a broken input, never a picture: canvases are at most 16384 px,
// and integer pixel lookups of larger values overflow.
constexpr double kMaxCoordinate = 1e6;

inline bool is_coordinate(double v) { return std::isfinite(v) && std::abs(v) <= kMaxCoordinate; }

// One (x, y) point a caller hands in: finite and within kMaxCoordinate.
inline Eigen::Vector2d checked_point(double x, double y, const std::string& name) {
  if (!is_coordinate(x) || !is_coordinate(y))
    fail(name, "point (" + std::to_string(x) + ", " + std::to_string(y) + ") is not finite or beyond +-1e6 px");
  return Eigen::Vector2d(x, y);
}

// Every value of a coordinate array finite and within kMaxCoordinate; with allow_nan, NaN marks a
// missing point (a joint the frame lacks) and only infinities and huge values are refused.
inline void check_coordinates(const double* v, py::ssize_t n, const std::string& name, bool allow_nan = false) {
  for (py::ssize_t i = 0; i < n; ++i)
    if (!is_coordinate(v[i]) && !(allow_nan && std::isnan(v[i])))
      fail(name, "value " + std::to_string(v[i]) + " at flat index " + std::to_string(i) +
                     (allow_nan ? " is infinite or beyond +-1e6 px" : " is not finite or beyond +-1e6 px"));
}

}  // namespace toonsynth::bind
