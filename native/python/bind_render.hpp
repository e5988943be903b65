// Conversions shared by bind_render.cpp and bind_rectified_synthesis.cpp: a painted frame's layers and
// one target frame's vote from Python arguments.
#pragma once

#include <memory>
#include <vector>

#include "bind_common.hpp"
#include "toonsynth/render.hpp"

namespace toonsynth::bind {

// One painted exemplar frame's layers as the renderer samples them (built once per frame, shared by
// every target frame that votes for it: no per-frame copies).
struct PaintedFrame {
  std::vector<ExemplarLayer> layers;
};

// target_guides' vote arguments (see its docstring) as VotedFrames; ValueError naming the argument.
VotedFrames voted_frames_from_python(const PuppetPoser& p, const std::vector<double>& weights,
                                     const py::sequence& source_joints, const py::sequence& meshes,
                                     const py::object& residuals, const py::object& textures, const py::object& crops,
                                     const py::object& painted, const py::object& layer_weights);

}  // namespace toonsynth::bind
