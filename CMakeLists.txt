cmake_minimum_required(VERSION 3.18)
# The version is written once: bl_info["version"] of the add-on package (python/toonsynth/__init__.py).
file(STRINGS "${CMAKE_CURRENT_SOURCE_DIR}/python/toonsynth/__init__.py" _toonsynth_version REGEX "\"version\": \\(")
string(REGEX REPLACE ".*\\(([0-9]+), *([0-9]+), *([0-9]+)\\).*" "\\1.\\2.\\3" _toonsynth_version "${_toonsynth_version}")
set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/python/toonsynth/__init__.py")
project(toonsynth VERSION ${_toonsynth_version} LANGUAGES CXX)

# Release by default: the hot stages are the product.
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)

# The instruction set the build targets. A fixed baseline gives the same bytes on every CPU that runs the
# build (the AVX2 EPYC and the AVX-512 Xeon alike): vector widths, and so the order of every vectorised sum,
# are fixed at compile time. "native" tunes for the building CPU: faster on some, but frames are then
# byte-identical only on that CPU model, and the binary may not start on an older one.
set(TOONSYNTH_ARCH "x86-64-v3" CACHE STRING "x86-64-v2, x86-64-v3 (default; portable, CPU-independent results) or native (this CPU only)")
set_property(CACHE TOONSYNTH_ARCH PROPERTY STRINGS x86-64-v2 x86-64-v3 native)
if(NOT TOONSYNTH_ARCH MATCHES "^(x86-64-v2|x86-64-v3|native)$")
  message(FATAL_ERROR "TOONSYNTH_ARCH: '${TOONSYNTH_ARCH}' is not one of x86-64-v2, x86-64-v3, native")
endif()
option(TOONSYNTH_BUILD_TESTS "Build GoogleTest unit tests" ON)
option(TOONSYNTH_BUILD_BENCH "Build Google Benchmark targets" ON)

# Debian's interpreter, the one Debian's Blender 3.4.1 embeds: never whatever python3 is first on PATH.
set(Python_EXECUTABLE /usr/bin/python3 CACHE FILEPATH "Python the module is built for")
find_package(Python 3.11 EXACT REQUIRED COMPONENTS Interpreter Development.Module)
find_package(pybind11 CONFIG REQUIRED)
find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_package(OpenCV 4 REQUIRED COMPONENTS core imgproc ximgproc optflow video)
# Debian's OpenImageIO CMake config references tool binaries and Python bindings that other
# packages ship; pkg-config names just the library.
find_package(PkgConfig REQUIRED)
pkg_check_modules(OIIO REQUIRED IMPORTED_TARGET OpenImageIO)
find_package(OpenMP REQUIRED)

add_compile_options(-Wall -Wextra -Wno-unused-parameter
                    # no fused multiply-add contraction: frames stay byte-identical across builds
                    -ffp-contract=off)
# -mtune=generic: tuning changes instruction choice and scheduling, never results, but keep it fixed too.
add_compile_options(-march=${TOONSYNTH_ARCH})
if(NOT TOONSYNTH_ARCH STREQUAL "native")
  add_compile_options(-mtune=generic)
endif()

if(TOONSYNTH_BUILD_TESTS)
  enable_testing()
endif()
add_subdirectory(native)
