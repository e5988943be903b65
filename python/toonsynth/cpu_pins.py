"""Pins the kernels numpy and OpenBLAS pick by CPU, so results are the same bytes on every machine.

numpy and OpenBLAS choose SIMD kernels when they load, from the CPU they find, and the AVX-512 ones
round differently from the AVX2 ones: numpy's sin, cos, exp, log, power and arctan2 on float64 go to
SVML on an AVX-512 CPU (glibc's libm otherwise), and OpenBLAS runs its SkylakeX gemm/gemv kernels
there (Haswell/Zen ones on an AVX2 EPYC). Every machine of the class ToonSynth targets has AVX2 + FMA, so the
pins ask both libraries for their AVX2 kernels everywhere. (OpenCV is pinned by the native module
itself, see native/src/cpu_pins.cpp; the C++ core's own code is fixed at compile time by TOONSYNTH_ARCH.)

The variables only work before numpy is first imported in the process: toonsynth's __init__ calls
pin() first thing; a host that imported numpy before toonsynth (a Blender add-on, a script) gets
whatever numpy picked, and numpy_pinned() says whether that is the AVX2 set.
"""
import os
import sys

# numpy's dispatch names for the AVX-512 families it has kernels for.
NUMPY_AVX512 = "AVX512F AVX512CD AVX512_SKX AVX512_CLX AVX512_CNL AVX512_ICL"


def cpu_flags(cpuinfo="/proc/cpuinfo"):
    """The CPU's feature flags (Linux /proc/cpuinfo), empty when unreadable."""
    try:
        with open(cpuinfo) as f:
            for line in f:
                if line.startswith("flags"):
                    return set(line.split(":", 1)[1].split())
    except OSError:
        pass
    return set()


def pin(environ=None, flags=None):
    """Sets the variables (without overriding ones the user set). Returns what it set."""
    environ = os.environ if environ is None else environ
    flags = cpu_flags() if flags is None else flags
    wanted = {}
    if {"avx2", "fma"} <= flags:
        wanted["OPENBLAS_CORETYPE"] = "Haswell"  # OpenBLAS's AVX2 + FMA kernel set
    if "avx512f" in flags:
        # Only where the CPU has them: numpy warns at import when asked to disable absent features.
        wanted["NPY_DISABLE_CPU_FEATURES"] = NUMPY_AVX512
    done = {}
    for k, v in wanted.items():
        if k not in environ:
            environ[k] = v
            done[k] = v
    return done


def numpy_pinned():
    """Whether the loaded numpy dispatches no AVX-512 kernels (True before numpy is imported)."""
    if "numpy" not in sys.modules:
        return True
    from numpy.core._multiarray_umath import __cpu_features__ as features
    return not any(features.get(f, False) for f in NUMPY_AVX512.split())
