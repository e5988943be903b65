// The raster stage's result as Python sees it, shared with the target-frame binding.
#pragma once

#include "bind_common.hpp"
#include "toonsynth/raster.hpp"

namespace toonsynth::bind {

// {rgba: (H, W, 4) float32 straight, labels: (H, W) int32}
py::dict result_dict(const RenderResult& r);

}  // namespace toonsynth::bind
