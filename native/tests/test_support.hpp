// Small helpers shared by the C++ tests.
#pragma once

#include <omp.h>

#include <stdexcept>
#include <string>
#include <utility>

namespace toonsynth::testing {

// The message of the std::invalid_argument a call throws, "no error" when it returns.
template <typename Call>
std::string error_message(Call&& call) {
  try {
    std::forward<Call>(call)();
  } catch (const std::invalid_argument& e) {
    return e.what();
  }
  return "no error";
}

// The call's result with OpenMP limited to `threads`, the previous limit restored afterwards.
template <typename Call>
auto on_threads(int threads, Call&& call) {
  struct Restore {
    int threads;
    ~Restore() { omp_set_num_threads(threads); }
  } restore{omp_get_max_threads()};
  omp_set_num_threads(threads);
  return std::forward<Call>(call)();
}

}  // namespace toonsynth::testing
