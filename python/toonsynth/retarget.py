"""Retargeting every motion onto the source character, and the one camera they all share (bpy-free).

The puppet was painted for the source's proportions, so a target motion is replayed by the source
character: it keeps its own joint angles (the direction of every canonical bone, frame by frame) and
its timing, the bone lengths become the source's, and its root trajectory is scaled by the ratio of
the leg lengths (source / target), so steps stay as long relative to the legs as they were. Each
target is then turned about the vertical to face the source's way, its first pelvis position moved
onto the source's first pelvis position, and raised or lowered so that its ground (the feet's low
point, `ground_height`) is the source's. A single automatic side camera then frames all motions
together: one scale, one ground line, whatever units (CMU's hip height ~17, centimetres ~90) or world
start positions the files had. See docs/skeletal-input.md.

Joints are canonical joints (canonical.py) in Blender's world frame (Z up), shape (F, J, 3).
"""
from dataclasses import dataclass, field

import numpy as np

from .canonical import CANONICAL_JOINTS, CANONICAL_PARENTS
from .projection import Projection, ProjectionError, auto_side_projection, remove_travel, side_view_axis


class RetargetError(ValueError):
    pass


_J = {n: i for i, n in enumerate(CANONICAL_JOINTS)}
_FEET = [_J[n] for n in ("l_ankle", "l_toe", "r_ankle", "r_toe")]
_LEGS = [(_J["l_knee"], _J["l_ankle"]), (_J["r_knee"], _J["r_ankle"])]  # thigh ends at the knee, shin at the ankle


def bone_lengths(joints, parents=CANONICAL_PARENTS, percentile=50):
    """Length of each bone parent -> joint over frames (J,): the median, or another percentile; 0 for
    the root. A drawn (flat) skeleton shows its bones foreshortened: its 95th percentile is the length."""
    joints = np.asarray(joints, dtype=np.float64)
    out = np.zeros(len(parents))
    for j, p in enumerate(parents):
        if p >= 0:
            out[j] = np.percentile(np.linalg.norm(joints[:, j] - joints[:, p], axis=-1), percentile)
    return out


def leg_length(lengths):
    """Thigh + shin, mean of both legs, from bone_lengths."""
    return float(np.mean([lengths[k] + lengths[a] for k, a in _LEGS]))


def ground_height(joints):
    """The ground under a motion (world Z): per frame the lowest ankle or toe, then the 10th percentile
    over frames (a planted foot is down on most frames; a jump's airborne frames do not count)."""
    joints = np.asarray(joints, dtype=np.float64)
    return float(np.percentile(joints[:, _FEET, 2].min(axis=1), 10))


