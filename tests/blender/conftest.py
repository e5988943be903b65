"""Add-on tests run inside Blender (scripts/test starts blender -b --factory-startup)."""
import os
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
ADDON_DIR = os.path.join(ROOT, "addon")
SHARED_DATA = os.path.join(os.path.dirname(ROOT), "shared", "data")
# The add-on loads the module of the build under test (scripts/test sets it; else the checkout's ./build).
os.environ.setdefault("TOONSYNTH_BUILD_DIR", os.path.join(ROOT, "build"))
if ADDON_DIR not in sys.path:
    sys.path.insert(0, ADDON_DIR)
# The bpy-free test helpers (procedural BVH writer etc.) are importable as plain `toonsynth` too.
if os.path.join(ROOT, "python") not in sys.path:
    sys.path.append(os.path.join(ROOT, "python"))


def enable_addon():
    """Enable the add-on (again): reading factory settings, or another test module, may have disabled it."""
    import addon_utils
    import bpy
    mod = addon_utils.enable("toonsynth", default_set=True, handle_error=None)
    assert mod is not None, "add-on failed to enable"
    assert "toonsynth" in bpy.context.preferences.addons
    return mod


@pytest.fixture(scope="module")
def addon():
    """The add-on, enabled for this test module whatever the modules before it left (each module sets up
    its own add-on state: run any file alone or in the full suite)."""
    return enable_addon()


@pytest.fixture
def clean_scene(addon):
    """An empty scene from factory settings, the add-on enabled again (factory settings disable it)."""
    import bpy
    bpy.ops.wm.read_factory_settings(use_empty=True)
    enable_addon()
    yield bpy.context.scene
