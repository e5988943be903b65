"""Blender side of scripts/bench_ui (run inside Blender; see that script).

    blender -b --python bench_ui.py -- setup WORK SIZE FRAMES   demo data, a ready .blend (analysed once)
    blender WORK/scene.blend --python bench_ui.py -- drive WORK  the measurement, in the UI; prints results
"""
import os
import sys
import time

import bpy

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ARGS = sys.argv[sys.argv.index("--") + 1:]
sys.path[:0] = [os.path.join(ROOT, "addon"), os.path.join(ROOT, "tests", "blender"), os.path.join(ROOT, "python")]
PROBE_S = 0.01
NEUTRAL_S = 8.0


def setup(work, size, frames):
    import pathlib

    import addon_utils
    addon_utils.enable("toonsynth", default_set=True, handle_error=None)
    import test_ui_operators
    from toonsynth.core.demo import write_demo
    test_ui_operators.SIZE = size
    data = os.path.join(work, "data")
    manifest = write_demo(data, size=size, seed=5, frames=frames, every=3, workers=1)
    s = test_ui_operators._setup_scene(pathlib.Path(work), data, manifest)
    s.frame_range = ""
    assert bpy.ops.toonsynth.create_puppet() == {"FINISHED"}
    bpy.ops.wm.save_as_mainfile(filepath=os.path.join(work, "scene.blend"))


class BENCH_OT_neutral(bpy.types.Operator):
    """The same modal cadence as the panel's jobs (0.1 s timer, sidebar redraws), doing nothing."""
    bl_idname = "bench.neutral"
    bl_label = "Neutral modal"

    def invoke(self, context, event):
        self.t0 = time.monotonic()
        self.timer = context.window_manager.event_timer_add(0.1, window=context.window)
        context.window_manager.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        from toonsynth import operators
        operators._redraw(context)
        if time.monotonic() - self.t0 < NEUTRAL_S:
            return {"RUNNING_MODAL"}
        context.window_manager.event_timer_remove(self.timer)
        RESULT["neutral_done"] = True
        return {"FINISHED"}


RESULT = {}
PROBE = {"last": None, "max": 0.0, "on": False}


def probe():
    now = time.monotonic()
    if PROBE["on"] and PROBE["last"] is not None:
        PROBE["max"] = max(PROBE["max"], now - PROBE["last"])
    PROBE["last"] = now
    return PROBE_S


def measure(start):
    PROBE.update(max=0.0, on=True, last=time.monotonic())
    start()


def stop():
    PROBE["on"] = False
    return PROBE["max"]


def _view3d():
    win = bpy.context.window_manager.windows[0]
    return win, max((a for a in win.screen.areas if a.type == "VIEW_3D"), key=lambda a: a.width * a.height)


def _invoke(op):
    win, area = _view3d()
    with bpy.context.temp_override(window=win, area=area):
        return op("INVOKE_DEFAULT")


def _running():
    from toonsynth import background
    return background.running() is not None


def _out():
    return bpy.path.abspath(bpy.context.scene.toonsynth.output_dir)


def drive(work):
    import shutil
    import addon_utils
    addon_utils.enable("toonsynth", default_set=True, handle_error=None)
    bpy.utils.register_class(BENCH_OT_neutral)
    bpy.app.timers.register(probe, first_interval=PROBE_S, persistent=True)
    steps = iter([
        ("neutral", lambda: _invoke(bpy.ops.bench.neutral), lambda: RESULT.get("neutral_done")),
        ("analyze", lambda: (shutil.rmtree(os.path.join(_out(), "cache", "style_puppet"), ignore_errors=True),
                             _invoke(bpy.ops.toonsynth.analyze)), lambda: not _running()),
        ("synthesize", lambda: _invoke(bpy.ops.toonsynth.synthesize), lambda: not _running()),
    ])
    state = {"step": None}

    def tick():
        if state["step"] is not None:
            name, _, done = state["step"]
            if not done():
                return 0.05
            RESULT[name] = stop()
            print("bench_ui: %-28s longest UI gap %.3f s" % (name, RESULT[name]), flush=True)
        state["step"] = next(steps, None)
        if state["step"] is None:
            bpy.app.timers.register(esc_start, first_interval=0.5)
            return None
        time.sleep(0.5)
        measure(state["step"][1])
        return 0.05

    def esc_start():
        s = bpy.context.scene.toonsynth
        s.existing_frames = "OVERWRITE"
        _invoke(bpy.ops.toonsynth.synthesize)
        RESULT["esc_t0"] = time.monotonic()
        bpy.app.timers.register(esc_press, first_interval=0.05)

    def esc_press():
        folder = os.path.join(_out(), "out", "run")
        if not bpy.context.scene.toonsynth.status.startswith("Synthesis: run: frame"):
            if time.monotonic() - RESULT["esc_t0"] > 120:
                print("bench_ui: no frame after 120 s", flush=True)
                os._exit(1)
            return 0.02
        win, area = _view3d()
        win.event_simulate(type="ESC", value="PRESS", x=area.x + area.width // 2, y=area.y + area.height // 2)
        RESULT["esc"] = time.monotonic()
        bpy.app.timers.register(esc_wait, first_interval=0.01)
        return None

    def esc_wait():
        if _running():
            return 0.01
        print("bench_ui: %-28s %.3f s (%s)" % ("Esc -> job stopped", time.monotonic() - RESULT["esc"],
                                              bpy.context.scene.toonsynth.status), flush=True)
        n = len(os.listdir(os.path.join(_out(), "out", "run")))
        print("bench_ui: cores %d, frames at once (preference) %s, files in the run folder %d"
              % (os.cpu_count(), bpy.context.preferences.addons["toonsynth"].preferences.workers, n), flush=True)
        bpy.ops.wm.quit_blender()

    bpy.app.timers.register(tick, first_interval=2.0)


if ARGS[0] == "setup":
    setup(ARGS[1], int(ARGS[2]), int(ARGS[3]))
else:
    drive(ARGS[1])
