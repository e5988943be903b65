"""Retargeting onto the source, the shared camera, length-keeping resampling and BVH without Blender."""
import os
import re

import numpy as np
import pytest

from conftest import SHARED_DATA
from toonsynth import job_motions, pipeline
from toonsynth.bvh_fk import read_bvh, sample_bvh
from toonsynth.canonical import CANONICAL_JOINTS, CANONICAL_PARENTS
from toonsynth.job import parse_job
from toonsynth.resample import interpolate, interpolate_tree, needed_frames, source_positions
from toonsynth.retarget import bone_lengths, flat_world_joints, retarget_onto
from toonsynth.skeleton_file import load_skeleton, save_skeleton
from testdata.bvh_writer import write_bvh

BVH_DIR = os.path.join(SHARED_DATA, "bvh")
needs_data = pytest.mark.skipif(not os.path.isdir(BVH_DIR), reason="../shared/data/bvh not present")
J = {n: i for i, n in enumerate(CANONICAL_JOINTS)}
# Canonical bones that are one rigid bone in every rig: upper/lower arm and leg, foot.
RIGID = [J[n] for n in ("l_elbow", "l_wrist", "r_elbow", "r_wrist", "l_knee", "l_ankle", "l_toe",
                        "r_knee", "r_ankle", "r_toe")]
FEET = [J[n] for n in ("l_ankle", "l_toe", "r_ankle", "r_toe")]


def _bvh(name):
    return os.path.join(BVH_DIR, name)


def _lengths(joints, bones=RIGID):
    """(F, len(bones)) lengths of the bones ending at `bones`."""
    return np.stack([np.linalg.norm(joints[:, j] - joints[:, CANONICAL_PARENTS[j]], axis=-1) for j in bones], axis=1)


def _spread(lengths):
    return float(((lengths.max(axis=0) - lengths.min(axis=0)) / np.median(lengths, axis=0)).max())


def test_tree_interpolation_turns_a_bone_on_its_arc():
    # A unit bone turning 90 degrees between two frames: half way it points at 45 degrees, length 1
    # (linear interpolation of the points would give 0.707).
    pts = np.array([[[0, 0, 0], [1, 0, 0], [2, 0, 0]], [[0, 0, 0], [0, 1, 0], [0, 1, 1]]], float)
    out = interpolate_tree([3, 4], pts, [3.5], [-1, 0, 1])
    c = np.sqrt(0.5)
    np.testing.assert_allclose(out[0, 1], [c, c, 0], atol=1e-12)
    np.testing.assert_allclose(out[0, 2] - out[0, 1], [c, 0, c], atol=1e-12)  # (1,0,0) -> (0,0,1) half way
    np.testing.assert_allclose(interpolate_tree([3, 4], pts, [3.0, 4.0], [-1, 0, 1]), pts, atol=1e-12)
    # A moving root is interpolated linearly, a bone growing 1 -> 3 is 2 long half way.
    grow = np.array([[[0, 0, 0], [1, 0, 0]], [[2, 0, 0], [2, 3, 0]]], float)
    np.testing.assert_allclose(interpolate_tree([0, 1], grow, [0.5], [-1, 0])[0], [[1, 0, 0], [1 + 2 * c, 2 * c, 0]],
                               atol=1e-12)


@needs_data
@pytest.mark.parametrize("name,decimate", [("bandai1_walk_normal_001.bvh", 1), ("cmu_02_01_walk.bvh", 2),
                                           ("cmu_02_01_walk.bvh", 1), ("cmu_142_22_sneaky_walk_loop.bvh", 1)])
