"""The job's motions as 2D skeletal animations (S_o, T_o), retargeted onto the source, under one camera.

A motion given as a skeleton NPZ is read directly. A BVH file is read, sampled at the job's frame
rate and mapped to canonical joints here, without Blender (bvh_fk.sample_bvh reproduces what
Blender's importer and the add-on's sampling make of it). Every sampled motion is then retargeted
onto the source character and projected through one camera (retarget.frame_motions) and written as
an NPZ into the job's cache. Only armatures in a .blend and the scene camera need Blender: then this
module runs the add-on inside `blender --background` (addon/blender/headless.py), which samples
through Blender and calls the same `project_motions`.
"""
import json
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass

import numpy as np

from .canonical import CANONICAL_JOINTS, CANONICAL_PARENTS
from .skeleton_file import Skeleton2D, SkeletonFileError, load_skeleton, save_skeleton

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


class MotionError(ValueError):
    pass


def motion_list(job):
    """[(role, motion dict)] for the source and every target."""
    return [("source", job["source"])] + [("target " + t["name"], t) for t in job["targets"]]


def needs_blender(job):
    """Armatures live in a .blend and the scene camera in Blender's scene; BVH files alone do not need it."""
    return any(m["armature"] or (m["bvh"] and job["camera"] == "scene") for _, m in motion_list(job))


def needs_export(job):
    return any(m["bvh"] or m["armature"] for _, m in motion_list(job))


@dataclass
class SampledJoints:
    """A motion sampled at the job's frame rate: canonical joints (K, J, 3) in Blender's world."""
    joints: np.ndarray
    source_file: str
    source_frames: np.ndarray  # (K,) action frame of each output frame
    source_fps: float
    fps: float


def sample_bvh_motion(m, fps):
    """A job motion given as BVH, sampled without Blender."""
    from .bvh_fk import read_bvh, sample_bvh
    from .frame_files import parse_frame_range
    rng = None
    if m["frames"]:
        fr = parse_frame_range(m["frames"])
        rng = (fr[0], fr[-1])
    bvh = read_bvh(m["bvh"])
    joints, _, positions, _ = sample_bvh(bvh, rng, fps, m["skip_tpose"])
    return SampledJoints(joints, os.path.abspath(m["bvh"]), positions, bvh.fps, float(fps))


def skeleton_world(skel, where):
    """(world joints, flat) of a skeleton file: stored, or lifted onto its orthographic camera's view plane."""
    from .retarget import RetargetError, flat_world_joints
    if skel.world_joints is not None:
        return skel.world_joints, False
    try:
        return flat_world_joints(skel.joints, skel.projection), True
    except RetargetError as exc:
        raise MotionError("%s: BVH targets are retargeted onto this source, but it has no world joints and %s"
                          % (where, exc)) from None


def project_motions(job, sampled, projection=None):
    """{role: Skeleton2D} for the sampled motions ({role: SampledJoints}), retargeted onto the source and
    projected under one camera: `projection` (the scene camera) if given, else a skeleton-file source's
    stored camera, else the automatic side view framing all of them."""
    from .projection import Projection
    from .retarget import frame_motions
    w, h = job["resolution"]
    roles = [r for r, _ in motion_list(job) if r in sampled]
    targets = [r for r in roles if r != "source"]
    flat = None  # a drawn source's projection (retarget.drawn_facing / drawn_lengths)
    if "source" in sampled:
        source = sampled["source"].joints
    else:
        src = job["source"]
        where = src["skeleton"]
        try:
            skel = load_skeleton(where)
        except (SkeletonFileError, OSError, ValueError) as exc:
            raise MotionError("%s: %s" % (where, str(exc).splitlines()[0])) from None
        source, lifted = skeleton_world(skel, where)
        flat = skel.projection if lifted else None
        if projection is None:
            if not np.all(np.isfinite(skel.projection)):
                raise MotionError("%s: no stored projection to share with the BVH targets" % where)
            projection = Projection(skel.projection, skel.width, skel.height, "source's")
    proj, framed_source, framed = frame_motions(source, [sampled[r].joints for r in targets], w, h,
                                                in_place=job["in_place"], projection=projection, flat_source=flat)
    placed = dict(zip(targets, framed))
    if "source" in sampled:
        placed["source"] = framed_source
    out = {}
    for role in roles:
        sm, fm = sampled[role], placed[role]
        out[role] = Skeleton2D(joints=fm.pixels, names=CANONICAL_JOINTS, parents=CANONICAL_PARENTS, fps=sm.fps,
                               width=w, height=h, source_file=sm.source_file,
                               frame_range=(float(sm.source_frames[0]), float(sm.source_frames[-1])),
                               source_frames=sm.source_frames, source_fps=sm.source_fps, projection=proj.matrix,
                               in_place=job["in_place"], world_joints=fm.world, retarget_scale=fm.retarget.scale,
                               retarget_heading=fm.retarget.heading, retarget_offset=fm.retarget.offset)
    return out


def save_exported(job, skels):
    """Write project_motions' skeletons into the job's cache; returns the paths."""
    written = []
    for role, skel in skels.items():
        path = exported_path(job, role)
        os.makedirs(os.path.dirname(path), exist_ok=True)
        written.append(save_skeleton(path, skel))
    return written


def export_without_blender(job):
    """Sample the job's BVH motions with numpy, retarget, project, write them into the cache."""
    from .bvh_fk import BVHError
    from .retarget import RetargetError
    try:
        sampled = {role: sample_bvh_motion(m, job["fps"]) for role, m in motion_list(job) if m["bvh"]}
        return save_exported(job, project_motions(job, sampled))
    except (BVHError, RetargetError) as exc:
        raise MotionError(str(exc).splitlines()[0]) from None


