"""Rig mapper: each preset's naming, the ambiguous names, and rigs that cannot be mapped."""
import numpy as np
import pytest

from toonsynth.canonical import (CANONICAL_JOINTS, CANONICAL_PARENTS, PRESETS, RigMappingError,
                                 map_rig)


def build(spec):
    """spec: list of (name, parent name or None, offset from the parent's head) -> names, parents, heads."""
    names, parents, heads, pos = [], [], [], {}
    for name, parent, off in spec:
        p = np.zeros(3) if parent is None else pos[parent]
        pos[name] = p + np.asarray(off, dtype=float)
        names.append(name)
        parents.append(parent)
        heads.append(pos[name])
    return names, parents, np.array(heads)


def side(s, x):
    return (x, 0, 0) if s == "L" else (-x, 0, 0)


def cgspeed(prefix="", clavicle=True, arm="LeftArm"):
    spec = [(prefix + "Hips", None, (0, 17, 0)),
            (prefix + "LowerBack", prefix + "Hips", (0, 0, 0)),
            (prefix + "Spine", prefix + "LowerBack", (0, 2, 0)),
            (prefix + "Spine1", prefix + "Spine", (0, 2, 0)),
            (prefix + "Neck", prefix + "Spine1", (0, 0, 0)),
            (prefix + "Neck1", prefix + "Neck", (0, 1.5, 0)),
            (prefix + "Head", prefix + "Neck1", (0, 1.5, 0))]
    for s, word in (("L", "Left"), ("R", "Right")):
        sx = 1 if s == "L" else -1
        upper = arm.replace("Left", word)
        parent = prefix + "Spine1"
        if clavicle:
            spec.append((prefix + word + "Shoulder", parent, (0, 0, 0)))
            spec.append((prefix + upper, prefix + word + "Shoulder", (3.5 * sx, 0.9, 0)))
        else:
            spec.append((prefix + upper, parent, (3.5 * sx, 0.9, 0)))
        spec += [(prefix + word + "ForeArm", prefix + upper, (4.8 * sx, 0, 0)),
                 (prefix + word + "Hand", prefix + word + "ForeArm", (3.3 * sx, 0, 0)),
                 (prefix + word[0] + "Thumb", prefix + word + "Hand", (0.5 * sx, 0, 0.5)),
                 (prefix + s + "HipJoint", prefix + "Hips", (0, 0, 0)),
                 (prefix + word + "UpLeg", prefix + s + "HipJoint", (1.6 * sx, -1.8, 0.6)),
                 (prefix + word + "Leg", prefix + word + "UpLeg", (0, -7.2, 0)),
                 (prefix + word + "Foot", prefix + word + "Leg", (0, -6.9, 0)),
                 (prefix + word + "ToeBase", prefix + word + "Foot", (0, -0.5, 2.1))]
    return spec


def asf():
    spec = [("root", None, (0, 90, 0)), ("lowerback", "root", (0, 0, 0)),
            ("upperback", "lowerback", (0, 12, 0)), ("thorax", "upperback", (0, 12, 0)),
            ("lowerneck", "thorax", (0, 12, 0)), ("upperneck", "lowerneck", (0, 10, 0)),
            ("head", "upperneck", (0, 10, 0))]
    for s in "lr":
        sx = 1 if s == "l" else -1
        spec += [(s + "clavicle", "thorax", (0, 12, 0)), (s + "humerus", s + "clavicle", (20 * sx, 4, 0)),
                 (s + "radius", s + "humerus", (0, -30, 0)), (s + "wrist", s + "radius", (0, -19, 0)),
                 (s + "hand", s + "wrist", (0, -9, 0)), (s + "fingers", s + "hand", (0, -3, 0)),
                 (s + "femur", "root", (9 * sx, -9, 4)), (s + "tibia", s + "femur", (0, -38, 0)),
                 (s + "foot", s + "tibia", (0, -43, 0)), (s + "toes", s + "foot", (0, -14, -3))]
    return spec