def test_resampled_limbs_keep_their_length(name, decimate):
    """30, 60 (the 120 fps file at every 2nd frame) and 120 fps sources at 24 fps: every rigid limb's
    length is the same on every output frame within 0.1 %."""
    b = read_bvh(_bvh(name))
    if decimate > 1:
        b.motion, b.frame_time = b.motion[::decimate], b.frame_time * decimate
    joints, mapping, positions, _ = sample_bvh(b, None, 24.0)
    assert b.fps in (30.0, 60.0, 120.0) and len(joints) > 20
    assert _spread(_lengths(joints)) < 1e-3
    if b.fps in (30.0, 60.0):
        # The oracle discriminates: interpolating positions makes the limbs pulse between source frames.
        from toonsynth.bvh_fk import pose_bones
        frames = needed_frames(positions)
        h, t = pose_bones(b, frames - 1)
        linear = mapping.joint_positions(b.names, interpolate(frames, h, positions), interpolate(frames, t, positions))
        assert _spread(_lengths(linear)) > 2e-3  # 0.27 % at 60 fps, 4.3 % at 30 fps


def _job(tmp_path, source, targets, in_place=True, size=512):
    data = {"source": source, "targets": targets, "exemplar": str(tmp_path / "ex"), "puppet": str(tmp_path / "pu"),
            "resolution": [size, size], "fps": 24, "in_place": in_place, "cache": str(tmp_path / "cache"),
            "output": {"pattern": str(tmp_path / "out" / "{target}" / "####.png")}}
    return parse_job(data, str(tmp_path / "job.json"))


def _mixamo_copy(path, out, scale, rename=None):
    """A CMU file turned into a Mixamo-style one: `mixamorig:` names (or `rename`: {old: new}), every
    length times `scale` (cm)."""
    b = read_bvh(path)
    text = open(path, encoding="utf-8").read()
    head, _, motion = text.partition("MOTION")
    rename = rename or {n: "mixamorig:" + n for n in b.names}
    head = re.sub(r"\b(ROOT|JOINT)(\s+)(\S+)", lambda m: m.group(1) + m.group(2) + rename.get(m.group(3), m.group(3)),
                  head)
    head = re.sub(r"OFFSET\s+(\S+)\s+(\S+)\s+(\S+)",
                  lambda m: "OFFSET %s" % " ".join("%.6f" % (scale * float(v)) for v in m.groups()), head)
    cols = np.concatenate([[c.lower().endswith("position") for c in ch] for ch in b.channels])
    m = b.motion.copy()
    m[:, cols] *= scale
    lines = ["Frames: %d" % len(m), "Frame Time: %.7f" % b.frame_time] + [" ".join("%.6f" % v for v in row) for row in m]
    with open(out, "w", encoding="utf-8") as f:
        f.write(head + "MOTION\n" + "\n".join(lines) + "\n")
    return str(out)


def _figure(skel):
    """Ground line (px row: the feet's low point) and figure height (median over frames of ground
    row - head row), computed from the projected joints alone."""
    px = skel.joints
    ground = float(np.percentile(px[:, FEET, 1].max(axis=1), 90))
    return ground, float(np.median(ground - px[:, J["head"], 1]))


