// The target-frame stage's vote from Python arguments, shared with the rectified-synthesis binding.
#pragma once

#include <vector>

#include "bind_common.hpp"
#include "toonsynth/target_frame.hpp"

namespace toonsynth::bind {

// target_guides' vote arguments (see its docstring) as VotedFrames; ValueError naming the argument.
VotedFrames voted_frames_from_python(const PuppetPoser& p, const std::vector<double>& weights,
                                     const py::sequence& source_joints, const py::sequence& meshes,
                                     const py::object& residuals, const py::object& textures, const py::object& crops,
                                     const py::object& painted, const py::object& layer_weights);

}  // namespace toonsynth::bind