def exported_path(job, role):
    return os.path.join(job["cache"], "motions", role.replace(" ", "_") + ".npz")


EXPORT_CACHE_VERSION = 1
# The add-on code an export runs through: a change to it re-exports.
_EXPORT_CODE = ("bvh_import.py", "sampling.py", "timer_steps.py", "projection.py", "export.py", "headless.py")


def _blender_part():
    """The add-on's Blender part: toonsynth/blender beside this file in an installed or assembled add-on,
    addon/blender in the checkout."""
    inside = os.path.join(os.path.dirname(os.path.abspath(__file__)), "blender")
    return inside if os.path.isdir(inside) else os.path.join(ROOT, "addon", "blender")


def _export_stamp_path(job):
    return os.path.join(job["cache"], "motions", "fingerprint.txt")


def export_fingerprint(job):
    """Hash of everything an export reads: the BVH files, the job keys that shape the skeletons and
    the add-on's export code. None when an armature in a .blend is among the motions (the scene is
    not readable outside Blender, so such an export is never reused)."""
    import hashlib
    todo = [(role, m) for role, m in motion_list(job) if not m["skeleton"]]
    if any(m["armature"] for _, m in todo):
        return None
    h = hashlib.sha256(json.dumps({
        "version": EXPORT_CACHE_VERSION, "camera": job["camera"], "in_place": job["in_place"],
        "resolution": list(job["resolution"]), "fps": job["fps"],
        "motions": [[role, os.path.abspath(m["bvh"]), m["action"], m["frames"], m["skip_tpose"]] for role, m in todo],
    }, sort_keys=True).encode())
    addon = _blender_part()
    for path in [m["bvh"] for _, m in todo] + [os.path.join(addon, f) for f in _EXPORT_CODE]:
        try:
            with open(path, "rb") as f:
                h.update(hashlib.sha256(f.read()).digest())
        except OSError:
            h.update(b"missing " + path.encode())
    return h.hexdigest()


def export_is_current(job):
    """Whether the cache holds this job's exported motions, made from the same inputs."""
    digest = export_fingerprint(job)
    if digest is None or not all(os.path.isfile(exported_path(job, role))
                                 for role, m in motion_list(job) if not m["skeleton"]):
        return False
    try:
        with open(_export_stamp_path(job)) as f:
            return f.read() == digest
    except OSError:
        return False


def mark_exported(job):
    """Record the inputs of the export just written, so the next run (every farm chunk) reuses it."""
    from .frame_files import temporary_name
    digest = export_fingerprint(job)
    if digest is None:
        return
    path = _export_stamp_path(job)
    os.makedirs(os.path.dirname(path), exist_ok=True)
    tmp = temporary_name(path)
    with open(tmp, "w") as f:
        f.write(digest)
    os.replace(tmp, path)


def export_with_blender(job, job_path):
    """Run the add-on headless to turn the job's BVH motions into skeleton files in the cache (skipped
    when the cache already holds them, made from the same inputs)."""
    if export_is_current(job):
        return
    blender = shutil.which("blender")
    if not blender:
        raise MotionError("%s: BVH motions need Blender (apt-get install blender), or give skeleton NPZ files"
                          % job_path)
    headless = os.path.join(_blender_part(), "headless.py")
    cmd = [blender, "--background", "--factory-startup", "--python-exit-code", "1", "--python", headless,
           "--", "export-motions", job_path]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        lines = [ln for ln in (r.stderr + r.stdout).splitlines() if ln.startswith("toonsynth: error:")]
        raise MotionError(lines[-1][len("toonsynth: error: "):] if lines else
                          "%s: Blender failed to export the motions (exit %d)" % (job_path, r.returncode))


def load_motions(job):
    """{role: Skeleton2D} for the source and each target, checked against the job's resolution.

    Motions given as BVH/armature must have been exported into the cache first (export_with_blender
    or the headless entry point)."""
    out = {}
    w, h = job["resolution"]
    for role, m in motion_list(job):
        path = m["skeleton"] or exported_path(job, role)
        where = m["skeleton"] or m["bvh"] or m["armature"]
        try:
            skel = load_skeleton(path)
        except (SkeletonFileError, OSError, ValueError) as exc:
            raise MotionError("%s: %s" % (where, str(exc).splitlines()[0])) from None
        if list(skel.parents) != CANONICAL_PARENTS or list(skel.names) != CANONICAL_JOINTS:
            raise MotionError("%s: not a canonical-joint skeleton (joints %s); export it with the add-on"
                              % (where, ", ".join(skel.names[:4]) + "..."))
        if (skel.width, skel.height) != (w, h):
            raise MotionError("%s: skeleton is for %dx%d output, the job renders %dx%d"
                              % (where, skel.width, skel.height, w, h))
        if abs(skel.fps - job["fps"]) > 1e-6:
            raise MotionError("%s: skeleton is at %g fps, the job renders at %g fps" % (where, skel.fps, job["fps"]))
        out[role] = skel
    return out


def ground_travel(skel):
    """(F, 2) px: how far the ground moved under an in-place motion by each frame (the projected pelvis
    travel that was removed), or None when the motion travels or its world joints are unknown."""
    if not skel.in_place or skel.world_joints is None or not np.all(np.isfinite(skel.projection)):
        return None
    from .projection import Projection
    pelvis = skel.world_joints[:, 0]
    travel = pelvis - pelvis[:1]
    travel[:, 2] = 0.0
    proj = Projection(skel.projection, skel.width, skel.height, "stored")
    return proj.project(pelvis) - proj.project(pelvis - travel)
