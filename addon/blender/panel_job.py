"""The panel's settings (scene.toonsynth) as a job: the settings checked (one error naming the setting),
the source and target armatures as the job's motions, job.json written into the output folder and the
motions sampled and projected into its cache (through the headless entry's export_motions, so the panel
and `blender --background ... headless.py` export alike). The operators run the job this makes.
"""
import json
import os
import re

import bpy

from . import headless, properties
from .background import STATE
from .. import framing
from ..job import parse_job
from .properties import FORMAT_EXT_BITS, JOB_KEYS, effective_fps, effective_resolution

JOB_FILE = "job.json"
_BONE_PATH = re.compile(r'^pose\.bones\["((?:[^"\\]|\\.)*)"\]')


class PanelError(ValueError):
    """A bad panel setting; the message is one line naming the setting."""


def error_line(exc):
    """The one-line message the command line prints for an exception."""
    return (str(exc).strip().splitlines() or [type(exc).__name__])[0]


def settings_folder(path, setting, must_exist=True):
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
    if bpy.context.scene.objects.get(armature.name) != armature:
        # Deleted in the viewport the object lives on unlinked: sampled, it would stand still.
        raise PanelError("%s: armature '%s' is not in the scene (deleted?): pick another armature or remove "
                         "it" % (what, armature.name))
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


def target_motions(s, required=True):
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


def motions_job(s, out, targets_required=True):
    """The part of a job export_motions needs: motions, camera, resolution, frame rate, cache."""
    return {"source": _source_motion(s), "targets": target_motions(s, targets_required),
            "camera": s.camera_mode.lower(), "in_place": s.in_place,
            "resolution": list(effective_resolution(s)), "fps": effective_fps(s),
            "cache": os.path.join(out, "cache")}


def export_job_motions(context, job):
    """Sample and project the job's armatures (main thread, one shared camera) into its cache; returns
    them as saved, {role: Skeleton2D} (every motion of a panel job is an armature, so all of them)."""
    try:
        motions = headless.export_motions(job, context.scene)
    except ValueError as exc:
        raise PanelError(error_line(exc)) from None
    # Show each target's retargeting onto the source (job targets are the enabled ones, in order).
    enabled = [t for t in context.scene.toonsynth.targets if t.enabled]
    for t, m in zip(enabled, job["targets"]):
        skel = motions["target " + m["name"]]
        t.retarget_scale, t.retarget_offset = skel.retarget_scale, tuple(skel.retarget_offset)
    return motions


def exemplar_folder(s):
    folder = settings_folder(s.exemplar_dir, "Exemplar")
    if not any(d.isdigit() and os.path.isdir(os.path.join(folder, d)) for d in os.listdir(folder)):
        raise PanelError("Exemplar: '%s' holds no painted frames (expected folders 0000, 0001, ... with one "
                         "PNG per layer)" % folder)
    return folder


def puppet_folder(s, out=None):
    """The puppet folder; empty = <output>/puppet when `out` is given (Create Puppet's default)."""
    if not s.puppet_dir.strip() and out:
        return os.path.join(out, "puppet")
    return settings_folder(s.puppet_dir, "Puppet", must_exist=False)


def job_data(s, out):
    """The job dict (job.json) of the panel settings; motions are armatures in this .blend."""
    exemplar = exemplar_folder(s)
    puppet = puppet_folder(s)
    if not os.path.isfile(os.path.join(puppet, "puppet.json")):
        raise PanelError("Puppet: no puppet in '%s' (puppet.json missing): use Create Puppet "
                         "first" % puppet)
    ext, bits = FORMAT_EXT_BITS[s.output_format]
    data = motions_job(s, out)
    data.update({
        "version": 1, "exemplar": exemplar, "puppet": puppet, "cache": "cache",
        "output": {"pattern": "out/{target}/####" + ext, "bits": bits, "preview": False,
                   "existing": s.existing_frames.lower()},
        "workers": _workers(),
    })
    for prop, key in JOB_KEYS.items():
        if not key.startswith("source."):  # the motions carry skip_tpose themselves
            *parents, leaf = key.split(".")
            node = data
            for p in parents:
                node = node.setdefault(p, {})
            node[leaf] = getattr(s, prop)
    if s.frame_range.strip():
        data["frame_range"] = s.frame_range.strip()
    for m in [data["source"]] + data["targets"]:
        for k in [k for k, v in m.items() if v is None]:
            del m[k]
    return data


def _workers():
    """Frames at once: the add-on preference (0 = every core)."""
    prefs = bpy.context.preferences.addons.get(properties.ADDON_NAME)
    return int(getattr(prefs.preferences, "workers", 0)) if prefs is not None else 0


def output_folder(s):
    """The Output folder, created; an unwritable one is one error naming the setting."""
    out = settings_folder(s.output_dir, "Output", must_exist=False)
    try:
        os.makedirs(out, exist_ok=True)
    except OSError as exc:
        raise PanelError("Output: cannot create folder '%s' (%s)" % (out, exc.strerror or exc)) from None
    if not os.access(out, os.W_OK):
        raise PanelError("Output: folder '%s' is not writable" % out)
    return out


def prepare_job_steps(context):
    """Check the settings, write <output>/job.json, export the motions into its cache, as a generator
    returning (job, the exported motions {role: Skeleton2D}): it yields between its parts (tens of
    milliseconds each), so that a modal operator can let the interface redraw in between. The checks'
    warnings (targets leaving the frame, another scale) go to the run state."""
    s = context.scene.toonsynth
    out = output_folder(s)
    data = job_data(s, out)
    path = os.path.join(out, JOB_FILE)
    job = parse_job(json.loads(json.dumps(data)), path)  # validated exactly as the command line does
    try:
        with open(path + ".tmp", "w", encoding="utf-8") as f:
            json.dump(data, f, indent=2)
        os.replace(path + ".tmp", path)
    except OSError as exc:
        raise PanelError("Output: cannot write '%s' (%s)" % (path, exc.strerror or exc)) from None
    yield
    motions = export_job_motions(context, job)
    yield
    STATE.warnings = framing_warnings(motions)
    return job, motions


def framing_warnings(motions):
    """Warnings about the exported motions ({role: Skeleton2D}): targets outside the frame or at another
    scale than the source."""
    targets = {role[len("target "):]: sk for role, sk in motions.items() if role != "source"}
    return framing.framing_warnings(motions["source"], targets)


def source_skeleton(context, out):
    """The source motion as the job sees it (projected under the camera shared with the targets)."""
    s = context.scene.toonsynth
    return export_job_motions(context, motions_job(s, out, targets_required=False))["source"]
