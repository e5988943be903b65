"""Headless entry point: run a ToonSynth job inside Blender, for scripts and render farms.

    blender --background --factory-startup --python addon/blender/headless.py -- VERB JOB [options]

The verbs and options are the `toonsynth` command's (python/toonsynth/cli.py, the same parser): analyze,
synthesize, run, finalize, export-motions (only turn the job's BVH files / armatures into skeleton files
in its cache; reused while its inputs are unchanged), `farm slurm JOB ...` (docs/farm.md). BVH files are imported with the
add-on's importer (which works on Debian's Blender 3.4.1 too), sampled at the job's frame rate,
mapped to canonical joints, retargeted onto the source and projected under one camera shared by source
and targets (the bpy-free `toonsynth` command does the same for BVH files without Blender).
Prints `Saved: '<path>'` per frame; exits non-zero with one `toonsynth: error: ...` line on bad input.
"""
import os
import sys


def _bootstrap():
    """Enable the add-on this file belongs to when it is run as a script, and return this module in it:
    toonsynth/blender/headless.py of an installed or assembled add-on, or, run from a checkout
    (addon/blender/headless.py), the checkout assembled with links into a temporary folder."""
    package = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    if not os.path.isfile(os.path.join(package, "__init__.py")):  # the checkout's addon/
        import atexit
        import shutil
        import subprocess
        import tempfile
        root = os.path.dirname(package)
        folder = tempfile.mkdtemp(prefix="toonsynth-addon-")
        atexit.register(shutil.rmtree, folder, True)
        subprocess.run([os.path.join(root, "scripts", "assemble_addon"), "--link", folder], check=True)
        package = os.path.join(folder, "toonsynth")
    parent, name = os.path.split(package)
    if parent not in sys.path:
        sys.path.insert(0, parent)
    import addon_utils
    if addon_utils.enable(name, default_set=False, handle_error=None) is None:
        raise SystemExit("toonsynth: error: the ToonSynth add-on failed to load")
    import importlib
    return importlib.import_module(name + ".blender.headless")


def export_motions(job, scene=None):
    """Sample every BVH or armature motion of the job through Blender, retarget them onto the source and
    project them under one camera (the pipeline's job_motions.project_motions) into the job's cache.
    Returns the skeletons it saved, {role: Skeleton2D} (motions given as skeleton files are not among
    them), so that the caller need not read them back."""
    import bpy

    from . import bvh_import, projection, sampling
    from .. import job_motions
    scene = scene or bpy.context.scene
    sampled = {}
    for role, m in job_motions.motion_list(job):
        if m["skeleton"]:
            continue
        arm = bvh_import.import_bvh(m["bvh"], context=bpy.context) if m["bvh"] else _armature(role, m)
        action, rng = _action_and_range(role, m)
        joints, _, motion = sampling.sample_joints(arm, action, rng, job["fps"], m["skip_tpose"], scene)
        sampled[role] = job_motions.SampledJoints(joints, str(arm.get(bvh_import.SOURCE_FILE, "")), motion.source_frames,
                                              motion.source_fps, motion.fps)
    if not sampled:
        return {}
    camera = None
    if job["camera"] == "scene":
        if scene.camera is None:
            raise ValueError("camera: scene '%s' has no camera" % scene.name)
        camera = projection.camera_projection(scene.camera, job["resolution"][0], job["resolution"][1], scene)
    skels = job_motions.project_motions(job, sampled, camera)
    job_motions.save_exported(job, skels)
    return skels


def _armature(role, m):
    import bpy
    arm = bpy.data.objects.get(m["armature"])
    if arm is None or arm.type != "ARMATURE":
        raise ValueError("%s: '%s' is not an armature in this .blend" % (role, m["armature"]))
    return arm


def _action_and_range(role, m):
    import bpy

    from ..frame_files import parse_frame_range
    action = bpy.data.actions.get(m["action"]) if m["action"] else None
    if m["action"] and action is None:
        raise ValueError("%s: no action named '%s'" % (role, m["action"]))
    rng = None
    if m["frames"]:
        fr = parse_frame_range(m["frames"])
        rng = (fr[0], fr[-1])
    return action, rng


def sampling_requests(job):
    """What export_motions samples for the job's armature motions: [(armature, action, frame range, fps,
    skip_tpose)] (sampling.presample takes these); ValueError for a motion it would refuse."""
    from .. import job_motions
    out = []
    for role, m in job_motions.motion_list(job):
        if m["armature"] and not m["skeleton"] and not m["bvh"]:
            out.append((_armature(role, m),) + _action_and_range(role, m) + (job["fps"], m["skip_tpose"]))
    return out


def main(argv):
    """The `toonsynth` command line inside Blender: the same parser, verbs, exit statuses and last stderr
    line (python/toonsynth/cli.py), with the job's BVH and armature motions exported through Blender as
    the first step."""
    from .. import cli, job_motions

    def prepare(job):
        if not job_motions.export_is_current(job):  # every farm chunk reuses the first export
            export_motions(job)
            job_motions.mark_exported(job)
    return cli.main(argv, prepare=prepare)


if __name__ == "__main__":
    # Nothing may escape as an exception: Blender prints its traceback and, without --python-exit-code
    # (a farm's usual command line), exits 0, and the farm takes the task for done.
    try:
        mod = _bootstrap()
        argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else []
        code = mod.main(argv)
    except SystemExit as exc:
        if isinstance(exc.code, str):
            print(exc.code, file=sys.stderr)
        code = exc.code if isinstance(exc.code, int) else 1
    except BaseException as exc:  # whatever escaped: one line and a failed exit, never a success
        print("toonsynth: error: internal error (%s: %s)" % (type(exc).__name__, str(exc).strip()[:200]),
              file=sys.stderr)
        code = 1
    if code:
        sys.exit(code)
