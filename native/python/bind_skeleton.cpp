#include "bind_common.hpp"
#include "bind_stages.hpp"

namespace toonsynth::bind {

// Not bound yet: the skeleton stage is still being written.
void bind_skeleton(py::module_& m) {}

}  // namespace toonsynth::bind
