"""Run by test_ui_operators under Xvfb: Blender with its UI, a .blend whose ToonSynth settings point at a
finished synthesis. Enables the add-on, opens the sidebar's ToonSynth tab, previews the result in an
Image Editor, saves a screenshot and quits.

    blender --factory-startup --enable-event-simulate SCENE.blend --python ui_screenshot.py -- OUT.png ADDON_DIR
"""
import sys

import bpy

TAB_STEPS = 3  # Item, Tool, View, ToonSynth
OUT, ADDON_DIR = sys.argv[sys.argv.index("--") + 1:][:2]
sys.path.insert(0, ADDON_DIR)
import addon_utils  # noqa: E402

addon_utils.enable("toonsynth", default_set=True, handle_error=None)


def _quitting_on_error(step):
    """A timer callback that, when it fails, prints the error and quits (exit 1) instead of hanging."""
    def run():
        try:
            return step()
        except Exception:
            import traceback
            traceback.print_exc()
            sys.stdout.flush()
            import os
            os._exit(1)
    return run


def _window():
    return bpy.context.window_manager.windows[0]


def _sidebar():
    view3d = max((a for a in _window().screen.areas if a.type == "VIEW_3D"), key=lambda a: a.width * a.height)
    return view3d, next(r for r in view3d.regions if r.type == "UI")


def preview():
    win = _window()
    view3d, _ = _sidebar()
    view3d.spaces.active.show_region_ui = True
    with bpy.context.temp_override(window=win, area=view3d):
        bpy.ops.toonsynth.preview(show_in="BOTH")
    bpy.app.timers.register(_quitting_on_error(open_tab), first_interval=0.5)


def open_tab():
    """Ctrl+wheel over the sidebar cycles its tabs: step to ToonSynth (Blender 3.4 has no Python setter)."""
    win = _window()
    _, sidebar = _sidebar()
    # Over the tab strip at the sidebar's right edge (over a field, Ctrl+wheel would change its value).
    x, y = sidebar.x + sidebar.width - 10, sidebar.y + sidebar.height - 60
    win.event_simulate(type="MOUSEMOVE", value="NOTHING", x=x, y=y)
    for _ in range(TAB_STEPS):
        win.event_simulate(type="WHEELDOWNMOUSE", value="PRESS", x=x, y=y, ctrl=True)
    view3d, _ = _sidebar()
    region = next(r for r in view3d.regions if r.type == "WINDOW")
    for obj in bpy.context.view_layer.objects:
        obj.select_set(obj.type == "ARMATURE")
    with bpy.context.temp_override(window=win, area=view3d, region=region):
        bpy.ops.view3d.view_selected()
    for area in win.screen.areas:
        if area.type == "IMAGE_EDITOR":
            region = next(r for r in area.regions if r.type == "WINDOW")
            with bpy.context.temp_override(window=win, area=area, region=region):
                bpy.ops.image.view_zoom_ratio(ratio=3.0)
    bpy.app.timers.register(_quitting_on_error(shoot), first_interval=1.0)


def shoot():
    win = _window()
    with bpy.context.temp_override(window=win, area=win.screen.areas[0]):
        bpy.ops.screen.screenshot(filepath=OUT)
    bpy.ops.wm.quit_blender()


bpy.app.timers.register(_quitting_on_error(preview), first_interval=1.0)
