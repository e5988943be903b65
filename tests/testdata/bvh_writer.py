"""Procedural BVH motion (walk, run, jump) on a CMU-like skeleton, so tests never need downloads.

The skeleton copies the CMU cgspeed layout (Y up, facing +Z, the character's left at +X, CMU units:
hip height about 17), optionally with CMU ASF names (root, lfemur, lhumerus ...) or as a Mixamo rig
(`names="mixamo"`, see _mixamo_joints). Poses are built as rotation matrices and written as Euler
angles in the requested channel order, so a reader that gets the order wrong gets the motion wrong.
"""
import math

import numpy as np

# (cgspeed name, ASF name, parent, offset, end site offset or None); left side, mirrored below.
_TORSO = [
    ("Hips", "root", None, (0.0, 0.0, 0.0), None),
    ("LowerBack", "lowerback", "Hips", (0.0, 0.0, 0.0), None),
    ("Spine", "upperback", "LowerBack", (0.0, 2.05, -0.14), None),
    ("Spine1", "thorax", "Spine", (0.0, 2.06, -0.06), None),
    ("Neck", "lowerneck", "Spine1", (0.0, 0.0, 0.0), None),
    ("Neck1", "upperneck", "Neck", (0.0, 1.57, 0.15), None),
    ("Head", "head", "Neck1", (0.0, 1.56, -0.10), (0.0, 1.63, -0.05)),
]
_LEFT = [
    ("LHipJoint", "lhipjoint", "Hips", (0.0, 0.0, 0.0), None),
    ("LeftUpLeg", "lfemur", "LHipJoint", (1.66, -1.80, 0.62), None),
    ("LeftLeg", "ltibia", "LeftUpLeg", (0.0, -7.40, 0.0), None),
    ("LeftFoot", "lfoot", "LeftLeg", (0.0, -7.20, 0.0), None),
    ("LeftToeBase", "ltoes", "LeftFoot", (0.0, -0.55, 2.15), (0.0, 0.0, 1.11)),
    ("LeftShoulder", "lclavicle", "Spine1", (0.0, 0.0, 0.0), None),
    ("LeftArm", "lhumerus", "LeftShoulder", (3.54, 0.90, -0.17), None),
    ("LeftForeArm", "lradius", "LeftArm", (4.87, 0.0, 0.0), None),
    ("LeftHand", "lwrist", "LeftForeArm", (3.36, 0.0, 0.0), (1.20, 0.0, 0.0)),
]
HIP_HEIGHT = 17.0


def _right(name):
    if name.startswith("Left"):
        return "Right" + name[4:]
    if name.startswith("L") and name[1].isupper():
        return "R" + name[1:]
    return "r" + name[1:]


def _skeleton():
    joints = list(_TORSO)
    for j in _LEFT:
        joints.append(j)
    for cg, asf, parent, off, end in _LEFT:
        joints.append((_right(cg), _right(asf), parent if parent in ("Hips", "Spine1") else _right(parent),
                       (-off[0], off[1], off[2]), None if end is None else (-end[0], end[1], end[2])))
    return joints


# Mixamo's rig, as its exports name and lay it out: every bone "mixamorig:"-prefixed; Hips -> Spine ->
# Spine1 -> Spine2 -> Neck -> Head -> HeadTop_End (a joint, with the eyes beside it under Head); the
# thighs hang off Hips directly; ToeBase -> Toe_End and 4-joint fingers end the chains; centimetres,
# Y up, facing +Z, 30 fps. Its proportions here are this generator's CMU-like ones (scaled to cm):
# what it tests is the naming, hierarchy, units and axes, and it moves exactly as the cgspeed rig does.
# {cgspeed name: Mixamo name}; cgspeed joints not listed (LowerBack, Neck, LHipJoint: zero offsets, no
# rotation of their own) are left out.
_MIXAMO_NAMES = {"Hips": "Hips", "Spine": "Spine1", "Spine1": "Spine2", "Neck1": "Neck", "Head": "Head"}
for _side in ("Left", "Right"):
    _MIXAMO_NAMES.update({_side + n: _side + n for n in ("UpLeg", "Leg", "Foot", "ToeBase", "Shoulder", "Arm",
                                                          "ForeArm", "Hand")})
MIXAMO_CM = 5.6  # centimetres per CMU unit: hip height about 95 cm


