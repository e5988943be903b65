"""Operators of the ToonSynth panel: drawing guides, puppet creation, analysis, synthesis, preview.

Every operator turns the panel settings (scene.toonsynth) into a job (docs/job-format.md; panel_job.py)
and uses the same pipeline as the command line. Blender data is read on the main thread only: the source
and target armatures are sampled and projected (one shared camera) into the output folder's cache and
the job is written there as job.json, so the same job also runs headless or on a farm. From the UI
the armatures are sampled a few frames per timer tick, and the long work (analysis, synthesis) then
runs that job.json in a child process (toonsynth.job_process) followed by a worker thread
(background.BackgroundJob) that a modal operator polls on a timer; Esc sets the cancel flag, which
becomes SIGTERM for the child: the pipeline stops between frames and inside native loops, so only
complete frames are left behind. Without an event loop (blender --background, or an operator called
from a script) the same work runs synchronously in this process.

Bad settings are reported as one-line Blender errors naming the setting, like the command line's.
"""
import os
import re
import time
import traceback

import bpy
import numpy as np
from bpy.props import EnumProperty

from . import background, headless, panel, sampling, timer_steps
from .background import STATE
from .panel_job import (PanelError, error_line, exemplar_folder, motions_job, output_folder, prepare_job_steps,
                        puppet_folder, settings_folder, source_skeleton, target_motions)
from .. import _native, cli, job_process, pipeline
from ..drawing_guides import write_guides
from ..puppet_create import create_puppet
from ..puppet_file import read_labels, read_rgba, save_puppet
from ..skeleton_file import load_skeleton, save_skeleton
from .properties import FORMAT_EXT_BITS, effective_resolution

GUIDES_DIR = "guides"
GUIDES_SKELETON = "skeleton.npz"  # beside the guides: the source skeleton they show
GUIDES_TOLERANCE_PX = 0.5
LAYER_ORDER_FILE = "layers.txt"  # optional, in the exemplar folder: layer names back to front


def pipeline_job_steps(context):
    """The panel's job for a pipeline verb (Analyze, Synthesize, Re-analyze Frame), prepared as a generator
    returning it: the settings checked, job.json written, the motions exported; their framing warnings and
    the drawing guides' drift go to the run state."""
    job, motions = yield from prepare_job_steps(context)
    yield
    _warn_guides_drift(job, motions["source"])
    return job


def analysis_work(job):
    """Analyze's work in this process (the synchronous path; from the UI a child process runs the job)."""
    return lambda progress, cancel: {"analysis": pipeline.analyze(job, progress=progress, cancel=cancel.native)}


def synthesis_work(job):
    """Synthesize's work in this process: the job's summary, as the child process hands it back."""
    def work(progress, cancel):
        started = time.time()
        written = pipeline.synthesize(job, progress=progress, cancel=cancel.native)
        return job_process.synthesis_summary(written, started, cancel)
    return work


def guides_drift(out, skel):
    """A warning when the source skeleton no longer matches the one the drawing guides in `out` show
    (the exemplar was painted over those): None when it matches or no guides were exported there."""
    path = os.path.join(out, GUIDES_DIR, GUIDES_SKELETON)
    if not os.path.isfile(path):
        return None
    painted = load_skeleton(path).joints
    if painted.shape != skel.joints.shape:
        return ("the source motion has %d frames, the drawing guides in %s show %d: export the guides again "
                "or restore the source settings" % (len(skel.joints), os.path.dirname(path), len(painted)))
    moved = float(np.nanmax(np.abs(painted - skel.joints)))
    if moved > GUIDES_TOLERANCE_PX:
        return ("the source skeleton moved by up to %.1f px since the drawing guides were exported (camera, "
                "resolution or targets changed?): the painted exemplar frames may no longer fit it" % moved)
    return None


# ---- what is missing: greyed buttons say it in their tooltip ----------------------------------------

def missing_input(context, needs):
    """The first missing input among `needs` ('source', 'output', 'exemplar', 'targets'), as the line the
    operator would report, or None. Cheap (asked on every redraw): whether the settings are filled in
    at all; the full checks run when the operator does."""
    job = background.running()
    if job is not None:
        return "%s is running: wait for it, or press Esc to cancel it" % job.verb
    s = context.scene.toonsynth
    for need in needs:
        if need == "source" and s.source_armature is None:
            return "Source: no armature chosen"
        if need == "output" and not s.output_dir.strip():
            return "Output: no folder chosen"
        if need == "exemplar" and not s.exemplar_dir.strip():
            return "Exemplar: no folder chosen"
        if need == "targets" and not any(t.enabled for t in s.targets):
            return "Targets: add a target armature with an action (or enable one)"
    return None


