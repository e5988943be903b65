"""ToonSynth for Blender: hand-colored cartoon animation from mocap and a few painted frames.

The add-on holds everything that needs bpy; the pipeline itself is the bpy-free package bundled
as `core` (python/toonsynth in the checkout) with its compiled module.
"""
bl_info = {
    "name": "ToonSynth",
    "author": "ToonSynth developers",
    "version": (0, 1, 0),
    "blender": (3, 4, 0),
    "location": "3D Viewport > Sidebar > ToonSynth",
    "description": "Example-based synthesis of hand-colored cartoon animation from skeletal motion",
    "category": "Animation",
}

from . import native_status  # noqa: E402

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
