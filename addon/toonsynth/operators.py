"""Operators of the ToonSynth panel: drawing guides, puppet creation, analysis, synthesis, preview.

Every operator turns the panel settings (scene.toonsynth) into a job (docs/job-format.md) and uses
the same core as the command line. Blender data is read on the main thread only: the source and
target armatures are sampled and projected (one shared camera) into the output folder's cache and
the job is written there as job.json, so the same job also runs headless or on a farm. The long
work (analysis, synthesis) then runs on a worker thread (background.BackgroundJob) that a modal
operator polls on a timer; Esc sets the cancel flag, which the pipeline checks between frames and
inside native loops, so only complete frames are left behind. Without an event loop
(blender --background, or an operator called from a script) the same work runs synchronously.

Bad settings are reported as one-line Blender errors naming the setting, like the command line's.
"""
import json
import os
import re
import time
import traceback

import bpy
import numpy as np
from bpy.props import EnumProperty

from . import background, headless
from .core import _native, motions, pipeline
from .core.drawing_guides import write_guides
from .core.job import parse_job
from .core.puppet_create import create_puppet
from .core.puppet_file import read_labels, read_rgba, save_puppet
from .core.skeleton_file import load_skeleton, save_skeleton
from .properties import FORMAT_EXT_BITS

JOB_FILE = "job.json"
GUIDES_DIR = "guides"
GUIDES_SKELETON = "skeleton.npz"  # beside the guides: the source skeleton they show
GUIDES_TOLERANCE_PX = 0.5
LAYER_ORDER_FILE = "layers.txt"  # optional, in the exemplar folder: layer names back to front
_BONE_PATH = re.compile(r'^pose\.bones\["((?:[^"\\]|\\.)*)"\]')


class PanelError(ValueError):
    """A bad panel setting; the message is one line naming the setting."""


def error_line(exc):
    """The one-line message the command line prints for an exception."""
    return (str(exc).strip().splitlines() or [type(exc).__name__])[0]


# ---- panel settings -> checked motions and job -------------------------------------------------

def _folder(path, setting, must_exist=True):
    if not path.strip():
        raise PanelError("%s: no folder chosen" % setting)
    if path.startswith("//") and not bpy.data.filepath:
        raise PanelError("%s: '%s' is relative to the .blend file: save the .blend first or choose an "
                         "absolute folder" % (setting, path))
    folder = os.path.abspath(bpy.path.abspath(path))
    if must_exist and not os.path.isdir(folder):
        raise PanelError("%s: folder '%s' does not exist" % (setting, folder))
    return folder


def check_motion(armature, action, what):
    """The action to sample for `armature`, checked: an armature is chosen, it has an action, and the
    action animates bones the armature has (its F-curves address no bone it lacks)."""
    if armature is None:
        raise PanelError("%s: no armature chosen" % what)
    if armature.type != "ARMATURE":
        raise PanelError("%s: '%s' is not an armature" % (what, armature.name))
    if action is None:
        action = armature.animation_data.action if armature.animation_data else None
        if action is None:
            raise PanelError("%s: armature '%s' has no action: choose one" % (what, armature.name))
    bones = {m.group(1).replace('\\"', '"') for m in (_BONE_PATH.match(fc.data_path) for fc in action.fcurves) if m}
    missing = sorted(bones - set(armature.pose.bones.keys()))
    if not bones or missing:
        detail = ("it animates bones the armature lacks (%s%s)" % (", ".join(missing[:3]),
                                                                  ", ..." if len(missing) > 3 else "")
                  if missing else "it animates no bones")
        raise PanelError("%s: action '%s' does not belong to armature '%s': %s"
                         % (what, action.name, armature.name, detail))
    return action


def _motion(armature, action, frames, skip_tpose, name):
    return {"bvh": None, "skeleton": None, "armature": armature.name, "action": action.name,
            "frames": frames, "skip_tpose": skip_tpose, "name": name}


