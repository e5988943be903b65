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


def retarget_onto(source, target, parents=CANONICAL_PARENTS, flat_source=None):
    """The target motion (F, J, 3) replayed by the source character: (joints (F, J, 3), Retarget).

    Bone directions and timing from the target, bone lengths (bone_lengths) from the source, root
    travel scaled by the leg-length ratio; facing, first pelvis position and ground line the source's.
    flat_source: for a drawn source lifted onto its view plane (flat_world_joints), the (3, 4)
    orthographic projection it was lifted from (drawn_facing, drawn_lengths); None for a 3D source."""
    source = np.asarray(source, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    for what, j in (("source", source), ("target", target)):
        if j.ndim != 3 or j.shape[1:] != (len(parents), 3) or j.shape[0] == 0 or not np.all(np.isfinite(j)):
            raise RetargetError("%s: need finite (F, %d, 3) joints, got shape %s" % (what, len(parents), j.shape))
    lt = side_view_axis([target])
    ls = side_view_axis([source]) if flat_source is None else drawn_facing(source, flat_source)
    heading = float(np.arctan2(lt[0] * ls[1] - lt[1] * ls[0], lt @ ls))
    rot = _rotation_z(heading)
    bones = {j: (target[:, j] - target[:, p]) @ rot.T for j, p in enumerate(parents) if p >= 0}
    src_len = bone_lengths(source, parents) if flat_source is None else drawn_lengths(source, bones, flat_source, parents)
    tgt_leg = leg_length(bone_lengths(target, parents))
    if not tgt_leg > 0 or not leg_length(src_len) > 0:
        raise RetargetError("legs: zero leg length, cannot scale the root trajectory")
    scale = leg_length(src_len) / tgt_leg
    out = np.empty_like(target)
    out[:, 0] = (scale * (target[:, 0] - target[0, 0])) @ rot.T
    up = np.array([0.0, 0.0, 1.0])
    for j, p in enumerate(parents):
        if p < 0:
            continue
        v = bones[j]
        n = np.linalg.norm(v, axis=-1, keepdims=True)
        out[:, j] = out[:, p] + src_len[j] * np.where(n > 1e-12, v / np.maximum(n, 1e-300), up)
    offset = np.empty(3)
    offset[:2] = source[0, 0, :2] - out[0, 0, :2]
    offset[2] = ground_height(source) - ground_height(out)
    out += offset
    # Reported against the target's own start: where its first pelvis went, in source units.
    return out, Retarget(scale=float(scale), heading=float(np.degrees(heading)),
                         offset=out[0, 0] - target[0, 0])


def _view_direction(projection):
    """Unit world direction an orthographic camera (3x4) looks along: right x down (image rows)."""
    p = np.asarray(projection, dtype=np.float64).reshape(3, 4)
    v = np.cross(p[0, :3], p[1, :3])
    return v / np.linalg.norm(v)


def drawn_facing(joints, projection):
    """The body's lateral axis (right -> left, horizontal unit) of a drawn source lifted onto its view
    plane: its hips lie in that plane, so their difference does not show it (it would turn every
    target a quarter turn, seen from the front). A side view looks along the lateral axis: the
    camera's view direction, signed by where the drawn feet point (toes to the image's right: the
    camera sees the body's right side, as auto_side_projection's side='right')."""
    p = np.asarray(projection, dtype=np.float64).reshape(3, 4)
    feet = [(_J["l_ankle"], _J["l_toe"]), (_J["r_ankle"], _J["r_toe"])]
    pointing = np.median(np.concatenate([(joints[:, t] - joints[:, a]) @ p[0, :3] for a, t in feet]))
    view = _view_direction(p)
    view[2] = 0.0
    n = np.linalg.norm(view)
    if not n > 1e-9:
        raise RetargetError("projection: a camera looking straight up or down shows no side of the drawn source")
    return view / n * (1.0 if pointing >= 0 else -1.0)


# A drawn bone is taken at most this much foreshortened by the target's pose (a bone seen end-on
# would otherwise divide by ~0).
_MIN_SHOWN = 0.25


def drawn_lengths(joints, target_bones, projection, parents=CANONICAL_PARENTS):
    """Bone lengths (J,) for retargeting onto a drawn source (flat world joints): a drawing shows each
    bone foreshortened (the hips, the collar bones always), so bone j is its drawn length (95th
    percentile) over the share of its length the target shows in that camera (95th percentile of
    |bone in the view plane| / |bone|, target_bones {j: (F, 3)} turned to the source's facing). The
    retargeted target then shows each bone as long as the drawing does."""
    drawn = bone_lengths(joints, parents, 95)
    view = _view_direction(projection)
    out = drawn.copy()
    for j, v in target_bones.items():
        n = np.linalg.norm(v, axis=-1)
        ok = n > 1e-12
        if not ok.any():
            continue
        shown = np.linalg.norm(v[ok] - np.outer(v[ok] @ view, view), axis=-1) / n[ok]
        out[j] = drawn[j] / max(float(np.percentile(shown, 95)), _MIN_SHOWN)
    return out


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


def frame_motions(source, targets, width, height, in_place=False, margin=0.1, projection=None, flat_source=None):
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
           "retarget_onto", "flat_world_joints", "drawn_facing", "drawn_lengths", "frame_motions"]
