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
sys.path.insert(0, os.path.join(ROOT, "tests", "blender"))
import conftest  # noqa: E402,F401  (the add-on assembled from this checkout, on sys.path)
PROBE_S = 0.01
NEUTRAL_S = 8.0
SETTLED_S = 3.0


def setup(work, size, frames):
    import pathlib

    import addon_utils
    addon_utils.enable("toonsynth", default_set=True, handle_error=None)
    import test_ui_operators
    from toonsynth.demo import write_demo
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

    as_running = False  # the panel drawn as during a job (a job reserved, never started): its redraws' cost

    def invoke(self, context, event):
        self.t0 = time.monotonic()
        self.job = None
        if BENCH_OT_neutral.as_running:
            from toonsynth.blender import background
            self.job = background.reserve("Synthesis")
            background.STATE.status = "Synthesis: run: frame 3 of 32"
        self.timer = context.window_manager.event_timer_add(0.1, window=context.window)
        context.window_manager.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        from toonsynth.blender import operators
        operators._redraw(context)
        if time.monotonic() - self.t0 < NEUTRAL_S:
            return {"RUNNING_MODAL"}
        context.window_manager.event_timer_remove(self.timer)
        if self.job is not None:
            from toonsynth.blender import background
            background.finish(self.job)
        RESULT["neutral_done"] = True
        return {"FINISHED"}


RESULT = {}
PROBE = {"last": None, "max": 0.0, "on": False}


TRACE = os.environ.get("BENCH_UI_TRACE")  # a file: every thread's Python stack when the UI stalls > 1 s
if TRACE:
    import faulthandler
    TRACE_FILE = open(TRACE, "w")


TIMELINE = os.environ.get("BENCH_UI_TIMELINE")  # a file: every UI gap > 50 ms, when in the step, where the time went


class Timeline:
    """Per probe tick, each Blender thread's CPU time and run-queue wait (/proc schedstat), and a sampler
    thread's record of the UI thread's Python stack: for a gap, whether the UI thread ran (and in which
    Python, if any), waited for a core, or slept while other threads ran."""

    def __init__(self, path):
        import threading
        self.out = open(path, "w")
        self.fds, self.names, self.prev, self.refreshed = {}, {}, {}, 0.0
        self.main_ident = threading.main_thread().ident
        self.main_tid = threading.get_native_id()
        self.samples = []  # (time, stack text) of the UI thread, last 10 s
        self.draws = {}    # what Blender redrew since the last tick: editor/region -> count
        for space, name in ((bpy.types.SpaceView3D, "3D Viewport"), (bpy.types.SpaceImageEditor, "Image Editor"),
                            (bpy.types.SpaceSequenceEditor, "Sequencer")):
            for region in ("WINDOW", "UI"):
                space.draw_handler_add(self._drawn, ("%s %s" % (name, region),), region, "POST_PIXEL")

    def _drawn(self, what):
        self.draws[what] = self.draws.get(what, 0) + 1
        threading.Thread(target=self._sample, daemon=True, name="bench-ui-sampler").start()

    def _sample(self):
        while True:
            frame = sys._current_frames().get(self.main_ident)
            stack = []
            while frame is not None and len(stack) < 4:
                stack.append("%s:%d" % (frame.f_code.co_name, frame.f_lineno))
                frame = frame.f_back
            now = time.monotonic()
            self.samples.append((now, " < ".join(stack) or "(in C)"))
            if len(self.samples) > 4000:
                del self.samples[:1000]
            time.sleep(0.005)

    def _threads(self):
        for tid in os.listdir("/proc/self/task"):
            tid = int(tid)
            if tid not in self.fds:
                try:
                    self.fds[tid] = os.open("/proc/self/task/%d/schedstat" % tid, os.O_RDONLY)
                    with open("/proc/self/task/%d/comm" % tid) as f:
                        self.names[tid] = f.read().strip()
                except OSError:
                    pass

    def read(self):
        now = time.monotonic()
        if now - self.refreshed > 1.0:
            self._threads()
            self.refreshed = now
        stats = {}
        for tid, fd in list(self.fds.items()):
            try:
                run, wait, _ = os.pread(fd, 100, 0).split()
                stats[tid] = (int(run), int(wait))
            except (OSError, ValueError):
                os.close(fd)
                del self.fds[tid]
        return stats

    def tick(self, now, gap, step, t_step, status):
        stats = self.read()
        if gap is not None and gap > 0.05:
            main = [((stats[t][0] - self.prev[t][0]) / 1e6, (stats[t][1] - self.prev[t][1]) / 1e6)
                    if t in stats and t in self.prev else (0, 0) for t in [self.main_tid]][0]
            others = sorted(((stats[t][0] - self.prev[t][0]) / 1e6, self.names.get(t, "?"), t)
                            for t in stats if t in self.prev and t != self.main_tid)
            busy = ", ".join("%s/%d %.0f" % (n, t, c) for c, n, t in reversed(others) if c >= 5)
            stacks = {}
            for ts, st in self.samples:
                if now - gap <= ts <= now:
                    stacks[st] = stacks.get(st, 0) + 1
            top = "; ".join("%s x%d" % kv for kv in sorted(stacks.items(), key=lambda kv: -kv[1])[:3])
            drawn = ", ".join("%s x%d" % kv for kv in sorted(self.draws.items())) or "-"
            self.out.write("%-22s t=%6.2f gap %.3f | UI ran %.0f ms, waited for a core %.0f ms | other threads ms: %s"
                           " | drawn: %s | UI Python: %s | %s\n"
                           % (step, t_step, gap, main[0], main[1], busy or "-", drawn, top, status))
            self.out.flush()
        self.draws = {}
        self.prev = stats


