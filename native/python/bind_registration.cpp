#include "bind_common.hpp"
#include "bind_stages.hpp"

namespace toonsynth::bind {

// Not bound yet: the registration stage is still being written.
void bind_registration(py::module_& m) {}

}  // namespace toonsynth::bind