@needs_data
def test_mixed_rigs_share_one_camera_scale_and_ground_line(tmp_path):
    """CMU source, Bandai (cm, rest along +X), Xia and a Mixamo-named file in other units as targets:
    after retargeting each figure is as tall as the source's, all stand on one ground line, inside the frame."""
    mixamo = _mixamo_copy(_bvh("cmu_07_04_slow_walk.bvh"), tmp_path / "mixamo_walk.bvh", 5.6)
    # No Mixamo file is in the data: besides the renamed copy, one written as Mixamo rigs are (cm, 30 fps,
    # Spine/Spine1/Spine2, HeadTop_End beside the eyes, toe ends, fingers; bvh_writer names="mixamo").
    mixamo_rig = write_bvh(str(tmp_path / "mixamo_rig_walk.bvh"), "walk", frames=120, fps=30.0, names="mixamo")
    targets = [{"bvh": _bvh("bandai1_walk_normal_001.bvh")}, {"bvh": _bvh("xia_neutral_01_000.bvh")},
               {"bvh": mixamo}, {"bvh": mixamo_rig}, {"bvh": _bvh("cmu_07_12_brisk_walk.bvh")}]
    for in_place in (True, False):
        job = _job(tmp_path / str(in_place), {"bvh": _bvh("cmu_02_01_walk.bvh")}, targets, in_place=in_place)
        job_motions.export_without_blender(job)
        skels = job_motions.load_motions(job)
        src_ground, src_height = _figure(skels["source"])
        assert src_height > 0.4 * 512 if in_place else src_height > 0.08 * 512
        for role, s in skels.items():
            np.testing.assert_allclose(s.projection, skels["source"].projection)
            ground, height = _figure(s)
            assert abs(ground - src_ground) <= 1.0, role
            # Measured: Bandai 0.981, Xia 1.016, Mixamo copy 1.005, Mixamo rig 1.006, CMU 0.997.
            assert abs(height / src_height - 1) <= 0.02, (role, height, src_height)
            assert s.joints.min() >= 0 and s.joints[..., 0].max() <= 512 and s.joints[..., 1].max() <= 512, role
            lengths = _lengths(s.world_joints, [j for j, p in enumerate(CANONICAL_PARENTS) if p >= 0])
            if role != "source":  # the source character's bone lengths, constant
                assert _spread(lengths) < 1e-9
                np.testing.assert_allclose(np.median(lengths, axis=0),
                                           bone_lengths(skels["source"].world_joints)[1:], rtol=1e-9)
        bandai = skels["target bandai1_walk_normal_001"]
        assert 0.17 < bandai.retarget_scale < 0.21  # CMU units per centimetre (leg ~ 17 vs ~ 90)
        plain = retarget_onto(skels["source"].world_joints, sample_bvh(_bvh("cmu_07_04_slow_walk.bvh"), None, 24)[0])[1]
        assert skels["target mixamo_walk"].retarget_scale == pytest.approx(plain.scale / 5.6, rel=1e-6)


@needs_data
def test_without_retargeting_the_figures_differ():
    """The figures the test above equalises really differ: raw Bandai vs CMU under one camera."""
    src = sample_bvh(_bvh("cmu_02_01_walk.bvh"), None, 24)[0]
    tgt = sample_bvh(_bvh("bandai1_walk_normal_001.bvh"), None, 24)[0]
    height = lambda j: np.median(j[:, J["head"], 2] - j[:, FEET, 2].min(axis=1))
    assert height(tgt) / height(src) > 4
    placed, info = retarget_onto(src, tgt)
    assert abs(height(placed) / height(src) - 1) < 0.03
    # Joint angles kept: every bone direction is the target's, turned by the heading.
    a = np.radians(info.heading)
    rot = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    for j, p in enumerate(CANONICAL_PARENTS):
        if p >= 0:
            d_t = (tgt[:, j] - tgt[:, p]) @ rot.T
            d_p = placed[:, j] - placed[:, p]
            np.testing.assert_allclose(d_p / np.linalg.norm(d_p, axis=-1, keepdims=True),
                                       d_t / np.linalg.norm(d_t, axis=-1, keepdims=True), atol=1e-9)
    # Root travel scaled by the leg-length ratio.
    np.testing.assert_allclose(np.linalg.norm(np.diff(placed[:, 0], axis=0), axis=-1),
                               info.scale * np.linalg.norm(np.diff(tgt[:, 0], axis=0), axis=-1), rtol=1e-9)


