// Conversions shared by bind_puppet.cpp, bind_registration.cpp and bind_elastic.cpp (Python layer
// dicts -> Puppet, image views).
#pragma once

#include <vector>

#include "bind_common.hpp"
#include "bind_mesh.hpp"
#include "toonsynth/puppet.hpp"

namespace toonsynth::bind {

// An H x W or H x W x C array as a read-only cv::Mat over its own buffer (no copy: the per-frame
// layers of registration and of the residual stage are large). The array, or its C-contiguous copy
// when it is not contiguous, is appended to `keep`, which must outlive every use of the view; the
// caller must not write to the array meanwhile (the native side only reads it). Same checks and
// errors as mat_from_array.
cv::Mat mat_view_from_array(const py::array& a, const std::string& name, int min_channels, int max_channels,
                            std::vector<py::array>& keep);

// A Puppet from (height, width, layers, junctions, joint_count); each layer a dict with "name",
// "rgba" (H x W x 4 uint8), optional "labels" (H x W int32), "depth", "attachments" [(joint, x, y)];
// each junction a tuple (layer_a, layer_b, (xa, ya), (xb, yb)). Validated (ValueError on bad input).
Puppet puppet_from_python(int height, int width, const py::list& layers, const py::list& junctions, int joint_count);

}  // namespace toonsynth::bind
