"""ToonSynth: example-based synthesis of hand-colored cartoon animation (Dvorožňák et al. 2018).

The bpy-free pipeline: job files, puppet files, orchestration of the native stages, CLI
(`python3 -m toonsynth`). This package is also the Blender add-on: bl_info and register() below load
the Blender part, the sub-package `toonsynth.blender` (source in addon/blender, put in place by
scripts/assemble_addon), only when Blender enables the add-on. Code that needs bpy lives there, never here.
"""
import os as _os

bl_info = {
    "name": "ToonSynth",
    "author": "ToonSynth developers",
    "version": (0, 1, 0),
    "blender": (3, 4, 0),
    "location": "3D Viewport > Sidebar > ToonSynth",
    "description": "Example-based synthesis of hand-colored cartoon animation from skeletal motion",
    "category": "Animation",
}

# Idle OpenMP threads sleep instead of spinning: frames render on worker threads side by side, and
# spinning barriers of one frame's stage would steal the cores the other frame needs.
_os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

# numpy and OpenBLAS pick their kernels by CPU when they load: pinned before anything imports numpy.
from . import cpu_pins as _cpu_pins  # noqa: E402

_cpu_pins.pin()

from ._loader import NativeModuleError, load_native  # noqa: E402

__version__ = "0.1.0"

try:
    _native = load_native()
except NativeModuleError as _native_error:
    # The package still imports, so the add-on registers and shows the message (blender/native_status.py);
    # whatever needs the module (`from . import _native`) gets the same error.
    _missing = str(_native_error)

    def __getattr__(name):
        if name == "_native":
            raise NativeModuleError(_missing)
        raise AttributeError("module %r has no attribute %r" % (__name__, name))


def register():
    from . import blender
    blender.register()


def unregister():
    from . import blender
    blender.unregister()