TL = Timeline(TIMELINE) if TIMELINE else None


def probe():
    if TRACE:
        faulthandler.dump_traceback_later(1.0, file=TRACE_FILE)
    now = time.monotonic()
    if TL is not None:
        gap = now - PROBE["last"] if PROBE["on"] and PROBE["last"] is not None else None
        TL.tick(now, gap, PROBE.get("step", ""), now - PROBE.get("t0", now), bpy.context.scene.toonsynth.status)
    if PROBE["on"] and PROBE["last"] is not None:
        PROBE["max"] = max(PROBE["max"], now - PROBE["last"])
        if TRACE and now - PROBE["last"] > 1.0:
            print("gap %.2f s ending at %.2f, status %r" % (now - PROBE["last"], now,
                                                            bpy.context.scene.toonsynth.status), flush=True)
    PROBE["last"] = now
    return PROBE_S


def measure(start, name=""):
    PROBE.update(max=0.0, on=True, last=time.monotonic(), step=name, t0=time.monotonic())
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
    from toonsynth.blender import background
    return background.running() is not None


def open_sidebar_tab():
    """The sidebar open on the ToonSynth tab, so redraws include the panel (Ctrl+wheel over the tab strip
    cycles the tabs: Item, Tool, View, ToonSynth; Blender 3.4 has no Python setter)."""
    win, area = _view3d()
    area.spaces.active.show_region_ui = True
    sidebar = next(r for r in area.regions if r.type == "UI")
    x, y = sidebar.x + sidebar.width - 10, sidebar.y + sidebar.height - 60
    win.event_simulate(type="MOUSEMOVE", value="NOTHING", x=x, y=y)
    for _ in range(3):
        win.event_simulate(type="WHEELDOWNMOUSE", value="PRESS", x=x, y=y, ctrl=True)


def _out():
    return bpy.path.abspath(bpy.context.scene.toonsynth.output_dir)


