import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
# The build folder whose module and programs the tests run (scripts/test sets it to the build it just
# made): TOONSYNTH_BUILD_DIR, else the checkout's ./build. toonsynth's loader reads the same variable.
BUILD = os.path.abspath(os.environ.setdefault("TOONSYNTH_BUILD_DIR", os.path.join(ROOT, "build")))
sys.path.insert(0, os.path.join(ROOT, "python"))
sys.path.insert(1, os.path.join(ROOT, "tests"))  # the test data generators, `testdata`
SHARED_DATA = os.path.join(os.path.dirname(ROOT), "shared", "data")

# Imported before any test module imports numpy: toonsynth pins numpy's and OpenBLAS's CPU-dependent
# kernels as the pipeline gets them (toonsynth/cpu_pins.py).
import toonsynth  # noqa: E402,F401
