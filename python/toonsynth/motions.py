"""The job's motions as 2D skeletal animations (S_o, T_o), all under one camera.

A motion given as a skeleton NPZ is read directly. BVH files (and armatures in a .blend) need
Blender: they are imported, sampled, mapped to canonical joints and projected by the add-on inside
`blender --background` (addon/toonsynth/headless.py), which writes NPZ files into the job's cache;
this module starts that Blender when the job is run from the plain command line.
"""
import json
import os
import shutil
import subprocess
import sys

from .canonical import CANONICAL_JOINTS, CANONICAL_PARENTS
from .skeleton_file import SkeletonFileError, load_skeleton

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


class MotionError(ValueError):
    pass


def motion_list(job):
    """[(role, motion dict)] for the source and every target."""
    return [("source", job["source"])] + [("target " + t["name"], t) for t in job["targets"]]


def needs_blender(job):
    return any(m["bvh"] or m["armature"] for _, m in motion_list(job))


def exported_path(job, role):
    return os.path.join(job["cache"], "motions", role.replace(" ", "_") + ".npz")


EXPORT_CACHE_VERSION = 1
# The add-on code an export runs through: a change to it re-exports.
_EXPORT_CODE = ("bvh_import.py", "sampling.py", "projection.py", "export.py", "headless.py")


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
    addon = os.path.join(ROOT, "addon", "toonsynth")
    if not os.path.isdir(addon):  # inside an installed add-on: the core package sits in it
        addon = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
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
    from .frames import temporary_name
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
    headless = os.path.join(ROOT, "addon", "toonsynth", "headless.py")
    if not os.path.isfile(headless):  # inside an installed add-on: the script sits beside the core package
        headless = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "headless.py")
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
