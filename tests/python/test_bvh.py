"""Procedural BVH writer, BVH reader and numpy forward kinematics (the reference the add-on tests use)."""
import json
import os

import numpy as np
import pytest

from conftest import SHARED_DATA
from toonsynth.bvh_fk import BVHError, bvh_to_blender, forward_kinematics, fps_from_frame_time, read_bvh
from testdata.bvh_writer import bvh_text, make_motion, matrix_to_euler, rot, write_bvh
from toonsynth.canonical import CANONICAL_JOINTS, map_rig

BVH_DIR = os.path.join(SHARED_DATA, "bvh")
REFERENCE = os.path.join(BVH_DIR, "blender_reference.json")


@pytest.mark.parametrize("order", ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"])
def test_euler_round_trip(order):
    rng = np.random.default_rng(3)
    angles = rng.uniform(-80, 80, size=(50, 3))
    m = rot(order[0].lower(), angles[:, 0]) @ rot(order[1].lower(), angles[:, 1]) @ rot(order[2].lower(), angles[:, 2])
    np.testing.assert_allclose(matrix_to_euler(m, order), angles, atol=1e-9)


def test_channel_orders_give_the_same_motion(tmp_path):
    a = read_bvh(write_bvh(str(tmp_path / "a.bvh"), "run", frames=60, channel_order="ZXY"))
    b = read_bvh(write_bvh(str(tmp_path / "b.bvh"), "run", frames=60, channel_order="ZYX"))
    assert a.channels[0][3:] == ["Zrotation", "Xrotation", "Yrotation"]
    assert b.channels[0][3:] == ["Zrotation", "Yrotation", "Xrotation"]
    np.testing.assert_allclose(forward_kinematics(a), forward_kinematics(b), atol=1e-4)
    assert not np.allclose(a.motion, b.motion)  # same poses, different numbers in the file


def test_tpose_frame_is_the_rest_skeleton(tmp_path):
    b = read_bvh(write_bvh(str(tmp_path / "t.bvh"), "walk", frames=30, tpose_first=True))
    assert b.frame_count == 31
    rest = np.zeros((len(b.names), 3))
    for j, p in enumerate(b.parents):
        rest[j] = b.offsets[j] + (rest[p] if p >= 0 else 0)
    pos = forward_kinematics(b, [0])[0]
    np.testing.assert_allclose(pos - pos[0], rest - rest[0], atol=1e-9)


def test_walk_is_plausible_and_cyclic(tmp_path):
    b = read_bvh(write_bvh(str(tmp_path / "w.bvh"), "walk", frames=240, fps=120, speed=24.0))
    pos = forward_kinematics(b)
    assert b.fps == 120.0
    np.testing.assert_allclose(pos[-1, 0, 2] - pos[0, 0, 2], 24.0 * 239 / 120, rtol=1e-6)  # forward speed
    foot = pos[:, b.names.index("LeftFoot"), 1]
    assert 0.3 < foot.min() < 1.0 and foot.max() > 3.0  # the foot lifts and comes back down
    local = pos - pos[:, :1]
    step_wrap = np.abs(local[-1] - local[0]).max()
    step_next = np.abs(local[1] - local[0]).max()
    assert step_wrap < 2.0 * step_next  # last frame flows into the first


def test_asf_names_and_positions_everywhere(tmp_path):
    b = read_bvh(write_bvh(str(tmp_path / "asf.bvh"), "jump", frames=40, names="asf", positions_everywhere=True))
    assert b.names[0] == "root" and "lhumerus" in b.names and all(len(c) == 6 for c in b.channels)
    plain = read_bvh(write_bvh(str(tmp_path / "cg.bvh"), "jump", frames=40))
    np.testing.assert_allclose(forward_kinematics(b), forward_kinematics(plain), atol=1e-4)
    m = dict(zip(CANONICAL_JOINTS, map_rig(b.names, b.parents, forward_kinematics(b, [0])[0]).bones))
    assert (m["l_shoulder"], m["l_wrist"], m["r_toe"]) == ("lhumerus", "lwrist", "rtoes")


def test_jump_leaves_the_ground():
    root, _ = make_motion("jump", frames=120, jump_height=6.0)
    assert root[:, 1].max() == pytest.approx(17.0 + 6.0, abs=0.05)
    assert root[0, 1] == pytest.approx(17.0) and root[:, 1].min() < 15.0  # crouches before take-off


def test_writer_rejects_bad_parameters():
    with pytest.raises(ValueError, match="motion"):
        make_motion("dance")
    with pytest.raises(ValueError, match="channel_order"):
        bvh_text("walk", channel_order="ZZY")
    with pytest.raises(ValueError, match="names"):
        bvh_text("walk", names="bandai")


def test_fps_from_frame_time():
    assert fps_from_frame_time(0.0083333) == 120.0
    assert fps_from_frame_time(0.0333333) == 30.0
    assert fps_from_frame_time(1 / 29.97) == pytest.approx(29.97)


def _broken(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return str(p)


def test_reader_errors_name_the_file(tmp_path):
    good = bvh_text("walk", frames=10)
    cases = {
        "cut.bvh": (good[: int(len(good) * 0.8)], "truncated: 'Frames: 10' but"),
        "partial.bvh": (good[: len(good) - 200], "truncated: frame 9 has"),
        "short.bvh": ("\n".join(good.splitlines()[:-3]) + "\n", "truncated: 'Frames: 10' but 7"),
        "nomotion.bvh": (good.split("MOTION")[0], "no MOTION"),
        "empty.bvh": ("HIERARCHY\nMOTION\nFrames: 1\nFrame Time: 0.1\n0\n", "empty hierarchy"),
        "cyclic.bvh": (good.replace("JOINT LeftLeg", "JOINT LeftUpLeg", 1), "appears twice"),
        "braces.bvh": (good.replace("}", "", 1), "unbalanced braces"),
        "notbvh.bvh": ("hello", "not a BVH"),
        "zerotime.bvh": (good.replace("Frame Time: 0.0083333333", "Frame Time: 0"), "Frame Time"),
    }
    for name, (text, expect) in cases.items():
        with pytest.raises(BVHError, match=expect) as err:
            read_bvh(_broken(tmp_path, name, text))
        assert name in str(err.value) and "\n" not in str(err.value)
    with pytest.raises(BVHError, match="missing.bvh.*cannot be read"):
        read_bvh(str(tmp_path / "missing.bvh"))


def test_crlf_and_tabs(tmp_path):
    text = bvh_text("walk", frames=5).replace("Frames: ", "Frames:\t").replace("\n", "\r\n")
    b = read_bvh(_broken(tmp_path, "crlf.bvh", text))
    assert b.frame_count == 5 and b.fps == 120.0


@pytest.mark.skipif(not os.path.exists(REFERENCE), reason="../shared/data/bvh absent")
def test_real_files_match_blender_reference():
    """Our FK reproduces the world-space bone heads Blender 3.4.1's importer gave (action frame f = BVH frame f-1)."""
    for entry in json.load(open(REFERENCE)):
        b = read_bvh(os.path.join(BVH_DIR, entry["file"]))
        assert len(b.names) == entry["bone_count"], entry["file"]
        assert [1.0, float(b.frame_count)] == entry["action_frame_range"], entry["file"]
        for frame, heads in entry["world_heads"].items():
            pos = bvh_to_blender(forward_kinematics(b, [int(frame) - 1]))[0]
            for bone, head in heads.items():
                np.testing.assert_allclose(pos[b.names.index(bone)], head, atol=2e-3, err_msg=entry["file"])
        m = dict(zip(CANONICAL_JOINTS, map_rig(b.names, b.parents, forward_kinematics(b, [0])[0],
                                               rig_name=entry["file"]).bones))
        assert m["l_wrist"] in ("LeftHand", "lwrist", "Hand_L"), entry["file"]
        assert m["l_shoulder"] in ("LeftArm", "lhumerus", "UpperArm_L"), entry["file"]
        assert m["pelvis"] in ("Hips", "root"), entry["file"]
