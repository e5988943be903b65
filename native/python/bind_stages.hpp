// One bind function per paper stage, each defined in bind_<stage>.cpp.
#pragma once

#include <pybind11/pybind11.h>

namespace toonsynth::bind {

// The type of every stage's bind function: one declaration for all of them.
using BindStage = void(pybind11::module_& m);
BindStage bind_image_io, bind_skeleton, bind_motion, bind_puppet, bind_registration, bind_elastic, bind_blend,
    bind_posing, bind_raster, bind_guides, bind_target_frame, bind_synthesis, bind_rectified_synthesis;

// In the order of the paper's stages; a later stage's bindings may name an earlier stage's types.
inline void bind_all_stages(pybind11::module_& m) {
  for (auto bind_stage : {bind_skeleton, bind_motion, bind_puppet, bind_registration, bind_elastic, bind_blend,
                          bind_posing, bind_raster, bind_guides, bind_target_frame, bind_synthesis,
                          bind_rectified_synthesis})
    bind_stage(m);
}

}  // namespace toonsynth::bind
