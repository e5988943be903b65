"""What the screenshot scripts (run under Xvfb by test_ui_operators and test_painting) share: the add-on
enabled from the checkout, timer steps that fail loudly instead of hanging, the window and its largest
3D Viewport, and the Ctrl+wheel that opens the sidebar's ToonSynth tab."""
import os
import sys

import bpy

TAB_STEPS = 3  # Ctrl+wheel steps from the sidebar's first tab: Item, Tool, View, ToonSynth


def enable_addon(addon_dir):
    sys.path.insert(0, addon_dir)
    import addon_utils
    addon_utils.enable("toonsynth", default_set=True, handle_error=None)


def step(fn):
    """A timer callback that, when it fails, prints the error and exits 1 instead of hanging."""
    def run():
        try:
            return fn()
        except Exception:
            import traceback
            traceback.print_exc()
            sys.stdout.flush()
            os._exit(1)
    return run


def after(fn, delay=0.2):
    """Run fn (a step) from a timer in `delay` seconds."""
    bpy.app.timers.register(step(fn), first_interval=delay)


def window():
    return bpy.context.window_manager.windows[0]


def view3d():
    """(area, its main region, its sidebar region) of the window's largest 3D Viewport."""
    area = max((a for a in window().screen.areas if a.type == "VIEW_3D"), key=lambda a: a.width * a.height)
    return (area, next(r for r in area.regions if r.type == "WINDOW"),
            next(r for r in area.regions if r.type == "UI"))


def settings():
    return bpy.context.scene.toonsynth


def invoke_modal(operator, then=None):
    """Starts a ToonSynth operator ("synthesize", "export_gp_exemplar") as a click does (modal, the panel
    running); with `then`, that step runs once the job has ended."""
    with bpy.context.temp_override(window=window(), area=view3d()[0]):
        assert getattr(bpy.ops.toonsynth, operator)("INVOKE_DEFAULT") == {"RUNNING_MODAL"}
    assert settings().running
    if then is not None:
        after(lambda: 0.1 if settings().running else then())


def open_toonsynth_tab():
    """Ctrl+wheel over the sidebar's tab strip cycles its tabs (Blender 3.4 has no Python setter)."""
    win, sidebar = window(), view3d()[2]
    # Over the tab strip at the sidebar's right edge (over a field, Ctrl+wheel would change its value).
    x, y = sidebar.x + sidebar.width - 10, sidebar.y + sidebar.height - 60
    win.event_simulate(type="MOUSEMOVE", value="NOTHING", x=x, y=y)
    for _ in range(TAB_STEPS):
        win.event_simulate(type="WHEELDOWNMOUSE", value="PRESS", x=x, y=y, ctrl=True)


def screenshot(path):
    win = window()
    with bpy.context.temp_override(window=win, area=win.screen.areas[0]):
        bpy.ops.screen.screenshot(filepath=path)