@needs_data
def test_skeleton_file_source_lends_its_camera_to_bvh_targets(tmp_path):
    """A painted source kept as a skeleton file (here one without world joints, as a painted file is)
    and a BVH target: the target is projected with the source's stored camera, on its ground line."""
    job = _job(tmp_path / "a", {"bvh": _bvh("cmu_02_01_walk.bvh")}, [{"bvh": _bvh("xia_neutral_01_000.bvh")}])
    job_motions.export_without_blender(job)
    exported = load_skeleton(job_motions.exported_path(job, "source"))
    exported_world = exported.world_joints.copy()
    painted = exported
    painted.world_joints = None  # what a painted source file has: 2D joints and its camera
    src_path = save_skeleton(str(tmp_path / "painted_source.npz"), painted)
    np.testing.assert_allclose(flat_world_joints(painted.joints, painted.projection) @ painted.projection[:, :3].T
                               + painted.projection[:, 3], np.concatenate(
                                   [painted.joints, np.ones(painted.joints.shape[:2] + (1,))], axis=2), atol=1e-9)
    # Measured height ratios: Xia 1.007, CMU 07_12 0.996, Bandai 1.013. Before, the drawing's hips (in
    # the view plane) gave the facing, turning every target a quarter turn (seen from the front), and
    # the hip bones took their drawn, foreshortened length (0.82 of the real one): Bandai 0.975.
    for name in ("xia_neutral_01_000", "cmu_07_12_brisk_walk", "bandai1_walk_normal_001"):
        job2 = _job(tmp_path / name, {"skeleton": src_path}, [{"bvh": _bvh(name + ".bvh")}])
        job_motions.export_without_blender(job2)
        skels = job_motions.load_motions(job2)
        tgt = skels["target " + name]
        np.testing.assert_array_equal(tgt.projection, painted.projection)
        (g0, h0), (g1, h1) = _figure(skels["source"]), _figure(tgt)
        assert abs(g1 - g0) <= 1.0 and abs(h1 / h0 - 1) <= 0.02, (name, g1 - g0, h1 / h0)
        assert tgt.joints.min() >= 0 and tgt.joints.max() <= 512, name
        # Oracle: the 3D walk the drawing was made from. The target faces as it would under it.
        under_3d = retarget_onto(exported_world, sample_bvh(_bvh(name + ".bvh"), None, 24)[0])[1]
        assert abs(tgt.retarget_heading - under_3d.heading) <= 1.0, (name, tgt.retarget_heading, under_3d.heading)


@needs_data
@pytest.mark.parametrize("side", ["right", "left"])
def test_a_drawn_source_faces_the_way_its_feet_point(side):
    """A drawing lifted onto its view plane has its hips in that plane: its facing (the lateral axis)
    is the camera's view direction, signed by where the drawn toes point. Oracle: the 3D walk's own
    lateral axis, seen from either side."""
    from toonsynth.projection import auto_side_projection, side_view_axis
    from toonsynth.retarget import drawn_facing
    world = sample_bvh(_bvh("cmu_02_01_walk.bvh"), None, 24)[0]
    cam = auto_side_projection([world], 512, 512, side=side)
    flat = flat_world_joints(cam.project(world), cam.matrix)
    truth = side_view_axis([world])
    assert np.degrees(np.arccos(np.clip(drawn_facing(flat, cam.matrix) @ truth, -1, 1))) < 1.0


@needs_data
def test_bvh_job_runs_without_blender(tmp_path, monkeypatch):
    """The command line's motion step reads BVH with numpy: Blender is never looked for or started."""
    def no_blender(*a, **k):
        raise AssertionError("Blender was started")
    monkeypatch.setattr(job_motions, "export_with_blender", no_blender)
    monkeypatch.setenv("PATH", str(tmp_path))  # no blender on the PATH either
    job = _job(tmp_path, {"bvh": _bvh("cmu_02_01_walk.bvh")}, [{"bvh": _bvh("bandai1_walk_normal_001.bvh")}])
    assert not job_motions.needs_blender(job)
    skels = pipeline._prepare_motions(job)
    assert set(skels) == {"source", "target bandai1_walk_normal_001"}
    assert skels["source"].fps == 24 and len(skels["target bandai1_walk_normal_001"].joints) == 156
    job["camera"] = "scene"
    assert job_motions.needs_blender(job)  # only the scene camera (or an armature) needs Blender


def _exported_pairs(tmp_path, targets):
    job = _job(tmp_path, {"bvh": _bvh("cmu_02_01_walk.bvh")}, [{"bvh": _bvh(t)} for t in targets])
    job_motions.export_without_blender(job)
    skels = job_motions.load_motions(job)
    return skels["source"].joints, [skels["target " + os.path.splitext(t)[0]].joints for t in targets]


PAIRS = ["cmu_09_01_run.bvh", "cmu_07_04_slow_walk.bvh", "cmu_07_12_brisk_walk.bvh", "bandai1_walk_normal_001.bvh",
         "xia_neutral_01_000.bvh", "cmu_142_22_sneaky_walk_loop.bvh", "cmu_02_03_run_jog.bvh"]