def _source_motion(s):
    action = check_motion(s.source_armature, s.source_action, "Source")
    a0, a1 = (int(round(f)) for f in action.frame_range)
    end = s.source_frame_end or a1
    if end < s.source_frame_start:
        raise PanelError("Source: frame range %d-%d ends before it starts" % (s.source_frame_start, end))
    if s.source_frame_start < a0 or end > a1:
        raise PanelError("Source: frames %d-%d are outside action '%s' (frames %d-%d)"
                         % (s.source_frame_start, end, action.name, a0, a1))
    return _motion(s.source_armature, action, "%d-%d" % (s.source_frame_start, end), s.skip_tpose, "source")


def _target_motions(s, required=True):
    out, names = [], set()
    for i, t in enumerate(s.targets):
        if not t.enabled:
            continue
        action = check_motion(t.armature, t.action, "Target %d" % (i + 1))
        name = base = bpy.path.clean_name(action.name)
        k = 2
        while name in names:  # the name is the output folder: keep it unique
            name, k = "%s_%d" % (base, k), k + 1
        names.add(name)
        out.append(_motion(t.armature, action, None, s.skip_tpose, name))
    if required and not out:
        raise PanelError("Targets: add a target armature with an action (or enable one)")
    return out


def _motions_job(s, out, targets_required=True):
    """The part of a job export_motions needs: motions, camera, resolution, frame rate, cache."""
    return {"source": _source_motion(s), "targets": _target_motions(s, targets_required),
            "camera": s.camera_mode.lower(), "in_place": s.in_place,
            "resolution": [s.resolution_x, s.resolution_y], "fps": s.fps,
            "cache": os.path.join(out, "cache")}


def _export_motions(context, job):
    """Sample and project the job's armatures (main thread, one shared camera) into its cache."""
    try:
        headless.export_motions(job, context.scene)
    except ValueError as exc:
        raise PanelError(error_line(exc)) from None
    # Show each target's retargeting onto the source (job targets are the enabled ones, in order).
    enabled = [t for t in context.scene.toonsynth.targets if t.enabled]
    for t, m in zip(enabled, job["targets"]):
        path = motions.exported_path(job, "target " + m["name"])
        if os.path.isfile(path):
            skel = load_skeleton(path)
            t.retarget_scale, t.retarget_offset = skel.retarget_scale, tuple(skel.retarget_offset)


def exemplar_folder(s):
    folder = _folder(s.exemplar_dir, "Exemplar")
    if not any(d.isdigit() and os.path.isdir(os.path.join(folder, d)) for d in os.listdir(folder)):
        raise PanelError("Exemplar: '%s' holds no painted frames (expected folders 0000, 0001, ... with one "
                         "PNG per layer)" % folder)
    return folder


def puppet_folder(s, out=None):
    """The puppet folder; empty = <output>/puppet when `out` is given (Create Puppet's default)."""
    if not s.puppet_dir.strip() and out:
        return os.path.join(out, "puppet")
    return _folder(s.puppet_dir, "Puppet", must_exist=False)


def job_data(s, out):
    """The job dict (job.json) of the panel settings; motions are armatures in this .blend."""
    exemplar = exemplar_folder(s)
    puppet = puppet_folder(s)
    if not os.path.isfile(os.path.join(puppet, "puppet.json")):
        raise PanelError("Puppet: no puppet in '%s' (puppet.json missing): use Create Puppet from Exemplar "
                         "Frame first" % puppet)
    ext, bits = FORMAT_EXT_BITS[s.output_format]
    data = _motions_job(s, out)
    data.update({
        "version": 1, "exemplar": exemplar, "puppet": puppet, "cache": "cache", "N": s.window_n,
        "guide_weights": {"seg": s.weight_seg, "app": s.weight_app},
        "smoothing": {"sigma_space": s.boiling, "sigma_intensity": s.sigma_intensity},
        "foot_contacts": s.foot_contacts, "seed": s.seed, "cyclic_source": s.cyclic_source, "split_body": s.split_body,
        "output": {"pattern": "out/{target}/####" + ext, "bits": bits, "preview": False},
    })
    if s.frame_range.strip():
        data["frame_range"] = s.frame_range.strip()
    for m in [data["source"]] + data["targets"]:
        for k in [k for k, v in m.items() if v is None]:
            del m[k]
    return data