def _settings_idle(context):
    """No ToonSynth job runs in this session (the settings may change)."""
    return background.running() is None


def _poll_needing(*needs):
    def poll(cls, context):
        message = missing_input(context, needs)
        if message:
            cls.poll_message_set(message)  # the greyed button's tooltip says what is missing
            return False
        return True
    return classmethod(poll)


# ---- operators ---------------------------------------------------------------------------------

class _Reporting:
    """execute() runs `run(context)`; bad input becomes one ERROR report instead of a traceback."""

    def execute(self, context):
        try:
            return self.run(context)
        except (ValueError, RuntimeError, OSError) as exc:
            self.report({"ERROR"}, error_line(exc))
        except Exception as exc:  # a bug: still a report, with the traceback in the console
            traceback.print_exc()
            self.report({"ERROR"}, "%s: %s" % (type(exc).__name__, error_line(exc)))
        return {"CANCELLED"}


def _report_warnings(op):
    for w in STATE.warnings:
        op.report({"WARNING"}, w)


class _BackgroundOperator(_Reporting):
    """_prepare_steps(context), a generator returning (job, work), on the main thread (it reads Blender data;
    by default prepare(context) in one step), then work(progress, cancel) on a worker thread polled by this
    modal operator (Esc or Cancel stops it), then done(context, job, result) -> status line on the main
    thread. Without an event loop (blender --background, or called from a script) the same steps run
    synchronously. A pipeline verb (child_verb) runs its job file in a child process from the UI and its
    in_process_work(job) synchronously."""
    _timer = None
    _bg = None
    _presampling = None
    _preparing = None
    poll = _poll_needing("source", "output")

    def invoke(self, context, event):
        if bpy.app.background or context.window is None:
            return self.execute(context)
        try:
            self._bg = background.reserve(self.verb)
        except background.Busy as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        # The main-thread part (sampling the armatures) runs on the first timer tick, after the panel
        # and the status bar have been redrawn to say so.
        STATE.status = "%s: reading the armatures…" % self.verb
        wm = context.window_manager
        wm.progress_begin(0, 100)
        self._timer = wm.event_timer_add(TIMER_STEP_S, window=context.window)
        self._shown, self._stale, self._turn = None, set(), 0
        wm.modal_handler_add(self)
        _redraw_window(context)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        bg = self._bg
        if background.running() is not bg:  # cancelled because another file was opened
            self._end(context)
            return {"CANCELLED"}
        if event.type == "ESC" and event.value == "PRESS":
            if not bg.started():
                self._end(context)
                background.finish(bg)
                STATE.status = "%s cancelled" % self.verb
                _redraw(context)
                return {"CANCELLED"}
            background.cancel("Esc")
            STATE.status = "Cancelling: finishing the frames in progress…"
            _redraw(context)
            return {"RUNNING_MODAL"}
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        if not bg.started():
            # The armatures are sampled a few frames per timer tick (the interface goes on between them),
            # then the preparation, taking those samples, runs a step per tick.
            if self._presampling is None:
                self._presampling, self._presampling_s = _presample_steps(context), 0.0
            if self._preparing is None:
                t0 = time.monotonic()
                ended = timer_steps.step(self._presampling)
                self._presampling_s += time.monotonic() - t0
                if not ended:
                    return {"RUNNING_MODAL"}
                self._preparing, self._preparing_s = self._prepare_steps(context), 0.0
                return {"RUNNING_MODAL"}  # the preparation from the next tick on: the interface goes on first
            t0 = time.monotonic()
            try:
                prepared = timer_steps.step_result(self._preparing)
            except (ValueError, RuntimeError, OSError) as exc:
                self._end(context)
                background.finish(bg)
                STATE.status = "%s failed" % self.verb
                self.report({"ERROR"}, error_line(exc))
                return {"CANCELLED"}
            finally:
                self._preparing_s += time.monotonic() - t0
            if prepared is None:
                return {"RUNNING_MODAL"}
            sampling.clear_presampled()
            self._toonsynth_job, work = prepared
            print("toonsynth: %s: sampling the armatures took %.2f s in steps, the rest of the preparation %.2f s "
                  "(UI thread)" % (self.verb, self._presampling_s, self._preparing_s))
            _report_warnings(self)
            bg.run(self.child_work(self._toonsynth_job) if self.child_verb else work)
            STATE.status = "%s…" % self.verb
        fraction, text = bg.snapshot()
        if not bg.cancel.is_set():
            STATE.status = "%s: %s" % (self.verb, text) if text else "%s…" % self.verb
        # Nothing here writes scene data: setting a property sends a whole-window redraw (and, on the
        # scene, a re-evaluation) each time. The panel reads the run state when it draws; the sidebar, the
        # status bar and the cursor's progress are refreshed when what they show changed, and nothing else.
        shown = (int(fraction * 100), STATE.status)
        if shown != self._shown:
            self._shown = shown
            self._stale = set(_PROGRESS_SHOWN_IN)
        self._turn = _refresh_one(context, self._stale, self._turn, shown[0])
        if not bg.done():
            return {"RUNNING_MODAL"}
        self._end(context)
        background.finish(bg)
        result = self._finish(context, self._toonsynth_job, bg.result, bg.error)
        _redraw_window(context)
        return result

    def _end(self, context):
        for steps in (self._presampling, self._preparing):
            if steps is not None:
                steps.close()  # Esc while reading Blender data: the scene's frame and actions restored
        sampling.clear_presampled()
        wm = context.window_manager
        if self._timer is not None:
            wm.event_timer_remove(self._timer)
            self._timer = None
        wm.progress_end()

    def _finish(self, context, job, result, error):
        if isinstance(error, _native.Cancelled):
            STATE.status = "%s cancelled" % self.verb
            self.report({"WARNING"}, "%s cancelled: %s" % (self.verb, self.cancelled_message))
            return {"CANCELLED"}
        if error is not None:
            if not isinstance(error, (ValueError, RuntimeError, OSError)):
                traceback.print_exception(type(error), error, error.__traceback__)
            STATE.status = "%s failed" % self.verb
            self.report({"ERROR"}, error_line(error))
            return {"CANCELLED"}
        STATE.status, STATE.fraction = self.done(context, job, result), 1.0
        self.report({"INFO"}, STATE.status)
        for w in self.result_warnings(job, result):
            STATE.warnings.append(w)
            self.report({"WARNING"}, w)
        return {"FINISHED"}

    cancelled_message = "the frames written so far are complete"

    def result_warnings(self, job, result):
        return []

    # From the UI, Analyze and Synthesize run the job file in a child process (job_process): the
    # job's Python then never holds Blender's interpreter lock, which made the interface stall for
    # seconds when it ran on a thread here. The worker thread only follows the child (progress lines,
    # Esc = SIGTERM). The synchronous path (scripts, --background) runs the same job in this process.
    child_verb = None

    def child_work(self, job):
        verb = self.child_verb

        def work(progress, cancel):
            return job_process.run(verb, job["_path"], progress, cancel.native,
                                   on_start=background.child_priority, on_cancel=background.normal_priority)
        return work

    in_process_work = None

    def _prepare_steps(self, context):
        """Generator returning prepare's (job, work); an operator whose preparation reads much Blender data
        yields between parts of it (from the modal timer, the interface goes on between them)."""
        return self.prepare(context)
        yield  # noqa: unreachable -- makes this a generator

    def run(self, context):
        """The synchronous path: the modal one's preparation steps run to their end here, then the work in
        this process. The session's job too, so the panel is locked while it runs."""
        bg = background.reserve(self.verb)
        try:
            job, work = timer_steps.drain(self._prepare_steps(context))
            if self.child_verb:
                work = self.in_process_work(job)
            _report_warnings(self)
            t0 = time.monotonic()
            try:
                result = background.run_now(work, cli.progress_printer())
            except _native.Cancelled as exc:
                return self._finish(context, job, None, exc)
            print("toonsynth: %s took %.1f s" % (self.verb.lower(), time.monotonic() - t0))
            return self._finish(context, job, result, None)
        finally:
            background.finish(bg)