def _mixamo_joints():
    """(pose key, written name, parent key, offset, end site) rows of the Mixamo rig, in CMU units."""
    by_name = {j[0]: j for j in _skeleton()}
    rows = []
    for cg, _, parent, off, end in _skeleton():
        if cg not in _MIXAMO_NAMES:
            continue
        while parent is not None and parent not in _MIXAMO_NAMES:  # skipped joints have zero offsets
            parent = by_name[parent][2]
        if cg == "Spine":  # Mixamo's Spine -> Spine1: the segment split in two, turning where it did
            rows.append(("Spine_mx", "Spine", parent, (0.0, 0.5 * off[1], 0.5 * off[2]), None))
            rows.append((cg, "Spine1", "Spine_mx", (0.0, 0.5 * off[1], 0.5 * off[2]), None))
            continue
        rows.append((cg, _MIXAMO_NAMES[cg], parent, off, None))
        side = "Left" if cg.startswith("Left") else "Right"
        sx = 1.0 if side == "Left" else -1.0
        if cg == "Head":
            rows.append(("HeadTop_End", "HeadTop_End", cg, end, (0.0, 0.0, 0.0)))
            for eye, ex in (("LeftEye", 0.55), ("RightEye", -0.55)):
                rows.append((eye, eye, cg, (ex, 0.75, 0.9), (0.0, 0.0, 0.35)))
        elif cg.endswith("ToeBase"):
            rows.append((side + "Toe_End", side + "Toe_End", cg, end, (0.0, 0.0, 0.0)))
        elif cg.endswith("Hand"):
            for finger, start in (("Index", (end[0] * sx, 0.0, 0.35)), ("Thumb", (0.35 * sx, -0.1, 0.45))):
                prev = cg
                for k in range(1, 5):
                    key = "%sHand%s%d" % (side, finger, k)
                    step = start if k == 1 else (sx * 0.45, 0.0, 0.0) if finger == "Index" else (sx * 0.3, 0.0, 0.3)
                    rows.append((key, key, prev, step, (0.0, 0.0, 0.0) if k == 4 else None))
                    prev = key
    return rows


def rot(axis, deg):
    """(F, 3, 3) rotations about axis 'x', 'y' or 'z' by per-frame angles in degrees."""
    a = np.radians(np.atleast_1d(np.asarray(deg, dtype=np.float64)))
    c, s = np.cos(a), np.sin(a)
    k = "xyz".index(axis)
    i, j = [(1, 2), (2, 0), (0, 1)][k]
    out = np.zeros(a.shape + (3, 3))
    out[:, k, k] = 1.0
    out[:, i, i] = c
    out[:, j, j] = c
    out[:, i, j] = -s
    out[:, j, i] = s
    return out


def matrix_to_euler(m, order):
    """Angles in degrees (F, 3), listed in `order` (e.g. 'ZXY'), with m = R_order[0] R_order[1] R_order[2]."""
    a, b, c = ("XYZ".index(ch) for ch in order.upper())
    if sorted((a, b, c)) != [0, 1, 2]:
        raise ValueError("channel_order: %r is not a permutation of XYZ" % order)
    e = 1.0 if (a, b, c) in ((0, 1, 2), (1, 2, 0), (2, 0, 1)) else -1.0
    beta = np.arcsin(np.clip(e * m[:, a, c], -1.0, 1.0))
    alpha = np.arctan2(-e * m[:, b, c], m[:, c, c])
    gamma = np.arctan2(-e * m[:, a, b], m[:, a, a])
    return np.degrees(np.stack([alpha, beta, gamma], axis=1))


def _smooth_bump(u, start, end):
    """sin^2 bump that is 0 outside [start, end] and 1 in its middle."""
    s = np.clip((u - start) / (end - start), 0.0, 1.0)
    return np.sin(np.pi * s) ** 2


