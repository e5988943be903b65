#include "bind_common.hpp"
#include "bind_stages.hpp"

namespace toonsynth::bind {

// Not bound yet: the puppet stage is still being written.
void bind_puppet(py::module_& m) {}

}  // namespace toonsynth::bind
