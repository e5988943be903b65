"""The demo character's 2D side-view rig and its procedural gaits (walk, sneak, run).

Everything here is in units of the image size S (multiply by S for pixels), x right, y down. The
character faces +x, so its right side faces the viewer (as under the add-on's auto side camera,
side="right"): r_* limbs are the near ones, l_* the far ones.
Gaits are built the way an animator keys a walk on a treadmill: a planted foot slides back at constant
speed, the swing foot travels forward on an arc, knees come from two-bone IK, the pelvis bobs, the
arms swing against the legs. A stylized gait is the same gait with exaggerated parameters evaluated
at the same phases, so source and stylized frames correspond one to one and planted feet stay planted.
"""
from dataclasses import dataclass, replace

import numpy as np

from ..canonical import CANONICAL_JOINTS, CANONICAL_PARENTS

JOINTS = CANONICAL_JOINTS
PARENTS = CANONICAL_PARENTS
J = {name: i for i, name in enumerate(JOINTS)}

# Proportions (fractions of S): a cartoon of about 4.7 heads, feet on the ground line.
GROUND = 0.935
ANKLE_HEIGHT = 0.028
FOOT = np.array([0.062, 0.018])       # ankle -> toe when the foot is flat
THIGH, SHIN = 0.165, 0.165
PELVIS_SPINE, SPINE_NECK, NECK_HEAD = 0.085, 0.105, 0.075
UPPER_ARM, FOREARM = 0.115, 0.105
SHOULDER_DROP = 0.03                   # shoulders sit this far below the neck, along the torso
HIP_DROP = 0.01
CENTER_X = 0.5


@dataclass(frozen=True)
class Gait:
    """One gait cycle. Angles in radians, lengths in S; forward = toward +x."""
    cycle_frames: int
    stride: float          # distance a planted ankle slides back during one stance
    duty: float            # fraction of the cycle a foot is planted
    step_height: float     # swing ankle lift (knee raise follows through IK)
    heel_kick: float       # swing ankle lift early in the swing, behind the body (runs)
    pelvis_height: float   # mean pelvis height above the ground
    bob: float             # pelvis bob amplitude
    bob_phase: float       # cycle phase of the lowest pelvis point
    lean: float            # torso lean
    head_tilt: float       # head bone lean relative to vertical
    arm_mean: float        # upper-arm angle from vertical at rest
    arm_swing: float       # upper-arm swing amplitude
    elbow_mean: float      # elbow flexion at rest
    elbow_swing: float     # extra flexion when the arm is forward
    squash: float = 0.0    # torso/head length loss at foot contacts (stylization)
    stretch: float = 0.0   # torso/head length gain at the passing positions (stylization)


SOURCE_WALK = Gait(cycle_frames=24, stride=0.20, duty=0.6, step_height=0.045, heel_kick=0.01,
                   pelvis_height=0.352, bob=0.010, bob_phase=0.05, lean=0.04, head_tilt=0.02,
                   arm_mean=0.05, arm_swing=0.38, elbow_mean=0.25, elbow_swing=0.25)

# Motion stylization an artist would add (paper section 3.1): bigger arm swing, higher knee raise,
# squash on contacts and stretch on passing positions, a livelier bob.
STYLE = dict(arm_swing_gain=1.6, step_height_gain=1.8, bob_gain=1.5, squash=0.12, stretch=0.06,
             elbow_swing_gain=1.5)

SNEAK = Gait(cycle_frames=48, stride=0.16, duty=0.72, step_height=0.07, heel_kick=0.0,
             pelvis_height=0.285, bob=0.006, bob_phase=0.08, lean=0.30, head_tilt=0.12,
             arm_mean=0.55, arm_swing=0.22, elbow_mean=1.45, elbow_swing=0.2)

RUN = Gait(cycle_frames=16, stride=0.24, duty=0.36, step_height=0.06, heel_kick=0.12,
           pelvis_height=0.33, bob=0.022, bob_phase=0.18, lean=0.22, head_tilt=0.08,
           arm_mean=0.1, arm_swing=0.75, elbow_mean=1.45, elbow_swing=0.25)


def stylized(g: Gait) -> Gait:
    """The exaggerated version of a gait, same timing (the hand-drawn exemplar's motion style)."""
    return replace(g, arm_swing=g.arm_swing * STYLE["arm_swing_gain"],
                   step_height=g.step_height * STYLE["step_height_gain"],
                   bob=g.bob * STYLE["bob_gain"], squash=STYLE["squash"], stretch=STYLE["stretch"],
                   elbow_swing=g.elbow_swing * STYLE["elbow_swing_gain"])


def _dir(angle):
    """Unit vector pointing down, rotated forward (toward +x) by angle."""
    return np.array([np.sin(angle), np.cos(angle)])


def _rot(v, a):
    c, s = np.cos(a), np.sin(a)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])


def _ease(s):
    return s * s * (3.0 - 2.0 * s)


def _two_bone_ik(hip, ankle, l1, l2):
    """Knee position with the knee pointing forward (+x); unreachable ankles get a straight leg."""
    d = ankle - hip
    dist = np.linalg.norm(d)
    dist_c = np.clip(dist, 1e-9, (l1 + l2) * 0.9999)
    cos_a = np.clip((l1 * l1 + dist_c * dist_c - l2 * l2) / (2 * l1 * dist_c), -1.0, 1.0)
    a = np.arccos(cos_a)
    u = d / max(dist, 1e-12)
    # hip->ankle points roughly down; rotating it by -a in y-down coordinates swings the knee forward.
    return hip + l1 * _rot(u, -a)


