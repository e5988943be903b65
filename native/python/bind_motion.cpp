#include "bind_common.hpp"
#include "bind_stages.hpp"

namespace toonsynth::bind {

// Not bound yet: the motion stage is still being written.
void bind_motion(py::module_& m) {}

}  // namespace toonsynth::bind