@needs_data
def test_end_windows_win_at_their_share(tmp_path):
    """Real pairs (retargeted, projected) onto CMU 02_01 (69 frames at 24 fps, share of end windows
    2N / F_S = 11.6 %):
    - over the pairs, the share of target frames matched to a source window cut short at the source's
      ends is that share within 5 points (measured 11.2 %; barring end windows gave 0 %, scoring them
      on their fewer terms 28-100 %);
    - per pair, with the source's frames shuffled (the same frames, no motion left to match at the
      ends), the rate over 50 shuffles is the share within 5 points for every pair (measured 9.2-13.3
      %). One real pair's rate is one draw of a spread that wide (its sd over shuffles is 13-17
      points: a match runs over consecutive frames), so per pair the real rates range 0-48 %: the
      crouched sneak (48 %) matches the walk's first steps, and with the source reversed in time it
      takes the ends at 12 %."""
    from toonsynth import motion_style
    n = motion_style.WINDOW_RADIUS
    source, targets = _exported_pairs(tmp_path, PAIRS)
    fs = len(source)
    share = 2 * n / fs

    def end_rate(src, target):
        best, _ = motion_style.search(src, target)
        return np.mean((best < n) | (best >= len(src) - n))

    rates = [end_rate(source, t) for t in targets]
    assert abs(np.mean(rates) - share) <= 0.05, (rates, share)
    rng = np.random.default_rng(0)
    shuffled = [np.mean([end_rate(source[rng.permutation(fs)], t) for _ in range(50)]) for t in targets]
    assert max(abs(r - share) for r in shuffled) <= 0.05, (shuffled, share)
    sneak = targets[PAIRS.index("cmu_142_22_sneaky_walk_loop.bvh")]
    assert end_rate(source[::-1].copy(), sneak) < share + 0.05 < end_rate(source, sneak)


@needs_data
def test_split_body_matches_the_upper_body_on_its_own(tmp_path):
    """split_body: the upper body's match is the search with only upper-body joints weighted, and it
    picks other source frames than the whole-body match on real pairs."""
    from toonsynth import motion_style
    source, targets = _exported_pairs(tmp_path, ["cmu_09_01_run.bvh", "bandai1_walk_normal_001.bvh"])
    stylized = source.copy()
    stylized[:, :, 1] -= 3.0  # any S_p; the matches do not depend on it
    changed = []
    for target in targets:
        whole = motion_style.transfer_style(source, stylized, target, foot_contacts=False)
        split = motion_style.transfer_style(source, stylized, target, foot_contacts=False, split_body=True)
        upper = np.zeros(len(CANONICAL_JOINTS))
        upper[motion_style.CANONICAL_UPPER_JOINTS] = 1.0
        lower = np.zeros(len(CANONICAL_JOINTS))
        lower[motion_style.CANONICAL_LOWER_JOINTS] = 1.0
        np.testing.assert_array_equal(split["best_source"], motion_style.search(source, target, joint_weights=upper)[0])
        np.testing.assert_array_equal(split["best_source_lower"], motion_style.search(source, target, joint_weights=lower)[0])
        np.testing.assert_array_equal(whole["best_source"], motion_style.search(source, target)[0])
        changed.append(np.mean(split["best_source"] != whole["best_source"]))
    assert min(changed) > 0.1, changed


def _stylized_legs(source):
    """A leg stylization of the source (S_p): legs swung 10 degrees further about the hips, the body bouncing."""
    from toonsynth import motion_style
    out = source.copy()
    f = np.arange(len(source))
    for leg, (hip, knee, ankle, toe) in enumerate(motion_style.CANONICAL_LEGS):
        a = np.radians(10) * np.sin(2 * np.pi * f / 32 + leg * np.pi)
        c, s = np.cos(a)[:, None], np.sin(a)[:, None]
        for j in (knee, ankle, toe):
            v = source[:, j] - source[:, hip]
            out[:, j] = source[:, hip] + np.concatenate([c * v[:, :1] - s * v[:, 1:], s * v[:, :1] + c * v[:, 1:]], 1)
    out[:, :, 1] -= 4 * np.sin(2 * np.pi * f / 16)[:, None]
    return out


