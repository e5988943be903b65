#include "bind_common.hpp"
#include "bind_stages.hpp"

namespace toonsynth::bind {

// Not bound yet: the synthesis stage is still being written.
void bind_synthesis(py::module_& m) {}

}  // namespace toonsynth::bind
