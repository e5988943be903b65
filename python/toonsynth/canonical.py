"""The canonical joint set every rig is mapped onto, and the bpy-free rig mapper.

The puppet is pinned to these joints, whatever the mocap source called its bones. A joint's
position is the head of the bone that starts there (shoulder = head of the upper arm, ankle =
head of the foot, toe = head of the toe bone or, without one, the foot's tail).

Mapping = preset name tables for the chain ends (hands, feet, toes, head) plus chain structure
for everything between, because the same name means different bones in different exports
("LeftShoulder" is the clavicle in CMU cgspeed files and the upper arm in 3ds Max exports):
  elbow = first real bone above the wrist, shoulder = first real bone above the elbow
          (so the upper arm is the bone two segments above the hand; a clavicle is never picked),
  knee / hip likewise above the ankle,
  pelvis = lowest common ancestor of both hips and the head,
  neck = the head bone's head (the skull base, where neck and head meet: one point in every rig family,
         while the bone called "Neck" starts at 0.80-0.95 of the head's height depending on the rig),
  head = the top of the head: the head bone's tail when the rig gives it a length (an End Site, a
         HeadTop joint); with several children (Mixamo's HeadTop_End beside the eyes) the head of the
         child furthest on along the neck, not their mean; else a head length (HEAD_LENGTH leg lengths) on from the skull base along the
         neck (Bandai, ASF-named and Xia files end the head bone in a zero-length End Site),
  spine = the bone on the pelvis -> neck path whose rest head is nearest their midpoint.
"Real" skips zero-length segments (a head on its child's head, like CMU's LHipJoint) and twist bones.
"""
from dataclasses import dataclass

import numpy as np

CANONICAL_JOINTS = [
    "pelvis", "spine", "neck", "head",
    "l_shoulder", "l_elbow", "l_wrist",
    "r_shoulder", "r_elbow", "r_wrist",
    "l_hip", "l_knee", "l_ankle", "l_toe",
    "r_hip", "r_knee", "r_ankle", "r_toe",
]
CANONICAL_PARENTS = [-1, 0, 1, 2, 2, 4, 5, 2, 7, 8, 0, 10, 11, 12, 0, 14, 15, 16]

# Bone names per source, canonical joint -> candidate names (left side; right side by _mirror).
# Only the chain ends are taken by name; the rest of each table documents the preset and
# counts towards recognising it.
_PRESETS_LEFT = {
    "cmu_cgspeed": {
        "pelvis": ["Hips"], "spine": ["Spine", "LowerBack", "Spine1"], "neck": ["Neck"], "head": ["Head"],
        "l_shoulder": ["LeftArm"], "l_elbow": ["LeftForeArm"], "l_wrist": ["LeftHand"],
        "l_hip": ["LeftUpLeg"], "l_knee": ["LeftLeg"], "l_ankle": ["LeftFoot"], "l_toe": ["LeftToeBase"],
    },
    "cmu_asf": {
        "pelvis": ["root"], "spine": ["upperback", "lowerback", "thorax"], "neck": ["lowerneck"],
        "head": ["head"],
        "l_shoulder": ["lhumerus"], "l_elbow": ["lradius"], "l_wrist": ["lwrist"],
        "l_hip": ["lfemur"], "l_knee": ["ltibia"], "l_ankle": ["lfoot"], "l_toe": ["ltoes"],
    },
    "bandai": {
        "pelvis": ["Hips"], "spine": ["Spine", "Chest"], "neck": ["Neck"], "head": ["Head"],
        "l_shoulder": ["UpperArm_L"], "l_elbow": ["LowerArm_L"], "l_wrist": ["Hand_L"],
        "l_hip": ["UpperLeg_L"], "l_knee": ["LowerLeg_L"], "l_ankle": ["Foot_L"], "l_toe": ["Toes_L"],
    },
    "mixamo": {
        "pelvis": ["mixamorig:Hips"], "spine": ["mixamorig:Spine1", "mixamorig:Spine", "mixamorig:Spine2"],
        "neck": ["mixamorig:Neck"], "head": ["mixamorig:Head"],
        "l_shoulder": ["mixamorig:LeftArm"], "l_elbow": ["mixamorig:LeftForeArm"],
        "l_wrist": ["mixamorig:LeftHand"],
        "l_hip": ["mixamorig:LeftUpLeg"], "l_knee": ["mixamorig:LeftLeg"], "l_ankle": ["mixamorig:LeftFoot"],
        "l_toe": ["mixamorig:LeftToeBase"],
    },
    # 3ds Max style CMU exports: "LeftShoulder" is the upper arm, the clavicle is "LeftCollar".
    "cmu_3dsmax": {
        "pelvis": ["Hips"], "spine": ["Chest", "Spine"], "neck": ["Neck"], "head": ["Head"],
        "l_shoulder": ["LeftShoulder"], "l_elbow": ["LeftElbow", "LeftForeArm"],
        "l_wrist": ["LeftWrist", "LeftHand"],
        "l_hip": ["LeftHip", "LeftUpLeg"], "l_knee": ["LeftKnee", "LeftLeg"],
        "l_ankle": ["LeftAnkle", "LeftFoot"], "l_toe": ["LeftToe", "LeftToeBase"],
    },
    "reallusion": {
        "pelvis": ["CC_Base_Hip"], "spine": ["CC_Base_Spine01", "CC_Base_Waist"], "neck": ["CC_Base_NeckTwist01"],
        "head": ["CC_Base_Head"],
        "l_shoulder": ["CC_Base_L_Upperarm"], "l_elbow": ["CC_Base_L_Forearm"], "l_wrist": ["CC_Base_L_Hand"],
        "l_hip": ["CC_Base_L_Thigh"], "l_knee": ["CC_Base_L_Calf"], "l_ankle": ["CC_Base_L_Foot"],
        "l_toe": ["CC_Base_L_ToeBase"],
    },
}