def _gait(t, period, swing_deg, hip_deg, knee_deg, bob, lean_deg):
    """Local rotations and root height offset of a walk/run cycle (left leg forward at phase pi/2)."""
    phi = 2.0 * np.pi * t / period
    pose = {}
    for side, ph, sx in (("L", phi, 1.0), ("R", phi + np.pi, -1.0)):
        hip = hip_deg * np.sin(ph)
        knee = 5.0 + knee_deg * (0.5 + 0.5 * np.cos(ph)) ** 2  # bends most while the leg swings forward
        ankle = 10.0 * np.sin(ph + 0.5)
        up, low, foot = ("LeftUpLeg", "LeftLeg", "LeftFoot") if side == "L" else ("RightUpLeg", "RightLeg", "RightFoot")
        pose[up] = rot("x", -hip) @ rot("z", sx * 2.0)
        pose[low] = rot("x", knee)
        pose[foot] = rot("x", ankle - 0.3 * knee)
        arm, fore = ("LeftArm", "LeftForeArm") if side == "L" else ("RightArm", "RightForeArm")
        swing = -swing_deg * np.sin(ph)  # opposite to the same side's leg
        pose[arm] = rot("x", -swing) @ rot("z", -sx * 78.0)
        pose[fore] = rot("y", -sx * (15.0 + 0.6 * swing_deg * (0.5 - 0.5 * np.sin(ph))))
    pose["Spine"] = rot("x", np.full_like(phi, lean_deg)) @ rot("y", -4.0 * np.sin(phi))
    pose["Neck1"] = rot("x", -0.5 * lean_deg + 2.0 * np.sin(2 * phi))
    pose["Hips"] = rot("y", 5.0 * np.sin(phi)) @ rot("z", 2.0 * np.cos(phi))
    return pose, bob * np.cos(2.0 * phi)


def _jump(u, swing_deg):
    """Local rotations and root height offset (crouch only) of a standing jump over clip time u in [0, 1)."""
    crouch = _smooth_bump(u, 0.05, 0.40) + _smooth_bump(u, 0.60, 0.95)
    pose = {}
    for side, sx in (("L", 1.0), ("R", -1.0)):
        w = "Left" if side == "L" else "Right"
        pose[w + "UpLeg"] = rot("x", -70.0 * crouch) @ rot("z", sx * 3.0)
        pose[w + "Leg"] = rot("x", 120.0 * crouch)
        pose[w + "Foot"] = rot("x", -45.0 * crouch)
        arm_up = swing_deg * (2.0 * _smooth_bump(u, 0.35, 0.65) - crouch)
        pose[w + "Arm"] = rot("x", -arm_up) @ rot("z", -sx * 75.0)
        pose[w + "ForeArm"] = rot("y", -sx * (10.0 + 20.0 * crouch))
    pose["Spine"] = rot("x", 25.0 * crouch)
    return pose, -3.2 * crouch


def make_motion(motion="walk", frames=120, fps=120.0, stride=None, speed=None, arm_swing=None, cyclic=True,
                jump_height=6.0, heading_deg=0.0, tpose_first=False):
    """Per-frame root positions (F, 3) and local rotations {cgspeed joint name: (F, 3, 3)}.

    walk/run: stride = step length, speed = forward speed (units per second), arm_swing in degrees;
    cyclic makes the clip a whole number of gait cycles (frame F would equal frame 0 up to the root's
    forward travel). jump: a standing jump `jump_height` high that travels `stride` forward.
    tpose_first prepends a T-pose reference frame (all rotations zero), as CMU files have.
    """
    defaults = {"walk": (12.0, 24.0, 25.0), "run": (22.0, 60.0, 45.0), "jump": (6.0, 0.0, 60.0)}
    if motion not in defaults:
        raise ValueError("motion: %r is not one of %s" % (motion, sorted(defaults)))
    if frames < 2:
        raise ValueError("frames: need at least 2, got %r" % frames)
    if not fps > 0:
        raise ValueError("fps: must be positive, got %r" % fps)
    d_stride, d_speed, d_swing = defaults[motion]
    stride = d_stride if stride is None else float(stride)
    speed = d_speed if speed is None else float(speed)
    arm_swing = d_swing if arm_swing is None else float(arm_swing)
    t = np.arange(frames) / fps
    duration = frames / fps
    root = np.zeros((frames, 3))
    if motion in ("walk", "run"):
        if not speed > 0 or not stride > 0:
            raise ValueError("stride and speed: must be positive for %s" % motion)
        period = 2.0 * stride / speed
        if cyclic:
            period = duration / max(1, round(duration / period))
        run = motion == "run"
        pose, dy = _gait(t, period, arm_swing, 40.0 if run else 25.0, 90.0 if run else 55.0,
                         1.0 if run else 0.3, 12.0 if run else 2.0)
        root[:, 1] = HIP_HEIGHT - (1.2 if run else 0.3) + dy
        forward = speed * t
    else:
        u = t / duration
        pose, dy = _jump(u, arm_swing)
        s = np.clip((u - 0.35) / 0.3, 0.0, 1.0)
        flight = np.where((u > 0.35) & (u < 0.65), 4.0 * jump_height * s * (1.0 - s), 0.0)
        root[:, 1] = HIP_HEIGHT + dy + flight
        forward = stride * (3.0 * s ** 2 - 2.0 * s ** 3)
    h = math.radians(heading_deg)
    root[:, 0] = math.sin(h) * forward
    root[:, 2] = math.cos(h) * forward
    pose["Hips"] = rot("y", np.full(frames, heading_deg)) @ pose.get("Hips", np.broadcast_to(np.eye(3), (frames, 3, 3)))
    if tpose_first:
        root = np.vstack([[0.0, HIP_HEIGHT, 0.0], root])
        pose = {k: np.concatenate([np.eye(3)[None], v]) for k, v in pose.items()}
    return root, pose


