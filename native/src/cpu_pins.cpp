// OpenCV picks SIMD kernels at run time by CPU (SSE4.1, AVX2, AVX-512: dot products, gemm, ECC, blur,
// resize, warps, conversions ...), and the float results differ between them: AVX2's use FMA, AVX-512's
// sum 16 lanes at a time. With its run-time dispatch off, every call runs the baseline kernels the
// library was compiled with (SSE2/SSE3 on Debian), which every x86-64 CPU runs alike, so the same input
// gives the same bytes on every machine. Measured cost: docs/benchmarks.md ("Portable build").
//
// Compiled into each program and module that links toonsynth_core (native/CMakeLists.txt), so the
// switch is made when it loads, before any stage runs. The setting is process-wide (a host's cv2 shares
// the library and so gets the same kernels, which keeps its results CPU-independent too).
#include <opencv2/core/utility.hpp>

namespace {
struct OpenCvBaselineKernels {
  OpenCvBaselineKernels() { cv::setUseOptimized(false); }
} const opencv_baseline_kernels;
}  // namespace
