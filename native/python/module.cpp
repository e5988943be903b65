// toonsynth._native: the compiled core. Each paper stage binds itself in bind_<stage>.cpp.
#include "bind_common.hpp"
#include "bind_stages.hpp"

namespace py = pybind11;

PYBIND11_MODULE(_native, m) {
  m.doc() = "ToonSynth native core: registration, motion search/vote, blending, guided synthesis";
  m.attr("__version__") = TOONSYNTH_VERSION;
  m.attr("python_version") = py::str(PY_VERSION);

  py::class_<toonsynth::bind::CancelFlag>(m, "CancelFlag",
                                          "Thread-safe flag: set() from any thread to cancel a long call")
      .def(py::init<>())
      .def("set", &toonsynth::bind::CancelFlag::set)
      .def("clear", &toonsynth::bind::CancelFlag::clear)
      .def("is_set", &toonsynth::bind::CancelFlag::is_set);
  py::register_exception<toonsynth::Cancelled>(m, "Cancelled");

  toonsynth::bind::bind_image_io(m);
  toonsynth::bind::bind_all_stages(m);
}
