#include "bind_common.hpp"
#include "bind_stages.hpp"

namespace toonsynth::bind {

// Not bound yet: the blend stage is still being written.
void bind_blend(py::module_& m) {}

}  // namespace toonsynth::bind