_SWAPS = [("Left", "Right"), ("_L_", "_R_"), ("_L", "_R")]


def _mirror(name):
    """Right-side name of a left-side preset name (LeftArm -> RightArm, lhumerus -> rhumerus, Hand_L -> Hand_R)."""
    for left, right in _SWAPS:
        if left in name:
            return name.replace(left, right)
    prefix, sep, base = name.rpartition(":")
    if base.startswith("l"):  # ASF names: lhumerus, lfoot ...
        return prefix + sep + "r" + base[1:]
    raise AssertionError("preset name %r has no right-side form" % name)


def _full_table(left):
    table = {}
    for joint, cands in left.items():
        table[joint] = list(cands)
        if joint.startswith("l_"):
            table["r_" + joint[2:]] = [_mirror(c) for c in cands]
    return table


PRESETS = {name: _full_table(left) for name, left in _PRESETS_LEFT.items()}
_BY_NAME = ["head", "l_wrist", "r_wrist", "l_ankle", "r_ankle"]
# Skull base to head top, in leg lengths (thigh + shin), for rigs whose head bone has no length:
# the CMU cgspeed files, which do give it, measure 0.107-0.118 (seven files).
HEAD_LENGTH = 0.11


class RigMappingError(ValueError):
    """The rig cannot be mapped onto the canonical joints; the message names what is missing."""


@dataclass(frozen=True)
class RigMapping:
    """Which bone gives each canonical joint: bones[j], at its tail when use_tail[j] (else its head).
    head_extension (bone, length): the head joint is instead `length` on from bones[head]'s head, away
    from that bone's head (the neck's direction), for rigs whose head bone has no length."""
    preset: str
    bones: tuple
    use_tail: tuple
    head_extension: tuple = ()

    def joint_positions(self, bone_names, heads, tails=None):
        """Canonical joint positions (..., J, D) from per-bone heads/tails (..., N, D) ordered as bone_names."""
        index = {n: i for i, n in enumerate(bone_names)}
        heads = np.asarray(heads, dtype=np.float64)
        idx = np.array([index[b] for b in self.bones])
        out = heads[..., idx, :].copy()
        if any(self.use_tail):
            if tails is None:
                raise ValueError("tails: needed, joints %s sit on bone tails"
                                 % [CANONICAL_JOINTS[j] for j, t in enumerate(self.use_tail) if t])
            tails = np.asarray(tails, dtype=np.float64)
            for j, t in enumerate(self.use_tail):
                if t:
                    out[..., j, :] = tails[..., idx[j], :]
        if self.head_extension:
            h = CANONICAL_JOINTS.index("head")
            base = heads[..., idx[h], :]
            d = base - heads[..., index[self.head_extension[0]], :]
            n = np.linalg.norm(d, axis=-1, keepdims=True)
            out[..., h, :] = base + self.head_extension[1] * d / np.maximum(n, 1e-300)
        return out


def _norm(name):
    return name.rpartition(":")[2].lower()