def bandai():
    # Bandai's rest skeleton lies along +X and a static joint_Root sits above the moving Hips.
    spec = [("joint_Root", None, (0, 0, 0)), ("Hips", "joint_Root", (90, 0, 0)),
            ("Spine", "Hips", (10, 0, 0)), ("Chest", "Spine", (15, 0, 0)), ("Neck", "Chest", (20, 0, 0)),
            ("Head", "Neck", (10, 0, 0))]
    for s in "LR":
        sy = 1 if s == "L" else -1
        spec += [("Shoulder_" + s, "Chest", (18, 3 * sy, 0)), ("UpperArm_" + s, "Shoulder_" + s, (0, 15 * sy, 0)),
                 ("LowerArm_" + s, "UpperArm_" + s, (0, 28 * sy, 0)), ("Hand_" + s, "LowerArm_" + s, (0, 25 * sy, 0)),
                 ("UpperLeg_" + s, "Hips", (-5, 9 * sy, 0)), ("LowerLeg_" + s, "UpperLeg_" + s, (-40, 0, 0)),
                 ("Foot_" + s, "LowerLeg_" + s, (-40, 0, 0)), ("Toes_" + s, "Foot_" + s, (-5, 0, 12))]
    return spec


def threedsmax():
    spec = [("Hips", None, (0, 17, 0)), ("Chest", "Hips", (0, 3, 0)), ("Chest2", "Chest", (0, 2, 0)),
            ("Neck", "Chest2", (0, 1, 0)), ("Head", "Neck", (0, 1.5, 0))]
    for word in ("Left", "Right"):
        sx = 1 if word == "Left" else -1
        spec += [(word + "Collar", "Chest2", (1 * sx, 0.5, 0)),
                 (word + "Shoulder", word + "Collar", (2.5 * sx, 0.4, 0)),
                 (word + "Elbow", word + "Shoulder", (4.8 * sx, 0, 0)),
                 (word + "Wrist", word + "Elbow", (3.3 * sx, 0, 0)),
                 (word + "Hip", "Hips", (1.6 * sx, -1.8, 0)), (word + "Knee", word + "Hip", (0, -7, 0)),
                 (word + "Ankle", word + "Knee", (0, -7, 0)), (word + "Toe", word + "Ankle", (0, -0.5, 2))]
    return spec


def as_dict(mapping):
    return dict(zip(CANONICAL_JOINTS, mapping.bones))


def test_table_matches_shared_convention():
    assert len(CANONICAL_JOINTS) == 18 and len(CANONICAL_PARENTS) == 18
    assert CANONICAL_JOINTS[4] == "l_shoulder" and CANONICAL_PARENTS[4] == 2
    for j, p in enumerate(CANONICAL_PARENTS):
        assert p < j  # parents come first: forward kinematics in one pass


def test_every_preset_has_both_sides():
    for table in PRESETS.values():
        assert set(table) == set(CANONICAL_JOINTS)


def test_cmu_cgspeed_clavicle_is_not_the_shoulder():
    m = as_dict(map_rig(*build(cgspeed())))
    assert m["l_shoulder"] == "LeftArm" and m["r_shoulder"] == "RightArm"
    assert (m["l_elbow"], m["l_wrist"]) == ("LeftForeArm", "LeftHand")
    assert (m["l_hip"], m["l_knee"], m["l_ankle"], m["l_toe"]) == ("LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase")
    # neck = the skull base (the head bone's head), head = its top; spine nearest pelvis-neck's middle
    assert (m["pelvis"], m["spine"], m["neck"], m["head"]) == ("Hips", "Spine1", "Head", "Head")


def test_3dsmax_style_left_shoulder_is_the_upper_arm():
    # Same bone name as cgspeed's clavicle, but here its child chain has two segments to the hand.
    mapping = map_rig(*build(cgspeed(clavicle=False, arm="LeftShoulder")))
    m = as_dict(mapping)
    assert (m["l_shoulder"], m["l_elbow"], m["l_wrist"]) == ("LeftShoulder", "LeftForeArm", "LeftHand")
    assert m["r_shoulder"] == "RightShoulder"
    m = as_dict(map_rig(*build(threedsmax())))
    assert (m["l_shoulder"], m["l_elbow"], m["l_wrist"]) == ("LeftShoulder", "LeftElbow", "LeftWrist")
    assert (m["r_hip"], m["r_knee"], m["r_ankle"], m["r_toe"]) == ("RightHip", "RightKnee", "RightAnkle", "RightToe")
    assert m["neck"] == "Head" and m["pelvis"] == "Hips"