def _warn_guides_drift(job, source):
    """The run state warns when the exemplar's drawing guides no longer fit the job's source skeleton."""
    drift = guides_drift(os.path.dirname(job["_path"]), source)
    if drift:
        STATE.warnings.append(drift)


def _presample_steps(context):
    """Generator: samples the armatures the preparation will sample (sampling.presample), yielding after
    each frame; settings it cannot make sense of are left for the preparation to report."""
    try:
        requests = headless.sampling_requests(motions_job(context.scene.toonsynth, "", targets_required=False))
        yield from sampling.presample(requests, context.scene)
    except (ValueError, RuntimeError):
        return


TIMER_STEP_S = 0.1

# Where a running job's progress shows, refreshed one per timer tick (_refresh_one): under software GL
# each redraw holds the interface for tens of milliseconds, and the sidebar, the status bar and the
# cursor redrawn in one go held it about 1.5 times as long as a sidebar redraw alone (scripts/bench_ui).
_PROGRESS_SHOWN_IN = ("sidebar", "status bar", "cursor")


def _refresh_one(context, stale, turn, percent):
    """Refresh the next stale place of _PROGRESS_SHOWN_IN, in turn after `turn`; returns the next turn."""
    n = len(_PROGRESS_SHOWN_IN)
    for k in range(n):
        where = _PROGRESS_SHOWN_IN[(turn + k) % n]
        if where in stale:
            stale.discard(where)
            if where == "sidebar":
                _redraw(context)
            elif where == "status bar":
                if context.window is not None:
                    panel.redraw_status_bar(context.window)
            else:
                context.window_manager.progress_update(percent)
            return (turn + k + 1) % n
    return turn