def _rotation_z(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass
class Retarget:
    """How a target was placed onto the source: its root trajectory scaled by `scale` (source leg /
    target leg), turned by `heading` degrees about the vertical, then moved by `offset` (source units)."""
    scale: float = 1.0
    heading: float = 0.0
    offset: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def describe(self):
        return "scale %.4g, turned %.1f deg, offset (%.3g, %.3g, %.3g)" % ((self.scale, self.heading) + tuple(self.offset))


def retarget_onto(source, target, parents=CANONICAL_PARENTS, flat_source=False):
    """The target motion (F, J, 3) replayed by the source character: (joints (F, J, 3), Retarget).

    Bone directions and timing from the target, bone lengths (bone_lengths) from the source, root
    travel scaled by the leg-length ratio; facing, first pelvis position and ground line the source's.
    flat_source: the source is a drawn skeleton lifted onto its view plane (flat_world_joints)."""
    source = np.asarray(source, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    for what, j in (("source", source), ("target", target)):
        if j.ndim != 3 or j.shape[1:] != (len(parents), 3) or j.shape[0] == 0 or not np.all(np.isfinite(j)):
            raise RetargetError("%s: need finite (F, %d, 3) joints, got shape %s" % (what, len(parents), j.shape))
    src_len = bone_lengths(source, parents, 95 if flat_source else 50)
    tgt_leg = leg_length(bone_lengths(target, parents))
    if not tgt_leg > 0 or not leg_length(src_len) > 0:
        raise RetargetError("legs: zero leg length, cannot scale the root trajectory")
    scale = leg_length(src_len) / tgt_leg
    ls, lt = side_view_axis([source]), side_view_axis([target])
    heading = float(np.arctan2(lt[0] * ls[1] - lt[1] * ls[0], lt @ ls))
    rot = _rotation_z(heading)
    out = np.empty_like(target)
    out[:, 0] = (scale * (target[:, 0] - target[0, 0])) @ rot.T
    for j, p in enumerate(parents):
        if p < 0:
            continue
        v = (target[:, j] - target[:, p]) @ rot.T
        n = np.linalg.norm(v, axis=-1, keepdims=True)
        up = np.array([0.0, 0.0, 1.0])
        out[:, j] = out[:, p] + src_len[j] * np.where(n > 1e-12, v / np.maximum(n, 1e-300), up)
    offset = np.empty(3)
    offset[:2] = source[0, 0, :2] - out[0, 0, :2]
    offset[2] = ground_height(source) - ground_height(out)
    out += offset
    # Reported against the target's own start: where its first pelvis went, in source units.
    return out, Retarget(scale=float(scale), heading=float(np.degrees(heading)),
                         offset=out[0, 0] - target[0, 0])


def flat_world_joints(joints_2d, projection):
    """World joints of a skeleton file that has none (a painted or older file): its pixels lifted back
    onto the view plane of its orthographic `projection` (3x4). Bone lengths are then the drawn ones."""
    p = np.asarray(projection, dtype=np.float64).reshape(3, 4)
    if not np.all(np.isfinite(p)) or np.any(np.abs(p[2, :3]) > 1e-12 * np.abs(p).max()) or p[2, 3] == 0:
        raise RetargetError("projection: not an orthographic camera, the drawn skeleton cannot be lifted to 3D")
    a, b = p[:2, :3] / p[2, 3], p[:2, 3] / p[2, 3]
    return (np.asarray(joints_2d, dtype=np.float64) - b) @ np.linalg.pinv(a).T


@dataclass
class FramedMotion:
    world: np.ndarray      # (F, J, 3) retargeted world joints, travel kept
    pixels: np.ndarray     # (F, J, 2) projected (travel removed first when in place)
    retarget: Retarget


def frame_motions(source, targets, width, height, in_place=False, margin=0.1, projection=None, flat_source=False):
    """Retarget every target onto the source and project all through one camera.

    source, targets: (F, J, 3) world joints. projection: a Projection (the scene camera, or a
    skeleton-file source's stored camera) or None for the automatic side view framing all motions
    (after the travel is removed when in_place); flat_source as in retarget_onto. Returns (Projection, FramedMotion of the source,
    [FramedMotion per target])."""
    source = np.asarray(source, dtype=np.float64)
    placed = [retarget_onto(source, t, flat_source=flat_source) for t in targets]
    worlds = [source] + [w for w, _ in placed]
    shown = [remove_travel(w) if in_place else w for w in worlds]
    if projection is None:
        projection = auto_side_projection(shown, width, height, margin)
    elif (projection.width, projection.height) != (int(width), int(height)):
        raise ProjectionError("camera: projection is for %dx%d, output is %dx%d"
                              % (projection.width, projection.height, width, height))
    framed = [FramedMotion(w, projection.project(s), r)
              for w, s, r in zip(worlds, shown, [Retarget()] + [r for _, r in placed])]
    return projection, framed[0], framed[1:]


__all__ = ["Projection", "Retarget", "RetargetError", "FramedMotion", "bone_lengths", "leg_length", "ground_height",
           "retarget_onto", "flat_world_joints", "frame_motions"]
