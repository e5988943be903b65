"""The Blender part of the ToonSynth add-on: everything that needs bpy (operators, panel, painting,
BVH import through Blender, the headless entry point).

Installed as the sub-package `toonsynth.blender` of the pipeline package `toonsynth` (python/toonsynth
in the checkout), whose register()/unregister() call the ones here; scripts/assemble_addon puts the two
together. The pipeline is imported relatively (`from ..job import ...`): it is `toonsynth.job` here as
outside Blender, and the imports still hold where Blender names the add-on package otherwise (4.2+
extensions load it as bl_ext.<repository>.toonsynth).
"""
from . import native_status  # noqa: F401

_modules = []


def _submodules():
    # Imported lazily so a missing compiled module still lets the add-on register and explain itself.
    from . import background, bvh_import, operators, panel, properties
    from . import painting, paint_panel, results, review  # Grease Pencil path: paint, review, results
    return [background, properties, bvh_import, operators, panel, painting, review, results, paint_panel]


def register():
    global _modules
    _modules = _submodules()
    for m in _modules:
        m.register()


def unregister():
    for m in reversed(_modules):
        m.unregister()
    _modules.clear()