def _redraw_window(context):
    """Redraw what shows the run: the sidebars and the status bar (panel.redraw_status_bar), only them."""
    _redraw(context)
    if context.window is not None:
        panel.redraw_status_bar(context.window)


def _redraw(context):
    """Redraw the sidebars showing the panel (only them: redrawing whole viewports would cost the UI
    thread far more)."""
    wm = context.window_manager
    for window in wm.windows if wm else []:
        for area in window.screen.areas:
            if area.type == "VIEW_3D":
                for region in area.regions:
                    if region.type == "UI":
                        region.tag_redraw()


class TOONSYNTH_OT_export_guides(_BackgroundOperator, bpy.types.Operator):
    """Draw the source motion's skeleton, one image per frame, into the Output folder's "guides" folder:
    paint the exemplar frames over these (guide_0001.png is exemplar frame 0000). Esc cancels"""
    bl_idname = "toonsynth.export_guides"
    bl_label = "Export Drawing Guides"
    verb = "Drawing guides"
    cancelled_message = "the guides written so far are complete; export again for the rest"

    def prepare(self, context):
        out = output_folder(context.scene.toonsynth)
        skel = source_skeleton(context, out)
        folder = os.path.join(out, GUIDES_DIR)

        def work(progress, cancel):
            paths = write_guides(skel, folder, progress=progress, cancel=cancel.native)
            save_skeleton(os.path.join(folder, GUIDES_SKELETON), skel)
            return paths
        return {"_folder": folder}, work

    def done(self, context, job, paths):
        return "Wrote %d drawing guides to %s (guide_0001.png is exemplar frame 0000)" % (len(paths), job["_folder"])


def exemplar_layer_order(s, frame_dir):
    """Layer names back to front: the Layer Order setting, else the exemplar's layers.txt, else
    alphabetical (returned with a warning)."""
    present = sorted(f[:-4] for f in os.listdir(frame_dir) if f.endswith(".png") and not f.endswith(".labels.png"))
    if not present:
        raise PanelError("Exemplar frame '%s': no layer PNGs in it" % frame_dir)
    order_file = os.path.join(os.path.dirname(frame_dir), LAYER_ORDER_FILE)
    warning = None
    if s.puppet_layers.strip():
        names = [n.strip() for n in s.puppet_layers.split(",") if n.strip()]
        where = "Layer Order"
    elif os.path.isfile(order_file):
        with open(order_file, encoding="utf-8") as f:
            names = [ln.strip() for ln in f if ln.strip()]
        where = order_file
    else:
        names, where = present, None
        warning = ("layers stacked alphabetically (back to front): set Layer Order or write %s in the "
                   "exemplar folder" % LAYER_ORDER_FILE)
    if where:
        unknown = [n for n in names if n not in present]
        if unknown:
            raise PanelError("%s: layer '%s' has no PNG in '%s' (layers: %s)"
                             % (where, unknown[0], frame_dir, ", ".join(present)))
        left_out = [n for n in present if n not in names]
        if left_out:
            raise PanelError("%s: layer '%s' of '%s' is not listed" % (where, left_out[0], frame_dir))
    return names, warning