def _upper_body(pose, pelvis, lean, head_tilt, length_scale):
    spine = pelvis + PELVIS_SPINE * length_scale * -_dir(-lean)
    neck = spine + SPINE_NECK * length_scale * -_dir(-lean * 1.2)
    head = neck + NECK_HEAD * length_scale * -_dir(-head_tilt)
    pose[J["pelvis"]], pose[J["spine"]], pose[J["neck"]], pose[J["head"]] = pelvis, spine, neck, head
    torso_down = _dir(-lean * 1.2) * SHOULDER_DROP * length_scale
    return neck + torso_down


def _arm(pose, side, shoulder, angle, flex):
    elbow = shoulder + UPPER_ARM * _dir(angle)
    wrist = elbow + FOREARM * _dir(angle + flex)
    pose[J[side + "_shoulder"]], pose[J[side + "_elbow"]], pose[J[side + "_wrist"]] = shoulder, elbow, wrist


def _leg(pose, side, hip, ankle, foot_pitch):
    pose[J[side + "_hip"]] = hip
    pose[J[side + "_ankle"]] = ankle
    pose[J[side + "_knee"]] = _two_bone_ik(hip, ankle, THIGH, SHIN)
    pose[J[side + "_toe"]] = ankle + _rot(FOOT, foot_pitch)


def neutral_pose() -> np.ndarray:
    """Template pose (J x 2, units of S): standing, feet a little apart, arms hanging slightly apart."""
    pose = np.zeros((len(JOINTS), 2))
    pelvis = np.array([CENTER_X, GROUND - ANKLE_HEIGHT - HIP_DROP - (THIGH + SHIN) * 0.985])
    shoulder = _upper_body(pose, pelvis, 0.02, 0.0, 1.0)
    _arm(pose, "r", shoulder, 0.16, 0.22)   # the near arm a little forward, the far one back
    _arm(pose, "l", shoulder, -0.14, 0.22)
    for side, dx in (("r", 0.025), ("l", -0.025)):
        hip = pelvis + np.array([0.0, HIP_DROP])
        _leg(pose, side, hip, np.array([CENTER_X + dx, GROUND - ANKLE_HEIGHT]), 0.0)
    return pose


def _foot_track(g: Gait, p):
    """Ankle position and foot pitch of one foot at its own cycle phase p in [0, 1)."""
    ground_ankle = GROUND - ANKLE_HEIGHT
    heel_off = 0.7  # fraction of the stance after which the heel lifts and the foot rolls on the toe
    max_pitch, strike_pitch = 0.55, -0.25

    def stance(q):
        x = CENTER_X + g.stride / 2 - g.stride * q
        pitch = strike_pitch * (1.0 - _ease(min(q / 0.15, 1.0)))
        if q > heel_off:  # roll over the toe: the toe stays on the ground where a flat foot put it
            pitch = max_pitch * _ease((q - heel_off) / (1.0 - heel_off))
            toe = np.array([x, ground_ankle]) + FOOT
            return toe - _rot(FOOT, pitch), pitch
        return np.array([x, ground_ankle]), pitch

    if p < g.duty:
        return stance(p / g.duty)
    s = (p - g.duty) / (1.0 - g.duty)
    start, p0 = stance(1.0)
    end, p1 = stance(0.0)
    e = _ease(s)
    ankle = start + (end - start) * e
    ankle[1] -= g.step_height * np.sin(np.pi * s) + g.heel_kick * np.sin(np.pi * min(s / 0.6, 1.0)) ** 2 * (1 - e)
    return ankle, p0 + (p1 - p0) * e


def gait_frames(g: Gait, frames: int = None) -> np.ndarray:
    """F x J x 2 joint positions (units of S) for `frames` frames (default: one cycle); cyclic."""
    frames = g.cycle_frames if frames is None else frames
    out = np.zeros((frames, len(JOINTS), 2))
    scales = torso_length_scale(g, frames)
    for f in range(frames):
        phase = (f / g.cycle_frames) % 1.0
        bob = np.cos(4 * np.pi * (phase - g.bob_phase))  # 1 at the lowest point (two per cycle)
        pelvis = np.array([CENTER_X, GROUND - g.pelvis_height + g.bob * bob])
        pose = out[f]
        shoulder = _upper_body(pose, pelvis, g.lean, g.head_tilt, scales[f])
        for side, offset in (("l", 0.0), ("r", 0.5)):
            p = (phase + offset) % 1.0
            forward = -np.cos(2 * np.pi * p)  # arm opposite to its leg: back when that foot strikes
            _arm(pose, side, shoulder, g.arm_mean + g.arm_swing * forward,
                 g.elbow_mean + g.elbow_swing * max(forward, 0.0))
            ankle, pitch = _foot_track(g, p)
            _leg(pose, side, pelvis + np.array([0.0, HIP_DROP]), ankle, pitch)
    return out


def torso_length_scale(g: Gait, frames: int = None) -> np.ndarray:
    """Per frame, the factor the gait applies to the torso and head bones (squash and stretch)."""
    frames = g.cycle_frames if frames is None else frames
    contact = np.cos(4 * np.pi * (np.arange(frames) / g.cycle_frames))  # 1 at the two foot contacts
    return 1.0 + g.stretch * (1.0 - contact) / 2.0 - g.squash * (1.0 + contact) / 2.0
