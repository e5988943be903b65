"""Add-on tests run inside Blender (scripts/test starts blender -b --factory-startup)."""
import atexit
import os
import shutil
import subprocess
import sys
import tempfile

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SHARED_DATA = os.path.join(os.path.dirname(ROOT), "shared", "data")
# The add-on loads the module of the build under test (scripts/test sets it; else the checkout's ./build).
os.environ.setdefault("TOONSYNTH_BUILD_DIR", os.path.join(ROOT, "build"))


def run_blender_under_xvfb(blend, script, args, timeout_s):
    """Blender with its UI on a virtual screen, driven by script: (exit status, output). Started in its own
    session, so that a run past timeout_s is killed whole (Blender and its Xvfb): never left spinning."""
    import bpy
    proc = subprocess.Popen(["xvfb-run", "-a", "-s", "-screen 0 1400x1100x24", bpy.app.binary_path, "--factory-startup",
                             "--enable-event-simulate", blend, "--python", script, "--", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        log, _ = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, 9)
        log, _ = proc.communicate()
    return proc.returncode, log


def _assemble_addon():
    """The add-on laid out as Blender loads it (scripts/assemble_addon, the layout scripts/package_addon
    zips), linked to this checkout in a temporary folder: the folder that holds the package toonsynth/."""
    folder = tempfile.mkdtemp(prefix="toonsynth-addon-")
    atexit.register(shutil.rmtree, folder, True)
    subprocess.run([os.path.join(ROOT, "scripts", "assemble_addon"), "--link", folder], check=True)
    return folder


# One assembly per process (the pytest session, or a script that imports this); the Blenders a test
# starts get ADDON_DIR or HEADLESS.
ADDON_DIR = _assemble_addon()
HEADLESS = os.path.join(ADDON_DIR, "toonsynth", "blender", "headless.py")
if ADDON_DIR not in sys.path:
    sys.path.insert(0, ADDON_DIR)
sys.path.append(os.path.join(ROOT, "tests"))  # the test data generators, `testdata`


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