def prepare_job(context):
    """Check the settings, write <output>/job.json, export the motions into its cache; returns the job."""
    s = context.scene.toonsynth
    out = _folder(s.output_dir, "Output", must_exist=False)
    data = job_data(s, out)
    path = os.path.join(out, JOB_FILE)
    job = parse_job(json.loads(json.dumps(data)), path)  # validated exactly as the command line does
    os.makedirs(out, exist_ok=True)
    with open(path + ".tmp", "w", encoding="utf-8") as f:
        json.dump(data, f, indent=2)
    os.replace(path + ".tmp", path)
    _export_motions(context, job)
    return job


def prepare_analysis(context, force=False):
    job = prepare_job(context)
    return job, lambda progress, cancel: pipeline.analyze(job, force=force, progress=progress, cancel=cancel.native)


def prepare_synthesis(context):
    job = prepare_job(context)
    return job, lambda progress, cancel: pipeline.synthesize(job, progress=progress, cancel=cancel.native)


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


def source_skeleton(context, out):
    """The source motion as the job sees it (projected under the camera shared with the targets)."""
    s = context.scene.toonsynth
    job = _motions_job(s, out, targets_required=False)
    _export_motions(context, job)
    return load_skeleton(motions.exported_path(job, "source"))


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


def _settings_idle(context):
    return not context.scene.toonsynth.running


class TOONSYNTH_OT_export_guides(_Reporting, bpy.types.Operator):
    """Project the source motion (under the camera shared with the targets) and write one drawing guide
    PNG per frame into the output folder, for painting the exemplar frames over"""
    bl_idname = "toonsynth.export_guides"
    bl_label = "Export Drawing Guides"

    poll = classmethod(lambda cls, context: _settings_idle(context))

    def run(self, context):
        out = _folder(context.scene.toonsynth.output_dir, "Output", must_exist=False)
        skel = source_skeleton(context, out)
        paths = write_guides(skel, os.path.join(out, GUIDES_DIR))
        save_skeleton(os.path.join(out, GUIDES_DIR, GUIDES_SKELETON), skel)
        context.scene.toonsynth.status = "%d drawing guides in %s" % (len(paths), os.path.join(out, GUIDES_DIR))
        self.report({"INFO"}, "Wrote %d drawing guides to %s (guide_0001.png is exemplar frame 0000)"
                    % (len(paths), os.path.join(out, GUIDES_DIR)))
        return {"FINISHED"}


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


