import bpy


def test_addon_enables_and_disables_cleanly(addon):
    import addon_utils
    assert addon.bl_info["blender"] <= bpy.app.version
    addon_utils.disable("toonsynth", default_set=True)
    assert "toonsynth" not in bpy.context.preferences.addons
    mod = addon_utils.enable("toonsynth", default_set=True)
    assert mod is not None and "toonsynth" in bpy.context.preferences.addons


def test_compiled_core_loads_inside_blender(addon):
    from toonsynth import native_status
    assert native_status.native_error() is None
    from toonsynth.core import _native
    assert _native.python_version.split(".")[:2] == [str(v) for v in __import__("sys").version_info[:2]]
