// Conversions shared by bind_puppet.cpp and bind_registration.cpp (Python layer dicts -> Puppet).
#pragma once

#include "bind_common.hpp"
#include "toonsynth/puppet.hpp"

namespace toonsynth::bind {

// A V x 2 float64 array (V = rows, or any when rows < 0) as Vertices.
Vertices vertices_from_array(const py::array& a, const std::string& name, py::ssize_t rows = -1);

// A Puppet from (height, width, layers, junctions, joint_count); each layer a dict with "name",
// "rgba" (H x W x 4 uint8), optional "labels" (H x W int32), "depth", "attachments" [(joint, x, y)];
// each junction a tuple (layer_a, layer_b, (xa, ya), (xb, yb)). Validated (ValueError on bad input).
Puppet puppet_from_python(int height, int width, const py::list& layers, const py::list& junctions, int joint_count);

}  // namespace toonsynth::bind