def test_cmu_asf_names():
    mapping = map_rig(*build(asf()))
    m = as_dict(mapping)
    assert mapping.preset == "cmu_asf"
    assert (m["l_shoulder"], m["l_elbow"], m["l_wrist"]) == ("lhumerus", "lradius", "lwrist")
    assert (m["r_hip"], m["r_knee"], m["r_ankle"], m["r_toe"]) == ("rfemur", "rtibia", "rfoot", "rtoes")
    assert (m["pelvis"], m["neck"], m["head"]) == ("root", "head", "head")
    assert m["spine"] in ("upperback", "thorax")


def test_bandai_static_root_and_sideways_rest():
    mapping = map_rig(*build(bandai()))
    m = as_dict(mapping)
    assert mapping.preset == "bandai"
    assert m["pelvis"] == "Hips"  # the moving joint, not the static joint_Root above it
    assert (m["l_shoulder"], m["l_elbow"], m["l_wrist"]) == ("UpperArm_L", "LowerArm_L", "Hand_L")
    assert (m["r_hip"], m["r_ankle"], m["r_toe"]) == ("UpperLeg_R", "Foot_R", "Toes_R")
    assert m["neck"] == "Head" and m["spine"] in ("Spine", "Chest")


def test_mixamo_prefix():
    mapping = map_rig(*build(cgspeed(prefix="mixamorig:")))
    assert mapping.preset == "mixamo"
    m = as_dict(mapping)
    assert m["l_shoulder"] == "mixamorig:LeftArm" and m["r_toe"] == "mixamorig:RightToeBase"
    # Any namespace prefix works, by the bone names without it.
    m = as_dict(map_rig(*build(cgspeed(prefix="Character1:"))))
    assert m["l_wrist"] == "Character1:LeftHand"


def test_parents_as_indices_and_case_insensitive():
    names, parents, heads = build(cgspeed())
    idx = [-1 if p is None else names.index(p) for p in parents]
    upper = [n.upper() for n in names]
    assert as_dict(map_rig(upper, idx, heads))["l_shoulder"] == "LEFTARM"


def test_toe_from_foot_tail_without_toe_bone():
    spec = [s for s in cgspeed() if "ToeBase" not in s[0]]
    names, parents, heads = build(spec)
    tails = heads + np.array([0, 0, 1.0])
    mapping = map_rig(names, parents, heads, tails)
    j = CANONICAL_JOINTS.index("l_toe")
    assert mapping.bones[j] == "LeftFoot" and mapping.use_tail[j]
    pos = mapping.joint_positions(names, heads, tails)
    np.testing.assert_allclose(pos[j], tails[names.index("LeftFoot")])
    with pytest.raises(RigMappingError, match="l_toe, .*r_toe"):
        map_rig(names, parents, heads)  # no tails and no toe bone


def test_joint_positions_are_bone_heads():
    names, parents, heads = build(cgspeed())
    mapping = map_rig(names, parents, heads)
    frames = np.stack([heads, heads + 1.0])
    pos = mapping.joint_positions(names, frames)
    assert pos.shape == (2, len(CANONICAL_JOINTS), 3)
    np.testing.assert_allclose(pos[1, CANONICAL_JOINTS.index("l_elbow")], heads[names.index("LeftForeArm")] + 1)


def test_twist_bone_in_chain_is_skipped():
    spec = cgspeed()
    i = [n for n, _, _ in spec].index("LeftHand")
    spec[i] = ("LeftHand", "LeftForeArmTwist", (1.3, 0, 0))
    spec.insert(i, ("LeftForeArmTwist", "LeftForeArm", (2.0, 0, 0)))
    assert as_dict(map_rig(*build(spec)))["l_elbow"] == "LeftForeArm"


def test_missing_arms_named_in_error():
    spec = [s for s in cgspeed() if "Left" not in s[0] or "Leg" in s[0] or "Foot" in s[0] or "Toe" in s[0]]
    spec = [s for s in spec if s[0] not in ("LThumb",)]
    with pytest.raises(RigMappingError) as err:
        map_rig(*build(spec), rig_name="armless")
    msg = str(err.value)
    assert msg.startswith("armless: no bones found for canonical joints l_shoulder, l_elbow, l_wrist")
    assert "r_wrist" not in msg and "neck" not in msg


def test_unknown_names_list_everything():
    names = ["a", "b", "c"]
    with pytest.raises(RigMappingError, match="pelvis, spine, neck, head"):
        map_rig(names, [None, "a", "b"], np.eye(3))