class TOONSYNTH_OT_create_puppet(_Reporting, bpy.types.Operator):
    """Make the template puppet from one painted exemplar frame: its layer PNGs and the source skeleton at
    that frame (the layer names say which joints each layer follows)"""
    bl_idname = "toonsynth.create_puppet"
    bl_label = "Create Puppet from Exemplar Frame"
    bl_options = {"REGISTER"}

    poll = classmethod(lambda cls, context: _settings_idle(context))

    def run(self, context):
        s = context.scene.toonsynth
        out = _folder(s.output_dir, "Output", must_exist=False)
        exemplar = exemplar_folder(s)
        frame_dir = os.path.join(exemplar, "%04d" % s.puppet_frame)
        if not os.path.isdir(frame_dir):
            raise PanelError("Puppet Frame: exemplar frame %d is not painted (no folder '%s')"
                             % (s.puppet_frame, frame_dir))
        names, warning = exemplar_layer_order(s, frame_dir)
        layers = [(n, read_rgba(os.path.join(frame_dir, n + ".png"), "exemplar layer '%s'" % n)) for n in names]
        labels = {n: read_labels(os.path.join(frame_dir, n + ".labels.png"), "layer '%s' labels" % n)
                  for n in names if os.path.isfile(os.path.join(frame_dir, n + ".labels.png"))}
        h, w = layers[0][1].shape[:2]
        if (w, h) != (s.resolution_x, s.resolution_y):
            raise PanelError("Exemplar frame '%s' is %dx%d, the output resolution is %dx%d"
                             % (frame_dir, w, h, s.resolution_x, s.resolution_y))
        skel = source_skeleton(context, out)
        drift = guides_drift(out, skel)
        if drift:
            self.report({"WARNING"}, drift)
        if s.puppet_frame >= len(skel.joints):
            raise PanelError("Puppet Frame: %d is beyond the source motion's %d frames (0-%d)"
                             % (s.puppet_frame, len(skel.joints), len(skel.joints) - 1))
        puppet = create_puppet(layers, skel.joints[s.puppet_frame], labels=labels or None)
        folder = puppet_folder(s, out)
        save_puppet(folder, puppet)
        if not s.puppet_dir.strip():
            s.puppet_dir = folder
        if warning:
            self.report({"WARNING"}, warning)
        s.status = "Puppet with %d layers in %s" % (len(layers), folder)
        self.report({"INFO"}, "Created puppet with %d layers from exemplar frame %d in %s"
                    % (len(layers), s.puppet_frame, folder))
        return {"FINISHED"}


class _BackgroundOperator(_Reporting):
    """Runs prepare(context) -> (job, work) on the main thread, then work(progress, cancel): from the UI
    on a worker thread polled by this modal operator (Esc cancels), else synchronously."""
    _timer = None
    _job = None

    @classmethod
    def poll(cls, context):
        return _settings_idle(context)

    def invoke(self, context, event):
        if bpy.app.background or context.window is None:
            return self.execute(context)
        try:
            self._toonsynth_job, work = self._prepare(context)
        except (ValueError, RuntimeError, OSError) as exc:
            self.report({"ERROR"}, error_line(exc))
            return {"CANCELLED"}
        s = context.scene.toonsynth
        s.running, s.progress, s.status = True, 0.0, "%s…" % self.verb
        self._job = background.BackgroundJob(work).start()
        wm = context.window_manager
        wm.progress_begin(0, 100)
        self._timer = wm.event_timer_add(0.1, window=context.window)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        s = context.scene.toonsynth
        if event.type == "ESC" and event.value == "PRESS":
            self._job.cancel.set()
            s.status = "Cancelling: finishing the frames in progress…"
            return {"RUNNING_MODAL"}
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        fraction, text = self._job.snapshot()
        if not self._job.cancel.is_set():
            s.progress, s.status = fraction, "%s: %s" % (self.verb, text) if text else "%s…" % self.verb
        context.window_manager.progress_update(int(fraction * 100))
        _redraw(context)
        if not self._job.done():
            return {"RUNNING_MODAL"}
        context.window_manager.event_timer_remove(self._timer)
        context.window_manager.progress_end()
        s.running = False
        _redraw(context)
        return self._finish(context, self._toonsynth_job, self._job.result, self._job.error)

    def _finish(self, context, job, result, error):
        s = context.scene.toonsynth
        if isinstance(error, _native.Cancelled):
            s.status = "%s cancelled" % self.verb
            self.report({"WARNING"}, "%s cancelled: the frames written so far are complete" % self.verb)
            return {"CANCELLED"}
        if error is not None:
            if not isinstance(error, (ValueError, RuntimeError, OSError)):
                traceback.print_exception(type(error), error, error.__traceback__)
            s.status = "%s failed" % self.verb
            self.report({"ERROR"}, error_line(error))
            return {"CANCELLED"}
        s.progress = 1.0
        s.status = self.done_message(job, result)
        self.report({"INFO"}, s.status)
        return {"FINISHED"}

    def _prepare(self, context):
        job, work = self.prepare(context)
        drift = guides_drift(os.path.dirname(job["_path"]),
                             load_skeleton(motions.exported_path(job, "source")))
        if drift:
            self.report({"WARNING"}, drift)
        return job, work

    def run(self, context):
        job, work = self._prepare(context)
        t0 = time.monotonic()
        try:
            result = background.run_now(work, headless._progress)
        except _native.Cancelled as exc:
            return self._finish(context, job, None, exc)
        print("toonsynth: %s took %.1f s" % (self.verb.lower(), time.monotonic() - t0))
        return self._finish(context, job, result, None)