class _Rig:
    def __init__(self, names, parents, heads, tails):
        self.names = [str(n) for n in names]
        n = len(self.names)
        if n == 0:
            raise RigMappingError("rig has no bones")
        if len(set(self.names)) != n:
            raise RigMappingError("bone names: duplicates")
        index = {b: i for i, b in enumerate(self.names)}
        self.parent = []
        for p in parents:
            if p is None or (isinstance(p, (int, np.integer)) and p < 0):
                self.parent.append(-1)
            elif isinstance(p, str):
                if p not in index:
                    raise RigMappingError("parents: unknown bone %r" % p)
                self.parent.append(index[p])
            else:
                self.parent.append(int(p))
        if len(self.parent) != n:
            raise RigMappingError("parents: %d entries for %d bones" % (len(self.parent), n))
        self.heads = np.asarray(heads, dtype=np.float64).reshape(n, 3)
        self.tails = None if tails is None else np.asarray(tails, dtype=np.float64).reshape(n, 3)
        self.children = [[] for _ in range(n)]
        for i, p in enumerate(self.parent):
            if p >= n:
                raise RigMappingError("parents: index %d out of range" % p)
            if p >= 0:
                self.children[p].append(i)
        for i in range(n):  # every chain must reach a root
            seen, k = set(), i
            while k >= 0:
                if k in seen:
                    raise RigMappingError("parents: cycle through bone %r" % self.names[i])
                seen.add(k)
                k = self.parent[k]
        span = self.heads.max(axis=0) - self.heads.min(axis=0)
        self.eps = 1e-6 * max(float(np.max(span)), 1e-9)
        self.raw = {b.lower(): i for i, b in enumerate(self.names)}
        self.stripped = {}
        for i, b in enumerate(self.names):
            self.stripped.setdefault(_norm(b), i)

    def find(self, cand):
        """Bone index for a preset name: exact (case-insensitive) first, then ignoring a namespace prefix."""
        if cand.lower() in self.raw:
            return self.raw[cand.lower()], True
        i = self.stripped.get(_norm(cand))
        return i, False

    def ancestors(self, i):
        out = []
        while self.parent[i] >= 0:
            i = self.parent[i]
            out.append(i)
        return out

    def real_parent(self, i):
        """The parent that starts a real segment ending at bone i: skips zero-length and twist bones."""
        p = self.parent[i]
        while p >= 0 and (np.linalg.norm(self.heads[p] - self.heads[i]) <= self.eps
                          or "twist" in self.names[p].lower()):
            p = self.parent[p]
        return p

    def lca(self, bones):
        common = None
        for b in bones:
            chain = [b] + self.ancestors(b)
            common = chain if common is None else [c for c in common if c in set(chain)]
        return common[0] if common else -1

    def path_down(self, top, bottom):
        """Bones from top (exclusive) down to bottom (inclusive); None if top is not above bottom."""
        chain = [bottom] + self.ancestors(bottom)
        if top not in chain:
            return None
        return list(reversed(chain[:chain.index(top)]))


def _choose_preset(rig):
    best, best_score = None, -1.0
    for name, table in PRESETS.items():
        score = 0.0
        for cands in table.values():
            hits = [rig.find(c) for c in cands]
            exact = any(i is not None and e for i, e in hits)
            score += 1.0 if exact else (0.5 if any(i is not None for i, _ in hits) else 0.0)
        if score > best_score:
            best, best_score = name, score
    return best


