"""ToonSynth: example-based synthesis of hand-colored cartoon animation (Dvorožňák et al. 2018).

The bpy-free core: job files, puppet files, orchestration of the native stages, CLI
(`python3 -m toonsynth`). Blender code lives in the add-on, never here.
"""
import os as _os

# Idle OpenMP threads sleep instead of spinning: frames render on worker threads side by side, and
# spinning barriers of one frame's stage would steal the cores the other frame needs.
_os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

# numpy and OpenBLAS pick their kernels by CPU when they load: pinned before anything imports numpy.
from . import cpu_pins as _cpu_pins  # noqa: E402

_cpu_pins.pin()

from ._loader import NativeModuleError, load_native  # noqa: E402

__version__ = "0.1.0"

_native = load_native()
