"""Armature + action -> the 2D skeleton file (NPZ) and the drawing-guide PNGs.

Everything is sampled, mapped and projected before the first file is written, so bad input
(no action, range outside the action, a rig without canonical joints) leaves no output behind.
"""
import os

from ..canonical import CANONICAL_JOINTS, CANONICAL_PARENTS
from ..drawing_guides import write_guides
from ..skeleton_file import Skeleton2D, save_skeleton
from .projection import Projection, auto_side_projection, camera_projection, remove_travel
from .sampling import sample_joints

SKELETON_NAME = "skeleton.npz"
GUIDES_DIR = "guides"


def shared_auto_projection(motions, fps, resolution, margin=0.1, skip_tpose=True, side="right", in_place=False):
    """One automatic side camera framing several motions: motions = [(armature, action, frame_range), ...].
    Use it as `camera` for the source and every target (with the same in_place) so all share one camera."""
    sets = [sample_joints(arm, act, rng, fps, skip_tpose)[0] for arm, act, rng in motions]
    sets = [remove_travel(j) for j in sets] if in_place else sets
    return auto_side_projection(sets, resolution[0], resolution[1], margin, side)


def skeleton_2d(armature, action=None, frame_range=None, fps=24.0, resolution=(1024, 1024), camera="auto",
                skip_tpose=True, margin=0.1, in_place=False, scene=None):
    """The projected canonical skeleton as a Skeleton2D (nothing written).

    camera: 'auto' (orthographic side view framing this motion), 'scene' (the scene camera), a camera
    object, or a Projection shared with other motions (see shared_auto_projection).
    in_place: remove the pelvis' horizontal travel (a walk stays where it starts: a larger figure)."""
    import bpy
    scene = scene or bpy.context.scene
    width, height = (int(r) for r in resolution)
    joints, _, motion = sample_joints(armature, action, frame_range, fps, skip_tpose, scene)
    if in_place:
        joints = remove_travel(joints)
    if isinstance(camera, Projection):
        proj = camera
        if (proj.width, proj.height) != (width, height):
            raise ValueError("camera: projection is for %dx%d, output is %dx%d"
                             % (proj.width, proj.height, width, height))
    elif camera == "auto":
        proj = auto_side_projection([joints], width, height, margin)
    elif camera == "scene":
        if scene.camera is None:
            raise ValueError("camera: scene '%s' has no camera" % scene.name)
        proj = camera_projection(scene.camera, width, height, scene)
    else:
        proj = camera_projection(camera, width, height, scene)
    return Skeleton2D(joints=proj.project(joints), names=CANONICAL_JOINTS, parents=CANONICAL_PARENTS,
                      fps=motion.fps, width=width, height=height,
                      source_file=str(armature.get("toonsynth_source_file", "")),
                      frame_range=(float(motion.source_frames[0]), float(motion.source_frames[-1])),
                      source_frames=motion.source_frames, source_fps=motion.source_fps,
                      projection=proj.matrix, in_place=in_place)


def export_skeleton(armature, action=None, frame_range=None, fps=24.0, resolution=(1024, 1024), camera="auto",
                    skip_tpose=True, out_dir=None, margin=0.1, in_place=False, guides=True, scene=None):
    """Write out_dir/skeleton.npz and (guides=True) out_dir/guides/guide_0001.png ...; returns
    (skeleton path, guide paths, Skeleton2D)."""
    if not out_dir:
        raise ValueError("out_dir: required")
    skel = skeleton_2d(armature, action, frame_range, fps, resolution, camera, skip_tpose, margin, in_place, scene)
    os.makedirs(out_dir, exist_ok=True)
    path = save_skeleton(os.path.join(out_dir, SKELETON_NAME), skel)
    paths = write_guides(skel, os.path.join(out_dir, GUIDES_DIR)) if guides else []
    return path, paths, skel