class TOONSYNTH_OT_create_puppet(_BackgroundOperator, bpy.types.Operator):
    """Cut the template puppet from one painted exemplar frame (Puppet Frame): its layer images, attached
    to the source skeleton at that frame. Each layer's name says which joints it follows. Esc cancels"""
    bl_idname = "toonsynth.create_puppet"
    bl_label = "Create Puppet"
    verb = "Puppet"
    cancelled_message = "no puppet was written"
    poll = _poll_needing("source", "output", "exemplar")

    def prepare(self, context):
        s = context.scene.toonsynth
        out = output_folder(s)
        exemplar = exemplar_folder(s)
        frame_dir = os.path.join(exemplar, "%04d" % s.puppet_frame)
        if not os.path.isdir(frame_dir):
            raise PanelError("Puppet Frame: exemplar frame %d is not painted (no folder '%s')"
                             % (s.puppet_frame, frame_dir))
        names, warning = exemplar_layer_order(s, frame_dir)
        skel = source_skeleton(context, out)
        if s.puppet_frame >= len(skel.joints):
            raise PanelError("Puppet Frame: %d is beyond the source motion's %d frames (0-%d)"
                             % (s.puppet_frame, len(skel.joints), len(skel.joints) - 1))
        drift = guides_drift(out, skel)
        STATE.warnings = [w for w in (drift, warning) if w]
        resolution = effective_resolution(s)
        folder = puppet_folder(s, out)
        s_frame = s.puppet_frame

        def work(progress, cancel):
            def part(lo, hi, check_cancel=True):
                """Progress of one part mapped onto [lo, hi] of the whole; Esc stops it before writing."""
                def report(fraction, text):
                    if check_cancel and cancel.is_set():
                        raise _native.Cancelled("cancelled")
                    progress(lo + (hi - lo) * fraction, text)
                return report
            reading = part(0.0, 0.3)
            layers, labels = [], {}
            for i, n in enumerate(names):
                reading(i / len(names), "reading layer %d of %d of frame %d (%s)" % (i + 1, len(names), s_frame, n))
                layers.append((n, read_rgba(os.path.join(frame_dir, n + ".png"), "exemplar layer '%s'" % n)))
                if os.path.isfile(os.path.join(frame_dir, n + ".labels.png")):
                    labels[n] = read_labels(os.path.join(frame_dir, n + ".labels.png"), "layer '%s' labels" % n)
            h, w = layers[0][1].shape[:2]
            if (w, h) != resolution:
                raise PanelError("Exemplar frame '%s' is %dx%d, the output resolution is %dx%d"
                                 % (frame_dir, w, h, resolution[0], resolution[1]))
            puppet = create_puppet(layers, skel.joints[s_frame], labels=labels or None, progress=part(0.3, 0.8))
            if cancel.is_set():
                raise _native.Cancelled("cancelled")
            save_puppet(folder, puppet, progress=part(0.8, 1.0, check_cancel=False))  # no half-written puppet
            return len(layers)
        return {"_folder": folder, "_frame": s_frame}, work

    def done(self, context, job, n_layers):
        s = context.scene.toonsynth
        if not s.puppet_dir.strip():
            s.puppet_dir = job["_folder"]
        return "Created a puppet with %d layers from exemplar frame %d in %s" % (n_layers, job["_frame"], job["_folder"])


class _PipelineOperator(_BackgroundOperator):
    """One verb of the pipeline on the panel's job (`toonsynth analyze|synthesize`, named by child_verb):
    from the UI in a child process, synchronously otherwise; either way the result is the job's summary."""
    poll = _poll_needing("source", "output", "exemplar", "targets")

    def _prepare_steps(self, context):
        """The job file, prepared in steps; its work is the child process's, or in_process_work's."""
        job = yield from pipeline_job_steps(context)
        return job, None