def map_rig(names, parents, heads, tails=None, preset=None, rig_name="rig"):
    """Map a rig onto CANONICAL_JOINTS.

    names: bone names; parents: per bone the parent's name, index or None/-1 for a root;
    heads: rest-pose bone head positions (N x 3); tails: optional rest tails (N x 3), used for the
    toe when the foot has no toe bone. preset: force one of PRESETS (default: the best-matching one).
    Raises RigMappingError naming the canonical joints that could not be found.
    """
    rig = _Rig(names, parents, heads, tails)
    if preset is not None and preset not in PRESETS:
        raise RigMappingError("preset: %r is not one of %s" % (preset, sorted(PRESETS)))
    preset = preset or _choose_preset(rig)
    order = [preset] + [p for p in PRESETS if p != preset]
    found = {}

    def by_name(joint):
        for p in order:
            for cand in PRESETS[p][joint]:
                i, _ = rig.find(cand)
                if i is not None:
                    return i
        return None

    for joint in _BY_NAME:
        i = by_name(joint)
        if i is not None:
            found[joint] = i
    for side in "lr":
        for end, mid, top in (("wrist", "elbow", "shoulder"), ("ankle", "knee", "hip")):
            e = found.get(side + "_" + end)
            if e is None:
                continue
            m = rig.real_parent(e)
            t = rig.real_parent(m) if m >= 0 else -1
            if m >= 0:
                found[side + "_" + mid] = m
            if t >= 0:
                found[side + "_" + top] = t

    hips = [found.get("l_hip"), found.get("r_hip")]
    if None not in hips and "head" in found:
        pelvis = rig.lca(hips + [found["head"]])
        if pelvis >= 0 and pelvis not in hips:
            found["pelvis"] = pelvis
    head_extension = ()
    use_tail = {}
    if "head" in found and "pelvis" in found:
        h = found["head"]
        found["neck"] = h  # the skull base: the head joint moves to the head's top below
        legs = [found.get(s + "_" + j) for s in "lr" for j in ("hip", "knee", "ankle")]
        leg = (np.mean([np.linalg.norm(rig.heads[legs[i]] - rig.heads[legs[i + 1]]) for i in (0, 1, 3, 4)])
               * 2 if None not in legs else 0.0)
        below = rig.real_parent(h)
        up = rig.heads[h] - rig.heads[below] if below >= 0 else np.zeros(3)
        def top_ok(t):  # long enough and pointing on along the neck, not off sideways
            return np.linalg.norm(t) >= 0.5 * HEAD_LENGTH * leg and t @ up >= 0.5 * np.linalg.norm(t) * np.linalg.norm(up)
        # A head bone with several children (Mixamo: HeadTop_End beside the eyes) has its tail at their
        # mean, short of the top: the top is then the child furthest on along the neck.
        kids = [c for c in rig.children[h] if leg > 0 and top_ok(rig.heads[c] - rig.heads[h])]
        top_child = max(kids, key=lambda c: (rig.heads[c] - rig.heads[h]) @ up) if kids and len(rig.children[h]) > 1 else None
        if top_child is not None:
            found["head"] = top_child
        elif rig.tails is not None and leg > 0 and top_ok(rig.tails[h] - rig.heads[h]):
            use_tail["head"] = True
        elif below >= 0 and leg > 0 and below != found["pelvis"]:
            head_extension = (rig.names[below], float(HEAD_LENGTH * leg))
        else:
            found.pop("head")  # no top of the head to be had: reported below with the other missing joints
    if "neck" in found:
        path = rig.path_down(found["pelvis"], found["neck"])
        inner = path[:-1] if path else []
        if inner:
            mid = 0.5 * (rig.heads[found["pelvis"]] + rig.heads[found["neck"]])
            found["spine"] = min(inner, key=lambda i: np.linalg.norm(rig.heads[i] - mid))

    for side in "lr":
        ankle = found.get(side + "_ankle")
        if ankle is None:
            continue
        toe = by_name(side + "_toe")
        if toe is not None and ankle in rig.ancestors(toe):
            found[side + "_toe"] = toe
        elif rig.tails is not None:
            found[side + "_toe"], use_tail[side + "_toe"] = ankle, True
        elif len(rig.children[ankle]) == 1:
            found[side + "_toe"] = rig.children[ankle][0]

    missing = [j for j in CANONICAL_JOINTS if j not in found]
    if missing:
        raise RigMappingError("%s: no bones found for canonical joints %s (best preset %r; bones: %s)"
                              % (rig_name, ", ".join(missing), preset, ", ".join(rig.names[:40])))
    _check_structure(rig, found, rig_name)
    return RigMapping(preset=preset,
                      bones=tuple(rig.names[found[j]] for j in CANONICAL_JOINTS),
                      use_tail=tuple(bool(use_tail.get(j)) for j in CANONICAL_JOINTS),
                      head_extension=head_extension)


def _check_structure(rig, found, rig_name):
    """Every canonical joint must lie below its canonical parent in the rig (ancestor, or itself for a tail toe)."""
    bad = []
    for j, name in enumerate(CANONICAL_JOINTS):
        p = CANONICAL_PARENTS[j]
        if p < 0:
            continue
        b, pb = found[name], found[CANONICAL_JOINTS[p]]
        if name.endswith("_shoulder"):
            pb = found["spine"]  # shoulders hang off the upper spine, not always off the neck bone
        if b == pb and (name.endswith("_toe") or name == "head"):
            continue  # on the same bone's tail (or on from its head)
        if pb not in rig.ancestors(b):
            bad.append("%s (%s is not below %s)" % (name, rig.names[b], rig.names[pb]))
    on_heads = [b for n, b in found.items() if not (n.endswith("_toe") and b == found[n[:2] + "ankle"])
                and n != "head"]
    if len(set(on_heads)) < len(on_heads):
        bad.append("two canonical joints on one bone")
    if bad:
        raise RigMappingError("%s: chain structure does not fit the canonical skeleton: %s"
                              % (rig_name, "; ".join(bad)))
