#include "bind_common.hpp"
#include "bind_stages.hpp"

namespace toonsynth::bind {

// Not bound yet: the render stage is still being written.
void bind_render(py::module_& m) {}

}  // namespace toonsynth::bind