class TOONSYNTH_OT_analyze(_PipelineOperator, bpy.types.Operator):
    """Match the puppet to every painted exemplar frame, learning how the artist bent and painted each
    part. Kept in the Output folder and reused while the painting and settings stay the same. Esc cancels"""
    bl_idname = "toonsynth.analyze"
    bl_label = "Analyze Exemplar"
    verb, child_verb = "Analysis", "analyze"
    in_process_work = staticmethod(analysis_work)

    def done(self, context, job, summary):
        return "Analysed the exemplar into %s" % summary["analysis"]


class TOONSYNTH_OT_synthesize(_PipelineOperator, bpy.types.Operator):
    """Paint every ticked target motion in the exemplar's style, into image sequences in the Output folder
    (analyses first when needed). Existing frames: see Existing Frames. Esc cancels, keeping only whole frames"""
    bl_idname = "toonsynth.synthesize"
    bl_label = "Synthesize"
    verb, child_verb = "Synthesis", "synthesize"
    in_process_work = staticmethod(synthesis_work)

    # summary: job_process.synthesis_summary's, from the child's result line or this process.
    def done(self, context, job, summary):
        written, rendered = summary["written"], summary["rendered"]
        n = sum(len(p) for p in written.values())
        kept = "" if rendered == n else " (%d rendered, %d unchanged kept)" % (rendered, n - rendered)
        return "Synthesized %d frames of %s into %s%s" % (n, ", ".join(written), os.path.dirname(
            os.path.dirname(next(iter(written.values()))[0])), kept)

    def result_warnings(self, job, summary):
        return ["Target '%s': %d of %d frames are empty (nothing of the character in the frame)" % (name, n, total)
                for name, (n, total) in sorted(summary["empty"].items())]


class TOONSYNTH_OT_cancel(bpy.types.Operator):
    """Stop the running ToonSynth job (as Esc does): frames already written stay, each one complete"""
    bl_idname = "toonsynth.cancel"
    bl_label = "Cancel"

    @classmethod
    def poll(cls, context):
        return background.running() is not None

    def execute(self, context):
        job = background.cancel("Cancel")
        if job is not None and job.started():
            STATE.status = "Cancelling: finishing the frames in progress…"
        return {"FINISHED"}


def target_sequence(context):
    """(name, sorted existing frame paths) of the active target's (else the first enabled one's) output."""
    s = context.scene.toonsynth
    out = settings_folder(s.output_dir, "Output", must_exist=False)
    targets = target_motions(s)
    active = s.targets[s.active_target] if 0 <= s.active_target < len(s.targets) else None
    pick = next((t for t in targets if active is not None and active.armature is not None
                 and t["armature"] == active.armature.name and active.enabled), targets[0])
    ext = FORMAT_EXT_BITS[s.output_format][0]
    folder = os.path.join(out, "out", pick["name"])
    frames = sorted(f for f in os.listdir(folder) if re.fullmatch(r"\d+" + re.escape(ext), f)) \
        if os.path.isdir(folder) else []
    if not frames:
        raise PanelError("Preview: no synthesized frames of target '%s' in '%s': synthesize first"
                         % (pick["name"], folder))
    return pick["name"], [os.path.join(folder, f) for f in frames]


def load_image_sequence(name, paths):
    """An Image datablock playing the frame files (frame 1 = the first file)."""
    img = bpy.data.images.get(name)
    if img is not None:
        bpy.data.images.remove(img)
    img = bpy.data.images.load(paths[0])
    img.name = name
    img.source = "SEQUENCE"
    return img


def show_in_image_editor(context, img, n):
    """Show `img` in the screen's Image Editor; without one, the 3D Viewport is split to make one."""
    screen = context.window.screen if context.window else None
    if screen is None:
        return None
    area = next((a for a in screen.areas if a.type == "IMAGE_EDITOR"), None)
    if area is None:
        view3d = max((a for a in screen.areas if a.type == "VIEW_3D"), key=lambda a: a.width * a.height,
                     default=None)
        if view3d is None:
            return None
        before = set(screen.areas)
        with context.temp_override(window=context.window, area=view3d, region=view3d.regions[0]):
            bpy.ops.screen.area_split(direction="VERTICAL", factor=0.5)
        new = [a for a in screen.areas if a not in before]
        if not new:
            return None
        # The new half becomes the Image Editor: the 3D Viewport keeps its sidebar on the ToonSynth tab.
        area = new[0]
        area.type = "IMAGE_EDITOR"
    space = area.spaces.active
    space.image = img
    space.image_user.frame_duration = n
    space.image_user.frame_start = 1
    space.image_user.frame_offset = 0
    space.image_user.use_auto_refresh = True
    area.tag_redraw()
    return area


