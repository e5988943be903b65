# One stage, one header, one source, one test, one bench: files are picked up by name.
file(GLOB TOONSYNTH_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/*.cpp)
list(REMOVE_ITEM TOONSYNTH_SOURCES ${CMAKE_CURRENT_SOURCE_DIR}/src/cpu_pins.cpp)
add_library(toonsynth_core STATIC ${TOONSYNTH_SOURCES})
# Compiled into every program and module that links the core (not archived: its static initializer
# must run in each of them, whichever of the core's objects they pull in).
target_sources(toonsynth_core INTERFACE ${CMAKE_CURRENT_SOURCE_DIR}/src/cpu_pins.cpp)
target_include_directories(toonsynth_core PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(toonsynth_core PUBLIC Eigen3::Eigen ${OpenCV_LIBS} PkgConfig::OIIO OpenMP::OpenMP_CXX)
target_include_directories(toonsynth_core SYSTEM PUBLIC ${OpenCV_INCLUDE_DIRS})

# Python module toonsynth._native, written into BUILD/python/toonsynth (TOONSYNTH_BUILD_DIR=BUILD loads it).
file(GLOB TOONSYNTH_BINDINGS CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/python/*.cpp)
# NO_EXTRAS: no LTO (it tripled link time on 2 cores for no measured gain; hot loops live in toonsynth_core).
pybind11_add_module(_native NO_EXTRAS ${TOONSYNTH_BINDINGS})
target_link_libraries(_native PRIVATE toonsynth_core)
set_target_properties(_native PROPERTIES
  LIBRARY_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR}/python/toonsynth)
# The checkout's own build folder (./build) also publishes it into python/toonsynth, so the checkout
# imports as it is (scripts/link_addon, scripts/toonsynth); other build folders leave the source tree alone.
# Copied under a temporary name and renamed: a running process that has the old file mapped keeps it.
if(PROJECT_BINARY_DIR STREQUAL "${PROJECT_SOURCE_DIR}/build")
  add_custom_command(TARGET _native POST_BUILD
    COMMAND ${CMAKE_COMMAND} -E copy $<TARGET_FILE:_native> ${PROJECT_SOURCE_DIR}/python/toonsynth/$<TARGET_FILE_NAME:_native>.tmp
    COMMAND ${CMAKE_COMMAND} -E rename ${PROJECT_SOURCE_DIR}/python/toonsynth/$<TARGET_FILE_NAME:_native>.tmp
                                       ${PROJECT_SOURCE_DIR}/python/toonsynth/$<TARGET_FILE_NAME:_native>
    VERBATIM)
endif()
target_compile_definitions(_native PRIVATE TOONSYNTH_VERSION="${PROJECT_VERSION}")

# Command-line programs: native/tools/<name>.cpp -> build/bin/<name>
find_package(PNG REQUIRED)
file(GLOB TOONSYNTH_TOOLS CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/tools/*.cpp)
foreach(tool_src ${TOONSYNTH_TOOLS})
  get_filename_component(tool ${tool_src} NAME_WE)
  add_executable(${tool} ${tool_src})
  # --as-needed: a tool only loads the shared libraries it calls (OpenImageIO alone costs ~0.7 s per start)
  target_link_options(${tool} PRIVATE -Wl,--as-needed)
  target_link_libraries(${tool} PRIVATE toonsynth_core PNG::PNG)
  set_target_properties(${tool} PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR}/bin)
endforeach()

if(TOONSYNTH_BUILD_TESTS)
  find_package(GTest REQUIRED)
  include(GoogleTest)
  file(GLOB TOONSYNTH_TESTS CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/tests/*.cpp)
  add_executable(toonsynth_tests ${TOONSYNTH_TESTS})
  target_link_libraries(toonsynth_tests PRIVATE toonsynth_core GTest::gtest GTest::gtest_main)
  set_target_properties(toonsynth_tests PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR}/bin)
  gtest_discover_tests(toonsynth_tests DISCOVERY_TIMEOUT 60)
endif()

if(TOONSYNTH_BUILD_BENCH)
  find_package(benchmark REQUIRED)
  file(GLOB TOONSYNTH_BENCHES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/bench/*.cpp)
  foreach(bench_src ${TOONSYNTH_BENCHES})
    get_filename_component(bench ${bench_src} NAME_WE)
    add_executable(${bench} ${bench_src})
    target_link_libraries(${bench} PRIVATE toonsynth_core benchmark::benchmark benchmark::benchmark_main)
    set_target_properties(${bench} PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR}/bench)
  endforeach()
endif()