@needs_data
@pytest.mark.parametrize("in_place", [False, True])
def test_planted_feet_stay_on_the_ground(tmp_path, in_place):
    """Real walks onto a stylized CMU walk, against the target's own feet and the unpinned stylized feet:
    - on every planted span the stylized ankle and toe move at most 1 px relative to the ground (in
      place: the ground moves with the removed travel, the foot with it);
    - for the 3 steps after lift-off and before touch-down, ankle and toe move no faster than the
      target's own (0.1 px/frame for rounding; measured <= 0.06). Easing the pins over 2 frames made them
      up to 5 (travelling) / 29 px/frame faster, a toe placed by its own displacement +1.9;
    - between two contacts no step is more than 15 % faster than the faster of the target's foot and
      the unpinned stylized foot (measured <= 11 %: the catch-up is spread in proportion to speed; the
      former smoothstep hand-over of the pins' gaps ran up to 17.5 px/frame, 60 %, faster)."""
    from toonsynth import motion_style
    names = ["cmu_07_04_slow_walk.bvh", "xia_neutral_01_000.bvh", "bandai1_walk_normal_001.bvh",
             "cmu_07_12_brisk_walk.bvh"]
    job = _job(tmp_path, {"bvh": _bvh("cmu_02_01_walk.bvh")}, [{"bvh": _bvh(n)} for n in names], in_place=in_place)
    job_motions.export_without_blender(job)
    skels = job_motions.load_motions(job)
    source = skels["source"].joints
    stylized_source = _stylized_legs(source)
    speed = lambda x, j: np.linalg.norm(np.diff(x[:, j], axis=0), axis=-1)  # speed[f - 1]: frame f - 1 -> f
    for name in names:
        target = skels["target " + os.path.splitext(name)[0]]
        travel = job_motions.ground_travel(target)
        assert (travel is not None) == in_place
        ground = np.zeros((len(target.joints), 1, 2)) if travel is None else travel[:, None, :]
        free = motion_style.transfer_style(source, stylized_source, target.joints, foot_contacts=False)["stylized"]
        planted, contacts = motion_style.plant_feet(target.joints, free, ground_travel=travel)
        assert len(contacts) >= 4, name  # both feet, twice or more
        on = motion_style.foot_drift(planted + ground, contacts)
        off = motion_style.foot_drift(free + ground, contacts)
        assert on.max() <= 1.0 and off.max() > 5.0, (name, on.max(), off.max())
        for leg in (0, 1):
            phases = sorted((first, last) for l, first, last in contacts if l == leg)
            for j in motion_style.CANONICAL_LEGS[leg][2:]:
                out, own, styled = (speed(x + ground, j) for x in (planted, target.joints, free))
                for first, last in phases:
                    steps = [f - 1 for f in list(range(last + 1, last + 4)) + list(range(first - 2, first + 1))
                             if 1 <= f < len(free)]
                    excess = (out - own)[steps]
                    assert excess.max() <= 0.1, (name, leg, first, last, j, excess.max())
                for (_, lift), (land, _) in zip(phases, phases[1:]):
                    swing = np.arange(lift, land)  # steps lift -> lift + 1, ..., land - 1 -> land
                    faster = out[swing] / np.maximum(np.maximum(own[swing], styled[swing]), 1e-9) - 1
                    assert faster.max() <= 0.15, (name, leg, lift, land, j, faster.max())
        if in_place:  # the ground moves under an in-place figure: screen-space pins would slide on it
            screen = motion_style.transfer_style(source, stylized_source, target.joints)["stylized"]
            assert motion_style.foot_drift(screen + ground, contacts).max() > 5.0, name


def _sided(table):
    return {**{k.replace("*", "Left"): v.replace("*", "L") for k, v in table.items()},
            **{k.replace("*", "Right"): v.replace("*", "R") for k, v in table.items()}}


