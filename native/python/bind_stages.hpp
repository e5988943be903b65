// One bind function per paper stage, each defined in bind_<stage>.cpp.
#pragma once

#include <pybind11/pybind11.h>

namespace toonsynth::bind {

void bind_image_io(pybind11::module_& m);
void bind_skeleton(pybind11::module_& m);
void bind_motion(pybind11::module_& m);
void bind_puppet(pybind11::module_& m);
void bind_registration(pybind11::module_& m);
void bind_elastic(pybind11::module_& m);
void bind_blend(pybind11::module_& m);
void bind_posing(pybind11::module_& m);
void bind_raster(pybind11::module_& m);
void bind_guides(pybind11::module_& m);
void bind_target_frame(pybind11::module_& m);
void bind_synthesis(pybind11::module_& m);
void bind_rectified_synthesis(pybind11::module_& m);

inline void bind_all_stages(pybind11::module_& m) {
  bind_skeleton(m);
  bind_motion(m);
  bind_puppet(m);
  bind_registration(m);
  bind_elastic(m);
  bind_blend(m);
  bind_posing(m);
  bind_raster(m);
  bind_guides(m);
  bind_target_frame(m);
  bind_synthesis(m);
  bind_rectified_synthesis(m);
}

}  // namespace toonsynth::bind