def add_sequencer_strip(scene, name, paths):
    """An image strip of the frames on channel 1 of the scene's Video Sequencer, starting at frame 1."""
    ed = scene.sequence_editor or scene.sequence_editor_create()
    old = ed.sequences.get(name)
    if old is not None:
        ed.sequences.remove(old)
    strip = ed.sequences.new_image(name=name, filepath=paths[0], channel=1, frame_start=1)
    for p in paths[1:]:
        strip.elements.append(os.path.basename(p))
    return strip


class TOONSYNTH_OT_preview(_Reporting, bpy.types.Operator):
    """Play the selected target's synthesized frames: as an image sequence in an Image Editor (made next to
    the 3D Viewport when the screen has none) or as a strip in the Video Sequencer. Sets the scene's
    frame range to the sequence (Ctrl+Z undoes it)"""
    bl_idname = "toonsynth.preview"
    bl_label = "Preview"
    bl_options = {"REGISTER", "UNDO"}

    show_in: EnumProperty(name="Show In", default="IMAGE_EDITOR", items=[
        ("IMAGE_EDITOR", "Image Editor", "An image sequence in an Image Editor"),
        ("SEQUENCER", "Video Sequencer", "An image strip in the Video Sequencer"),
        ("BOTH", "Both", "Image Editor and Video Sequencer"),
    ])

    poll = _poll_needing("output", "targets")

    def run(self, context):
        name, paths = target_sequence(context)
        label = "ToonSynth " + name
        where = []
        if self.show_in in ("IMAGE_EDITOR", "BOTH"):
            img = load_image_sequence(label, paths)
            if show_in_image_editor(context, img, len(paths)):
                where.append("the Image Editor")
            else:
                where.append("image '%s'" % img.name)
        if self.show_in in ("SEQUENCER", "BOTH"):
            add_sequencer_strip(context.scene, label, paths)
            where.append("a Video Sequencer strip (see it in the Video Editing workspace)")
        scene = context.scene
        scene.frame_start, scene.frame_end = 1, len(paths)
        STATE.status = "Previewing %d frames of '%s'" % (len(paths), name)
        self.report({"INFO"}, "%d frames of '%s' loaded into %s" % (len(paths), name, " and ".join(where)))
        return {"FINISHED"}


class TOONSYNTH_OT_target_add(bpy.types.Operator):
    """Add a motion to paint in the exemplar's style: the selected armature (unless it is the source)
    with its action"""
    bl_idname = "toonsynth.target_add"
    bl_label = "Add Target"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        s = context.scene.toonsynth
        t = s.targets.add()
        obj = context.active_object
        if obj is not None and obj.type == "ARMATURE" and obj != s.source_armature:
            t.armature = obj
            t.action = obj.animation_data.action if obj.animation_data else None
        s.active_target = len(s.targets) - 1
        return {"FINISHED"}


class TOONSYNTH_OT_target_remove(bpy.types.Operator):
    """Remove the selected target from the list (the armature stays in the scene)"""
    bl_idname = "toonsynth.target_remove"
    bl_label = "Remove Target"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        return len(context.scene.toonsynth.targets) > 0

    def execute(self, context):
        s = context.scene.toonsynth
        if not 0 <= s.active_target < len(s.targets):
            self.report({"ERROR"}, "Targets: no target selected")
            return {"CANCELLED"}
        s.targets.remove(s.active_target)
        s.active_target = min(s.active_target, len(s.targets) - 1) if len(s.targets) else 0
        return {"FINISHED"}


_classes = (TOONSYNTH_OT_export_guides, TOONSYNTH_OT_create_puppet, TOONSYNTH_OT_analyze,
            TOONSYNTH_OT_synthesize, TOONSYNTH_OT_cancel, TOONSYNTH_OT_preview, TOONSYNTH_OT_target_add,
            TOONSYNTH_OT_target_remove)


register, unregister = bpy.utils.register_classes_factory(_classes)
