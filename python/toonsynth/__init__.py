"""ToonSynth: example-based synthesis of hand-colored cartoon animation (Dvorožňák et al. 2018).

The bpy-free core: job files, puppet files, orchestration of the native stages, CLI
(`python3 -m toonsynth`). Blender code lives in the add-on, never here.
"""
from ._loader import NativeModuleError, load_native

__version__ = "0.1.0"

_native = load_native()
