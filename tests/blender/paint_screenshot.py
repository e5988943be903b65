"""Run by test_painting under Xvfb: Blender with its UI and a .blend with the Grease Pencil painting, its
analysis and synthesized frames. Driven by timers as a user would:
1. the camera view in Grease Pencil draw mode with the ToonSynth tab open -> OUT_DIR/painting.png;
2. Export Exemplar from Grease Pencil from the panel (modal: worker thread, progress), each layer slowed
   down so that Esc lands mid-export: cancelled, only complete frames left; then once to the end;
3. Review Registration of the second painted frame in an Image Editor -> OUT_DIR/review.png;
4. Show Results in Scene, camera view at the target's second frame -> OUT_DIR/results.png.
What the panel said goes to OUT_DIR/paint.json; then Blender quits.

    blender --factory-startup --enable-event-simulate SCENE.blend --python paint_screenshot.py -- OUT_DIR ADDON_DIR
"""
import json
import os
import sys
import time

import bpy

OUT_DIR, ADDON_DIR = sys.argv[sys.argv.index("--") + 1:][:2]
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from ui_driver import (after as _next, enable_addon, invoke_modal, open_toonsynth_tab, screenshot,  # noqa: E402
                       settings as _settings, view3d as _view3d, window as _window)

enable_addon(ADDON_DIR)
RESULT = {}


def _shoot(name):
    screenshot(os.path.join(OUT_DIR, name))


def show_sidebar():
    _view3d()[0].spaces.active.show_region_ui = True
    _next(open_tab, 1.0)


def open_tab():
    """Camera view, the painting selected in Draw mode, then the sidebar's ToonSynth tab."""
    win = _window()
    view3d, region, sidebar = _view3d()
    view3d.spaces.active.region_3d.view_perspective = "CAMERA"
    with bpy.context.temp_override(window=win, area=view3d, region=region):
        bpy.ops.view3d.view_center_camera()
    gp = bpy.data.objects["ToonSynth Painting"]
    for o in bpy.context.view_layer.objects:
        o.select_set(o == gp)
        if o.name.startswith("ToonSynth Result"):
            o.hide_set(True)
    bpy.context.view_layer.objects.active = gp
    with bpy.context.temp_override(window=win, area=view3d, region=region):
        bpy.ops.object.mode_set(mode="PAINT_GPENCIL")
    bpy.context.scene.frame_set(1)
    _next(wheel_tabs, 1.0)


def wheel_tabs():
    open_toonsynth_tab()
    _next(scroll_to_paint_panels, 0.5)


def scroll_to_paint_panels():
    """Scroll the sidebar past the main panel to the Grease Pencil panels."""
    win = _window()
    view3d, region, sidebar = _view3d()
    x, y = sidebar.x + sidebar.width // 2, sidebar.y + sidebar.height // 2
    win.event_simulate(type="MOUSEMOVE", value="NOTHING", x=x, y=y)
    for _ in range(40):
        win.event_simulate(type="WHEELDOWNMOUSE", value="PRESS", x=x, y=y)
    _next(shoot_painting, 1.5)


def shoot_painting():
    _shoot("painting.png")
    with bpy.context.temp_override(window=_window(), area=_view3d()[0]):
        bpy.ops.object.mode_set(mode="OBJECT")
    from toonsynth.blender import painting
    raster = painting.rasterize_files

    def slow(items, width, height, workers, on_written, cancel, *a):
        # Esc must land mid-export on a busy machine: each written file is taken in slowly until then.
        held = lambda path: (time.sleep(0.5) if not cancel.is_set() else None, on_written(path))
        return raster(items, width, height, workers, held, cancel, *a)
    painting.rasterize_files = slow
    painting.rasterize_files.original = raster
    invoke_modal("export_gp_exemplar")
    RESULT["started"] = time.monotonic()
    _next(press_esc_after_first_frame, 0.05)


def _exemplar():
    return bpy.path.abspath(_settings().exemplar_dir)


def press_esc_after_first_frame():
    s = _settings()
    if s.status.startswith("Export: frame "):  # progress, not the "reading" steps before it
        RESULT.setdefault("progress_seen", s.status)
    folder = _exemplar()
    fresh = [d for d in os.listdir(folder) if d.isdigit() and os.path.getmtime(os.path.join(folder, d)) > RESULT["t_stamp"]]
    if not fresh:
        # A guard against a hang, not a timing: the export's processes run at the lowest priority and
        # wait for any other work on the machine (a loaded 2-core machine took over a minute).
        if time.monotonic() - RESULT["started"] > 300:
            raise RuntimeError("no exported frame after 300 s")
        return 0.02
    view3d = _view3d()[0]
    _window().event_simulate(type="ESC", value="PRESS", x=view3d.x + view3d.width // 2, y=view3d.y + view3d.height // 2)
    RESULT["esc"] = time.monotonic()
    _next(wait_cancelled, 0.01)


def wait_cancelled():
    if _settings().running:
        if time.monotonic() - RESULT["esc"] > 30:
            raise RuntimeError("export still running 30 s after Esc")
        return 0.03
    from toonsynth.blender import painting
    painting.rasterize_files = painting.rasterize_files.original
    RESULT["cancelled"] = _settings().status
    RESULT["cancel_s"] = time.monotonic() - RESULT["esc"]
    RESULT["after_cancel"] = sorted(os.listdir(_exemplar()))
    invoke_modal("export_gp_exemplar", then=after_export)


def after_export():
    RESULT["exported"] = _settings().status
    with bpy.context.temp_override(window=_window(), area=_view3d()[0]):
        bpy.ops.toonsynth.review_registration(step=1)
    for area in _window().screen.areas:
        if area.type == "IMAGE_EDITOR":
            region = next(r for r in area.regions if r.type == "WINDOW")
            with bpy.context.temp_override(window=_window(), area=area, region=region):
                bpy.ops.image.view_zoom_ratio(ratio=3.0)
    RESULT["review"] = bpy.context.scene.toonsynth_review.report
    _next(shoot_review, 1.0)


def shoot_review():
    _shoot("review.png")
    with bpy.context.temp_override(window=_window(), area=_view3d()[0]):
        bpy.ops.toonsynth.show_results()
    RESULT["results"] = _settings().status
    for o in bpy.context.view_layer.objects:
        if o.name.startswith("ToonSynth Result"):
            o.hide_set(False)
        if o.name == "ToonSynth Painting":
            o.hide_set(True)
    cam = bpy.context.scene.camera
    for bg in cam.data.background_images:
        bg.show_background_image = False
    view3d = _view3d()[0]
    view3d.spaces.active.shading.type = "SOLID"  # textures in solid shading: no material shaders to compile
    view3d.spaces.active.shading.color_type = "TEXTURE"
    bpy.context.scene.frame_set(bpy.context.scene.frame_start + 1)
    _next(shoot_results, 2.0)


def shoot_results():
    _shoot("results.png")
    with open(os.path.join(OUT_DIR, "paint.json"), "w") as f:
        json.dump(RESULT, f)
    bpy.ops.wm.quit_blender()


RESULT["t_stamp"] = time.time()
_next(show_sidebar, 1.0)