def _redraw(context):
    """Redraw the sidebars showing the panel (only them: redrawing whole viewports would slow the UI)."""
    for area in context.window.screen.areas if context.window else []:
        if area.type == "VIEW_3D":
            for region in area.regions:
                if region.type == "UI":
                    region.tag_redraw()


class TOONSYNTH_OT_analyze(_BackgroundOperator, bpy.types.Operator):
    """Register the puppet to every painted exemplar frame: the style-aware puppet, kept in the output
    folder's cache and reused while the inputs do not change"""
    bl_idname = "toonsynth.analyze"
    bl_label = "Analyze Exemplar"
    verb = "Analysis"

    def prepare(self, context):
        return prepare_analysis(context)

    def done_message(self, job, result):
        return "Analysed the exemplar into %s" % result


class TOONSYNTH_OT_synthesize(_BackgroundOperator, bpy.types.Operator):
    """Synthesize the enabled targets into image sequences in the output folder (analyses first when
    needed; frames already there are kept). Esc cancels, leaving only complete frames"""
    bl_idname = "toonsynth.synthesize"
    bl_label = "Synthesize"
    verb = "Synthesis"

    def prepare(self, context):
        return prepare_synthesis(context)

    def done_message(self, job, result):
        n = sum(len(p) for p in result.values())
        return "Synthesized %d frames of %s into %s" % (n, ", ".join(result), os.path.dirname(
            os.path.dirname(next(iter(result.values()))[0])))


def target_sequence(context):
    """(name, sorted existing frame paths) of the active target's (else the first enabled one's) output."""
    s = context.scene.toonsynth
    out = _folder(s.output_dir, "Output", must_exist=False)
    targets = _target_motions(s)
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
        # The right half becomes the Image Editor: next to the viewport's sidebar with the panel.
        area = max([view3d] + new, key=lambda a: a.x)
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
    """Load the synthesized sequence of the active target as an image sequence in an Image Editor and/or
    as an image strip in the Video Sequencer"""
    bl_idname = "toonsynth.preview"
    bl_label = "Preview"

    show_in: EnumProperty(name="Show In", default="IMAGE_EDITOR", items=[
        ("IMAGE_EDITOR", "Image Editor", "An image sequence in an Image Editor"),
        ("SEQUENCER", "Video Sequencer", "An image strip in the Video Sequencer"),
        ("BOTH", "Both", "Image Editor and Video Sequencer"),
    ])

    poll = classmethod(lambda cls, context: _settings_idle(context))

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
            where.append("the Video Sequencer")
        scene = context.scene
        scene.frame_start, scene.frame_end = 1, len(paths)
        context.scene.toonsynth.status = "Previewing %d frames of '%s'" % (len(paths), name)
        self.report({"INFO"}, "%d frames of '%s' loaded into %s" % (len(paths), name, " and ".join(where)))
        return {"FINISHED"}


class TOONSYNTH_OT_target_add(bpy.types.Operator):
    """Add a target motion (the active armature, when it is not the source, with its action)"""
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
    """Remove the selected target motion"""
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
            TOONSYNTH_OT_synthesize, TOONSYNTH_OT_preview, TOONSYNTH_OT_target_add, TOONSYNTH_OT_target_remove)


def register():
    for c in _classes:
        bpy.utils.register_class(c)


def unregister():
    for c in reversed(_classes):
        bpy.utils.unregister_class(c)
