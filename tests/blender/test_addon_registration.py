import os

import bpy


def test_addon_enables_and_disables_cleanly(addon):
    import addon_utils
    assert addon.bl_info["blender"] <= bpy.app.version
    addon_utils.disable("toonsynth", default_set=True)
    assert "toonsynth" not in bpy.context.preferences.addons
    mod = addon_utils.enable("toonsynth", default_set=True)
    assert mod is not None and "toonsynth" in bpy.context.preferences.addons


def test_compiled_core_loads_inside_blender(addon):
    from toonsynth.blender import native_status
    assert native_status.native_error() is None
    from toonsynth import _native
    assert _native.python_version.split(".")[:2] == [str(v) for v in __import__("sys").version_info[:2]]


def test_the_pipeline_has_one_name_inside_blender_and_outside(addon):
    """The enabled add-on is the pipeline package itself: its Blender part uses toonsynth.job, the module
    a plain python3 imports by that name from the same file, and no pipeline file is loaded twice."""
    import subprocess
    import sys

    import toonsynth
    import toonsynth.job
    from conftest import ROOT
    from toonsynth.blender import panel_job
    assert addon is toonsynth
    assert panel_job.parse_job is toonsynth.job.parse_job
    outside = subprocess.run(["/usr/bin/python3", "-c", "import toonsynth.job; print(toonsynth.job.__file__)"],
                             env=dict(os.environ, PYTHONPATH=os.path.join(ROOT, "python")),
                             capture_output=True, text=True, check=True).stdout.strip()
    assert os.path.realpath(toonsynth.job.__file__) == os.path.realpath(outside)
    loaded = {}
    for name, m in list(sys.modules.items()):
        f = getattr(m, "__file__", None)
        if f and (name == "toonsynth" or name.startswith("toonsynth.")):
            loaded.setdefault(os.path.realpath(f), []).append(name)
    assert {f: names for f, names in loaded.items() if len(names) > 1} == {}
    assert "toonsynth.job" in loaded[os.path.realpath(outside)]
