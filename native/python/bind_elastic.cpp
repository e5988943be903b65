#include "bind_common.hpp"
#include "bind_stages.hpp"

namespace toonsynth::bind {

// Not bound yet: the elastic stage is still being written.
void bind_elastic(py::module_& m) {}

}  // namespace toonsynth::bind
