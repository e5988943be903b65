"""Run by test_ui_operators under Xvfb: Blender with its UI and a .blend whose ToonSynth settings are
ready to synthesize (analysis cached). Enables the add-on, then, driven by timers as a user would:
1. Synthesize from the panel (the modal operator: the job's child process, timer, progress), to completion;
2. Synthesize a fresh sequence (TIFF) and press Esc after its first frame (the other frames are held in
   the child process until the modal operator has seen Esc, so the cancel lands mid-run on any machine):
   cancelled;
3. Preview the PNG sequence in an Image Editor, open the sidebar's ToonSynth tab, save a screenshot.
What the panel said after 1 and 2 goes to OUT.json; then Blender quits.

    blender --factory-startup --enable-event-simulate SCENE.blend --python ui_screenshot.py -- OUT.png ADDON_DIR
"""
import json
import os
import sys
import threading

import bpy

OUT, ADDON_DIR = sys.argv[sys.argv.index("--") + 1:][:2]
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from ui_driver import (after as _next, enable_addon, invoke_modal, open_toonsynth_tab, screenshot,  # noqa: E402
                       settings as _settings, view3d as _view3d, window as _window)

enable_addon(ADDON_DIR)
RESULT = {}
ESC_SEEN = threading.Event()  # set on the main thread once the modal operator has taken Esc
HOLD = []


def _output():
    s = _settings()
    return os.path.join(bpy.path.abspath(s.output_dir), "out", s.targets[0].action.name)


def synthesize():
    invoke_modal("synthesize", then=after_synthesis)


def after_synthesis():
    RESULT["synthesized"] = _settings().status
    folder = _output()
    RESULT["png_files"] = sorted(os.listdir(folder)) if os.path.isdir(folder) else []
    s = _settings()
    s.output_format, s.frame_range = "TIFF8", ""  # a fresh sequence: every frame still to do
    # The run's frames are made in the job's child process: the same hold there (child_gate), released
    # by a file made when the modal operator has taken Esc.
    HOLD.append(_hold_in_the_child())
    invoke_modal("synthesize")
    _next(press_esc_after_first_frame)


def _hold_in_the_child():
    import tempfile
    here = os.path.dirname(os.path.abspath(__file__))
    flag = os.path.join(tempfile.mkdtemp(), "esc-seen")
    from toonsynth import job_process
    core = job_process._package()[0]  # the folder the child imports the core package from
    saved = {k: os.environ.get(k) for k in ("PYTHONPATH", "TOONSYNTH_TEST_HOLD_UNTIL")}
    os.environ["PYTHONPATH"] = os.pathsep.join([os.path.join(here, "child_gate"), core])
    os.environ["TOONSYNTH_TEST_HOLD_UNTIL"] = flag
    RESULT["_flag"] = flag

    def undo():
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    return undo


def press_esc_after_first_frame():
    folder = _output()
    if not (os.path.isdir(folder) and any(f.endswith(".tif") for f in os.listdir(folder))):
        return 0.02  # the run cannot end before Esc: its other frames are held
    view3d = _view3d()[0]
    x, y = view3d.x + view3d.width // 2, view3d.y + view3d.height // 2
    _window().event_simulate(type="ESC", value="PRESS", x=x, y=y)
    _next(wait_cancelled, 0.01)


def wait_cancelled():
    if _settings().running:
        if _settings().status.startswith("Cancelling"):  # Esc reached the modal operator
            RESULT["esc_seen"] = True
            ESC_SEEN.set()
            open(RESULT["_flag"], "w").close()
        return 0.03
    HOLD.pop()()
    RESULT["cancelled"] = _settings().status
    RESULT["tif_files"] = sorted(os.listdir(_output()))
    s = _settings()
    s.output_format, s.frame_range = "PNG8", "1-2"
    _next(preview)


def preview():
    view3d = _view3d()[0]
    view3d.spaces.active.show_region_ui = True
    with bpy.context.temp_override(window=_window(), area=view3d):
        bpy.ops.toonsynth.preview(show_in="BOTH")
    _next(open_tab, 0.5)


def open_tab():
    """The sidebar's ToonSynth tab, the armatures framed, the preview zoomed in; then the screenshot."""
    win = _window()
    open_toonsynth_tab()
    view3d, region, _ = _view3d()
    for obj in bpy.context.view_layer.objects:
        obj.select_set(obj.type == "ARMATURE")
    with bpy.context.temp_override(window=win, area=view3d, region=region):
        bpy.ops.view3d.view_selected()
    for area in win.screen.areas:
        if area.type == "IMAGE_EDITOR":
            region = next(r for r in area.regions if r.type == "WINDOW")
            with bpy.context.temp_override(window=win, area=area, region=region):
                bpy.ops.image.view_zoom_ratio(ratio=3.0)
    _next(shoot, 1.0)


def shoot():
    screenshot(OUT)
    with open(os.path.splitext(OUT)[0] + ".json", "w") as f:
        json.dump(RESULT, f)
    bpy.ops.wm.quit_blender()


_next(synthesize, 1.0)