# CMU cgspeed names -> 3ds Max style (LeftShoulder is the upper arm there) and Reallusion CC names.
MAX_NAMES = {k.replace("*", s): v.replace("*", s) for s in ("Left", "Right") for k, v in {
    "*Shoulder": "*Collar", "*Arm": "*Shoulder", "*ForeArm": "*Elbow", "*Hand": "*Wrist", "*UpLeg": "*Hip",
    "*Leg": "*Knee", "*Foot": "*Ankle", "*ToeBase": "*Toe", "Spine1": "Chest"}.items()}
CC_NAMES = dict(_sided({"*Shoulder": "CC_Base_*_Clavicle", "*Arm": "CC_Base_*_Upperarm", "*ForeArm": "CC_Base_*_Forearm",
                        "*Hand": "CC_Base_*_Hand", "*UpLeg": "CC_Base_*_Thigh", "*Leg": "CC_Base_*_Calf",
                        "*Foot": "CC_Base_*_Foot", "*ToeBase": "CC_Base_*_ToeBase"}),
                Hips="CC_Base_Hip", LowerBack="CC_Base_Waist", Spine="CC_Base_Spine01", Spine1="CC_Base_Spine02",
                Neck="CC_Base_NeckTwist01", Neck1="CC_Base_NeckTwist02", Head="CC_Base_Head")


@needs_data
def test_neck_and_head_mean_the_same_points_on_every_rig(tmp_path):
    """neck = skull base, head = top of the head, whatever the rig family calls its bones and whether its
    head bone has a length: the neck-head length and the head-top height above the ground (in leg
    lengths) agree within 10 % across CMU, Bandai, ASF-named, Xia, Mixamo, 3ds Max and CC rigs, and a rig
    laid out as Mixamo's (measured: head 0.112 leg lengths there as on CMU; 0.082 from the bone's tail)."""
    from toonsynth.retarget import ground_height, leg_length
    walk = _bvh("cmu_07_04_slow_walk.bvh")
    files = {"cmu": _bvh("cmu_02_01_walk.bvh"), "bandai": _bvh("bandai1_walk_normal_001.bvh"),
             "xia": _bvh("xia_neutral_01_000.bvh"), "asf": _bvh("cmu_142_22_sneaky_walk_loop.bvh"),
             "mixamo": _mixamo_copy(walk, tmp_path / "mixamo.bvh", 5.6),
             "3dsmax": _mixamo_copy(walk, tmp_path / "max.bvh", 1.0, MAX_NAMES),
             "cc": _mixamo_copy(walk, tmp_path / "cc.bvh", 2.54, CC_NAMES),
             # Mixamo's own layout: HeadTop_End beside the eyes under Head (the bone's tail, the mean of
             # its children, is 27 % short of the top there), cm, 30 fps.
             "mixamo_rig": write_bvh(str(tmp_path / "mixamo_rig.bvh"), "walk", frames=120, fps=30.0, names="mixamo")}
    presets, sizes, tops = {}, {}, {}
    for rig, path in files.items():
        joints, mapping, _, _ = sample_bvh(path, None, 24)
        presets[rig] = mapping.preset
        legs = leg_length(bone_lengths(joints))
        sizes[rig] = bone_lengths(joints)[J["head"]] / legs
        tops[rig] = np.median(joints[:, J["head"], 2] - ground_height(joints)) / legs
    assert presets == {"cmu": "cmu_cgspeed", "bandai": "bandai", "xia": "cmu_cgspeed", "asf": "cmu_asf",
                       "mixamo": "mixamo", "3dsmax": "cmu_3dsmax", "cc": "reallusion", "mixamo_rig": "mixamo"}
    for rig in files:
        assert abs(sizes[rig] / sizes["cmu"] - 1) <= 0.10, (rig, sizes)
        if rig != "asf":  # the ASF-named file is a crouched sneak: its head really is lower
            assert abs(tops[rig] / tops["cmu"] - 1) <= 0.10, (rig, tops)