def bvh_text(motion="walk", frames=120, fps=120.0, names="cgspeed", channel_order="ZXY",
             positions_everywhere=False, **motion_args):
    """The BVH file text. names: 'cgspeed' (Hips, LeftUpLeg ...), 'asf' (root, lfemur ...) or 'mixamo'
    (Mixamo's rig in centimetres, _mixamo_joints; pass fps=30 as Mixamo exports);
    positions_everywhere: every joint gets position channels (holding its offset), as Bandai files do."""
    if names not in ("cgspeed", "asf", "mixamo"):
        raise ValueError("names: %r is not 'cgspeed', 'asf' or 'mixamo'" % names)
    order = channel_order.upper()
    matrix_to_euler(np.eye(3)[None], order)  # validates the order
    root_pos, pose = make_motion(motion, frames, fps, **motion_args)
    n_frames = root_pos.shape[0]
    if names == "mixamo":
        unit, joints = MIXAMO_CM, [(k, "mixamorig:" + w, p, o, e) for k, w, p, o, e in _mixamo_joints()]
    else:
        unit, joints = 1.0, [(cg, cg if names == "cgspeed" else asf, p, o, e) for cg, asf, p, o, e in _skeleton()]
    children = {}
    for j in joints:
        children.setdefault(j[2], []).append(j)
    rot_ch = ["%srotation" % c for c in order]
    pos_ch = ["Xposition", "Yposition", "Zposition"]
    lines, columns = ["HIERARCHY"], []

    def emit(j, depth):
        key, written, parent, off, end = j
        off = unit * np.asarray(off, dtype=np.float64)
        pad = "\t" * depth
        lines.append("%s%s %s" % (pad, "ROOT" if parent is None else "JOINT", written))
        lines.append(pad + "{")
        lines.append("%s\tOFFSET %.6f %.6f %.6f" % ((pad,) + tuple(off)))
        has_pos = parent is None or positions_everywhere
        chans = (pos_ch if has_pos else []) + rot_ch
        lines.append("%s\tCHANNELS %d %s" % (pad, len(chans), " ".join(chans)))
        m = pose.get(key, np.broadcast_to(np.eye(3), (n_frames, 3, 3)))
        cols = [matrix_to_euler(np.asarray(m), order)]
        if has_pos:
            cols.insert(0, unit * root_pos if parent is None else np.broadcast_to(off, (n_frames, 3)))
        columns.append(np.hstack(cols))
        for c in children.get(key, []):
            emit(c, depth + 1)
        if end is not None:
            lines.append(pad + "\tEnd Site")
            lines.append(pad + "\t{")
            lines.append("%s\t\tOFFSET %.6f %.6f %.6f" % ((pad,) + tuple(unit * np.asarray(end, dtype=np.float64))))
            lines.append(pad + "\t}")
        lines.append(pad + "}")

    emit(joints[0], 0)
    data = np.hstack(columns)
    lines += ["MOTION", "Frames: %d" % n_frames, "Frame Time: %.8g" % (1.0 / fps)]
    lines += [" ".join("%.6f" % v for v in row) for row in data]
    return "\n".join(lines) + "\n"


def write_bvh(path, motion="walk", **kwargs):
    """Write a procedural BVH (see bvh_text and make_motion for the parameters); returns path."""
    text = bvh_text(motion, **kwargs)
    with open(path, "w", encoding="utf-8") as f:
        f.write(text)
    return path