def test_bad_structure():
    with pytest.raises(RigMappingError, match="cycle"):
        map_rig(["a", "b"], [1, 0], np.zeros((2, 3)))
    with pytest.raises(RigMappingError, match="unknown bone"):
        map_rig(["a"], ["zz"], np.zeros((1, 3)))
    with pytest.raises(RigMappingError, match="preset"):
        map_rig(*build(cgspeed()), preset="nope")
    # A hand hanging off the hips is not an arm.
    spec = [("Hips", None, (0, 1, 0))] + [s for s in cgspeed() if s[0] != "Hips"]
    spec = [(n, ("Hips" if n == "LeftShoulder" else p), o) for n, p, o in spec]
    with pytest.raises(RigMappingError, match="l_shoulder"):
        map_rig(*build(spec))


def test_reallusion_with_twist_bones_beside_the_chain():
    spec = [("CC_Base_BoneRoot", None, (0, 0, 0)), ("CC_Base_Hip", "CC_Base_BoneRoot", (0, 95, 0)),
            ("CC_Base_Waist", "CC_Base_Hip", (0, 8, 0)), ("CC_Base_Spine01", "CC_Base_Waist", (0, 12, 0)),
            ("CC_Base_Spine02", "CC_Base_Spine01", (0, 15, 0)),
            ("CC_Base_NeckTwist01", "CC_Base_Spine02", (0, 20, 0)),
            ("CC_Base_NeckTwist02", "CC_Base_NeckTwist01", (0, 4, 0)),
            ("CC_Base_Head", "CC_Base_NeckTwist02", (0, 4, 0))]
    for s in "LR":
        sx = 1 if s == "L" else -1
        b = "CC_Base_%s_" % s
        spec += [(b + "Clavicle", "CC_Base_Spine02", (2 * sx, 18, 0)),
                 (b + "Upperarm", b + "Clavicle", (15 * sx, 0, 0)),
                 (b + "UpperarmTwist01", b + "Upperarm", (5 * sx, 0, 0)),
                 (b + "Forearm", b + "Upperarm", (28 * sx, 0, 0)),
                 (b + "ForearmTwist01", b + "Forearm", (5 * sx, 0, 0)),
                 (b + "Hand", b + "Forearm", (25 * sx, 0, 0)),
                 (b + "Thigh", "CC_Base_Hip", (9 * sx, -5, 0)), (b + "Calf", b + "Thigh", (0, -42, 0)),
                 (b + "Foot", b + "Calf", (0, -42, 0)), (b + "ToeBase", b + "Foot", (0, -6, 12))]
    mapping = map_rig(*build(spec))
    m = as_dict(mapping)
    assert mapping.preset == "reallusion"
    arm = ("CC_Base_L_Upperarm", "CC_Base_L_Forearm", "CC_Base_L_Hand")
    assert (m["l_shoulder"], m["l_elbow"], m["l_wrist"]) == arm
    assert (m["pelvis"], m["neck"], m["head"]) == ("CC_Base_Hip", "CC_Base_Head", "CC_Base_Head")
    assert m["r_toe"] == "CC_Base_R_ToeBase"


def test_a_mixamo_rig_gives_the_cgspeed_rigs_joints(tmp_path):
    """The same walk written as a Mixamo rig (cm, Spine/Spine1/Spine2, HeadTop_End beside the eyes, toe
    ends, fingers, no hip-joint bones) and as a CMU cgspeed rig: the canonical joints are the same body
    points, the Mixamo ones 5.6 times larger (its centimetres). Oracle: the cgspeed rig's joints. The
    head top is HeadTop_End's head: the Head bone's tail, the mean of its three children, is not."""
    from toonsynth.bvh_fk import sample_bvh
    from testdata.bvh_writer import MIXAMO_CM, write_bvh
    sampled = {names: sample_bvh(write_bvh(str(tmp_path / (names + ".bvh")), "walk", frames=60, fps=30.0,
                                           names=names), None, 24.0)[:2] for names in ("mixamo", "cgspeed")}
    (mix, mix_map), (cg, cg_map) = sampled["mixamo"], sampled["cgspeed"]
    assert mix_map.preset == "mixamo" and cg_map.preset == "cmu_cgspeed"
    assert dict(zip(CANONICAL_JOINTS, mix_map.bones))["head"] == "mixamorig:HeadTop_End"
    same = [j for j, n in enumerate(CANONICAL_JOINTS) if n != "spine"]  # Mixamo's Spine1 is another bone
    np.testing.assert_allclose(mix[:, same] / MIXAMO_CM, cg[:, same], atol=1e-6 * np.abs(cg).max())
