"""The demo's motions as BVH files, so the demo can also run through the BVH import path.

The 2D motions are side views: each bone turns only about the character's lateral axis. Lifted to 3D
(BVH space: Y up, the character facing +Z, its left at +X) they become a planar rig with CMU cgspeed
names (so the canonical rig mapper recognises it) whose every joint rotates about X. Projected with
`projection(size)` (Blender world -> pixels, orthographic, looking at the character's right side), the
BVH gives back the 2D joints exactly (to the file's 6 decimals).
"""
import os

import numpy as np

from . import rig

UNITS_PER_IMAGE = 48.0   # BVH units per image size S: hip height about 17, as in CMU files
LATERAL = {"hip": 1.6, "shoulder": 2.2}  # half widths (BVH units) between left and right joints

# (BVH joint, parent, canonical joint at its head or None for a zero-length clavicle/hip joint,
#  canonical joint the bone points to (sets its rotation) or None to keep the parent's)
# The head bone starts at the canonical neck (the skull base) and ends in an End Site on the canonical
# head (the head's top), as the rig mapper reads them; "Neck" is a zero-length joint the shoulders hang off.
_RIG = [("Hips", None, "pelvis", "spine"), ("Spine", "Hips", "spine", "neck"),
        ("Neck", "Spine", "neck", None), ("Head", "Neck", None, "head")]
for _s, _side in (("l", "Left"), ("r", "Right")):
    _RIG += [("%sShoulder" % _side, "Neck", None, _s + "_shoulder"),
             ("%sArm" % _side, "%sShoulder" % _side, _s + "_shoulder", _s + "_elbow"),
             ("%sForeArm" % _side, "%sArm" % _side, _s + "_elbow", _s + "_wrist"),
             ("%sHand" % _side, "%sForeArm" % _side, _s + "_wrist", None),
             ("%sHipJoint" % _side[0], "Hips", None, _s + "_hip"),
             ("%sUpLeg" % _side, "%sHipJoint" % _side[0], _s + "_hip", _s + "_knee"),
             ("%sLeg" % _side, "%sUpLeg" % _side, _s + "_knee", _s + "_ankle"),
             ("%sFoot" % _side, "%sLeg" % _side, _s + "_ankle", _s + "_toe"),
             ("%sToeBase" % _side, "%sFoot" % _side, _s + "_toe", None)]
_END_SITES = {"Head": None, "LeftHand": (0.0, -1.2, 0.0), "RightHand": (0.0, -1.2, 0.0),
              "LeftToeBase": (0.0, 0.0, 1.0), "RightToeBase": (0.0, 0.0, 1.0)}


def _to_bvh(joints_px, size):
    """Pixels (..., 2) -> BVH (..., 3) in the sagittal plane (X = 0)."""
    p = np.asarray(joints_px, np.float64) / size
    return np.stack([np.zeros(p.shape[:-1]), (rig.GROUND - p[..., 1]) * UNITS_PER_IMAGE,
                     (p[..., 0] - rig.CENTER_X) * UNITS_PER_IMAGE], axis=-1)


def projection(size):
    """3 x 4 matrix: Blender world (the stock importer's (x, -z, y) of BVH space) -> pixels."""
    s = size / UNITS_PER_IMAGE
    return np.array([[0.0, -s, 0.0, rig.CENTER_X * size],
                     [0.0, 0.0, -s, rig.GROUND * size],
                     [0.0, 0.0, 0.0, 1.0]])


def _lateral(name):
    sign = 1.0 if name.startswith(("Left", "lHip")) else -1.0
    if name.endswith("Arm") and not name.endswith("ForeArm"):
        return sign * LATERAL["shoulder"]
    if name.endswith("UpLeg"):
        return sign * LATERAL["hip"]
    return 0.0


def bvh_text(joints_px, rest_px, size, fps):
    """BVH of a 2D side-view motion joints_px (F x J x 2 pixels) with rest pose rest_px (J x 2).
    Bone lengths must be constant over the motion (they are the rest offsets)."""
    motion, rest = _to_bvh(joints_px, size), _to_bvh(rest_px, size)
    frames = motion.shape[0]
    J = rig.J
    position = {}  # BVH joint -> canonical joint its head sits on (clavicle/hip joints: their parent's)
    for name, parent, head, _ in _RIG:
        position[name] = head if head is not None else position[parent]

    def sagittal_angle(v):
        return np.degrees(np.arctan2(v[..., 2], v[..., 1]))

    global_angle, local_angle, lines, columns = {}, {}, ["HIERARCHY"], []
    for name, parent, _, target in _RIG:
        if target is None:
            global_angle[name] = global_angle[parent]
        else:
            a = J[position[name]]
            delta = sagittal_angle(motion[:, J[target]] - motion[:, a]) - sagittal_angle(rest[J[target]] - rest[a])
            global_angle[name] = delta
        local = global_angle[name] - (global_angle[parent] if parent else 0.0)
        local_angle[name] = (local + 180.0) % 360.0 - 180.0
    parents, children = {}, {}
    for name, parent, _, _ in _RIG:
        parents[name] = parent
        children.setdefault(parent, []).append(name)

    def emit(name, depth):
        pad = "\t" * depth
        parent = parents[name]
        offset = rest[J[position[name]]] - (rest[J[position[parent]]] if parent else 0.0)
        offset = offset + np.array([_lateral(name), 0.0, 0.0])
        lines.append("%s%s %s" % (pad, "JOINT" if parent else "ROOT", name))
        lines.append(pad + "{")
        lines.append("%s\tOFFSET %.6f %.6f %.6f" % ((pad,) + tuple(offset)))
        if parent is None:
            lines.append(pad + "\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation")
            columns.append(motion[:, J[position[name]]])
        else:
            lines.append(pad + "\tCHANNELS 3 Zrotation Xrotation Yrotation")
        zeros = np.zeros(frames)
        columns.append(np.stack([zeros, local_angle[name], zeros], axis=1))
        for child in children.get(name, []):
            emit(child, depth + 1)
        if name in _END_SITES:
            end = _END_SITES[name] or tuple(rest[J["head"]] - rest[J["neck"]])  # Head: on to the head's top
            lines.extend([pad + "\tEnd Site", pad + "\t{",
                          "%s\t\tOFFSET %.6f %.6f %.6f" % ((pad,) + end), pad + "\t}"])
        lines.append(pad + "}")

    emit("Hips", 0)
    data = np.hstack(columns)
    lines += ["MOTION", "Frames: %d" % frames, "Frame Time: %.8g" % (1.0 / fps)]
    lines += [" ".join("%.6f" % v for v in row) for row in data]
    return "\n".join(lines) + "\n"


def write_bvh(path, joints_px, rest_px, size, fps):
    """Atomic write of bvh_text(...); returns path."""
    tmp = path + ".tmp"
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(bvh_text(joints_px, rest_px, size, fps))
    os.replace(tmp, path)
    return path