def drive(work):
    import shutil
    import addon_utils
    addon_utils.enable("toonsynth", default_set=True, handle_error=None)
    bpy.utils.register_class(BENCH_OT_neutral)
    if os.environ.get("BENCH_UI_CHILD_POLICY"):  # the job process' policy (background.CHILD_POLICY): OTHER, BATCH, IDLE
        from toonsynth.blender import background
        background.CHILD_POLICY = getattr(os, "SCHED_" + os.environ["BENCH_UI_CHILD_POLICY"])
    if os.environ.get("BENCH_UI_WORKERS"):  # the add-on preference "Frames at Once"
        bpy.context.preferences.addons["toonsynth"].preferences.workers = int(os.environ["BENCH_UI_WORKERS"])
    bpy.app.timers.register(probe, first_interval=PROBE_S, persistent=True)
    open_sidebar_tab()

    def neutral(as_running=False):
        RESULT.pop("neutral_done", None)
        BENCH_OT_neutral.as_running = as_running
        _invoke(bpy.ops.bench.neutral)
    # The 3D Viewport redraws itself several times after the window opens and the sidebar changes its size
    # (the viewport's anti-aliasing passes: under software GL each one holds the UI thread for most of a
    # second): measuring starts when it has not redrawn for SETTLED_S.
    drawn = {"viewport": time.monotonic()}
    bpy.types.SpaceView3D.draw_handler_add(lambda: drawn.update(viewport=time.monotonic()), (), "WINDOW", "POST_PIXEL")
    settled = lambda: time.monotonic() - drawn["viewport"] > SETTLED_S
    steps = iter([
        ("warm-up (not counted)", neutral, lambda: RESULT.get("neutral_done") and settled()),
        ("neutral modal operator", neutral, lambda: RESULT.get("neutral_done")),
        ("neutral, panel as running", lambda: neutral(as_running=True), lambda: RESULT.get("neutral_done")),
        ("analyze", lambda: (shutil.rmtree(os.path.join(_out(), "cache", "style_puppet"), ignore_errors=True),
                             _invoke(bpy.ops.toonsynth.analyze)), lambda: not _running()),
        ("synthesize", lambda: _invoke(bpy.ops.toonsynth.synthesize), lambda: not _running()),
        ("neutral modal operator again", neutral, lambda: RESULT.get("neutral_done")),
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
        measure(state["step"][1], state["step"][0])
        return 0.05

    def esc_start():
        s = bpy.context.scene.toonsynth
        s.existing_frames = "OVERWRITE"
        _invoke(bpy.ops.toonsynth.synthesize)
        RESULT["esc_t0"] = time.monotonic()
        bpy.app.timers.register(esc_press, first_interval=0.05)

    def esc_press():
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
            if "seen" not in RESULT and bpy.context.scene.toonsynth.status.startswith("Cancelling"):
                RESULT["seen"] = time.monotonic()
            return 0.01
        now = time.monotonic()
        seen = RESULT.get("seen", now)
        print("bench_ui: %-28s %.3f s (Blender delivering the Esc %.3f s, the job stopping %.3f s; %s)"
              % ("Esc -> job stopped", now - RESULT["esc"], seen - RESULT["esc"], now - seen,
                 bpy.context.scene.toonsynth.status), flush=True)
        for name in ("analyze", "synthesize"):
            print("bench_ui: %-28s %.2fx / %.2fx the neutral operator's longest gap (before / after)"
                  % (name, RESULT[name] / RESULT["neutral modal operator"],
                     RESULT[name] / RESULT["neutral modal operator again"]), flush=True)
        n = len(os.listdir(os.path.join(_out(), "out", "run")))
        print("bench_ui: cores %d, frames at once (preference) %s, files in the run folder %d"
              % (os.cpu_count(), bpy.context.preferences.addons["toonsynth"].preferences.workers, n), flush=True)
        bpy.ops.wm.quit_blender()

    bpy.app.timers.register(tick, first_interval=2.0)


def _shot(path, rect_of):
    """A crop of a window screenshot: rect_of(window) -> (x, y, width, height) in window pixels."""
    import numpy as np
    from toonsynth import _native
    win = bpy.context.window_manager.windows[0]
    full = path + ".window.png"
    with bpy.context.temp_override(window=win, area=win.screen.areas[0]):
        bpy.ops.screen.screenshot(filepath=full)
    img = _native.read_image(full)
    x, y, w, h = rect_of(win)
    top = img.shape[0] - (y + h)
    _native.write_image(path, np.ascontiguousarray(img[top:top + h, x:x + w]))
    os.remove(full)
    print("shots: %s (%d x %d px)" % (path, w, h), flush=True)


def _sidebar_shot(path):
    """The sidebar of the 3D Viewport as it is on screen (Blender's default sidebar width)."""
    def rect(win):
        _, area = _view3d()
        r = next(r for r in area.regions if r.type == "UI")
        return r.x, r.y, r.width, r.height
    _shot(path, rect)


def _status_bar_shot(path, width=700):
    """The right end of the status bar, where running jobs show."""
    def rect(win):  # the status bar is a global area below the screen's areas
        return win.width - width, 0, width, min(a.y for a in win.screen.areas)
    _shot(path, rect)


def shots(work, out_dir):
    """docs/ui.md's screenshots: the panel idle, during a synthesis, after a run that warned."""
    import addon_utils
    addon_utils.enable("toonsynth", default_set=True, handle_error=None)
    os.makedirs(out_dir, exist_ok=True)
    steps = []

    def later(fn, delay=1.0):
        steps.append((fn, delay))

    def run_steps():
        if not steps:
            bpy.ops.wm.quit_blender()
            return None
        fn, delay = steps.pop(0)
        try:
            again = fn()
        except Exception:
            import traceback
            traceback.print_exc()
            os._exit(1)
        if again:
            steps.insert(0, (fn, delay))
            return again
        return delay

    def prepare():
        bpy.context.scene.toonsynth.use_scene_format = True  # the scene's 256 px, 24 fps: the default view
        open_sidebar_tab()
    later(prepare, 2.0)
    later(lambda: _sidebar_shot(os.path.join(out_dir, "panel-idle.png")))

    def start():
        bpy.context.scene.toonsynth.existing_frames = "OVERWRITE"
        _invoke(bpy.ops.toonsynth.synthesize)
    later(start, 0.2)
    later(lambda: 0.1 if not bpy.context.scene.toonsynth.status.startswith("Synthesis: run: frame") else None, 0.5)

    def running_shot():
        _sidebar_shot(os.path.join(out_dir, "panel-running.png"))
        _status_bar_shot(os.path.join(out_dir, "panel-statusbar.png"))
        bpy.ops.toonsynth.cancel()
    later(running_shot, 0.5)
    later(lambda: 0.1 if _running() else None, 0.5)

    def warn():
        """Create Puppet after the camera changed since the drawing guides were exported, with no layer
        order given (a target at another scale or place is retargeted, not warned about)."""
        s = bpy.context.scene.toonsynth
        assert bpy.ops.toonsynth.export_guides() == {"FINISHED"}
        s.camera_mode, s.puppet_layers = "AUTO", ""
        _invoke(bpy.ops.toonsynth.create_puppet)
    later(warn, 0.5)
    later(lambda: 0.1 if _running() else None, 0.5)
    later(lambda: _sidebar_shot(os.path.join(out_dir, "panel-warnings.png")), 0.5)
    bpy.app.timers.register(run_steps, first_interval=2.0)


if ARGS[0] == "setup":
    setup(ARGS[1], int(ARGS[2]), int(ARGS[3]))
elif ARGS[0] == "shots":
    shots(ARGS[1], ARGS[2])
else:
    drive(ARGS[1])
