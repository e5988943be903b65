"""Skeletal input inside Blender: BVH import, sampling, projection, export; checked against the
bpy-free BVH reader + numpy forward kinematics and against Blender's own world_to_camera_view."""
import json
import math
import os

import bpy
import numpy as np
import pytest
from bpy_extras.object_utils import world_to_camera_view

from conftest import SHARED_DATA

BVH_DIR = os.path.join(SHARED_DATA, "bvh")
REFERENCE = os.path.join(BVH_DIR, "blender_reference.json")
RES = 1024


@pytest.fixture
def ts(addon, clean_scene):
    """The add-on's modules (imported after enabling) and the bpy-free core."""
    from toonsynth.blender import bvh_import, export, projection, sampling, timer_steps
    from toonsynth import bvh_fk, canonical
    from testdata import bvh_writer
    return type("TS", (), dict(bvh_import=bvh_import, export=export, projection=projection, sampling=sampling,
                               timer_steps=timer_steps, bvh_fk=bvh_fk, bvh_writer=bvh_writer, canonical=canonical))


def reference_joints(ts, path, bvh_frames):
    """Independent reference: canonical joints in Blender world space from the file alone."""
    b = ts.bvh_fk.read_bvh(path)
    # numpy FK of the heads, tails turned with their joints (the head's top is the Head bone's tail)
    mapping = ts.canonical.map_rig(b.names, b.parents, *ts.bvh_fk.rest_bones(b))
    return mapping.joint_positions(b.names, *ts.bvh_fk.pose_bones(b, bvh_frames))


def add_camera(scene, ortho):
    data = bpy.data.cameras.new("cam")
    data.type = "ORTHO" if ortho else "PERSP"
    data.ortho_scale = 70.0
    data.lens = 35.0
    data.shift_x = 0.05  # lens shift and a non-square output exercise Blender's own sensor-fit rules
    cam = bpy.data.objects.new("cam", data)
    scene.collection.objects.link(cam)
    cam.location = (110.0, -18.0, 12.0)
    cam.rotation_euler = (math.radians(85), 0.0, math.radians(95))
    scene.camera = cam
    scene.render.resolution_x, scene.render.resolution_y = RES, RES
    scene.render.resolution_percentage = 100
    return cam


def blender_pixels(scene, cam, points):
    out = np.empty(points.shape[:-1] + (2,))
    for idx in np.ndindex(points.shape[:-1]):
        v = world_to_camera_view(scene, cam, __import__("mathutils").Vector(points[idx]))
        out[idx] = (v.x * RES, (1.0 - v.y) * RES)
    return out


@pytest.mark.parametrize("ortho", [False, True])
def test_generated_bvh_projects_like_numpy_fk(ts, tmp_path, ortho):
    path = ts.bvh_writer.write_bvh(str(tmp_path / "walk.bvh"), "walk", frames=240, fps=120, channel_order="ZYX",
                                   tpose_first=True, heading_deg=30.0)
    scene = bpy.context.scene
    arm = ts.bvh_import.import_bvh(path)
    assert arm["toonsynth_source_fps"] == 120.0 and scene.render.fps == 24  # the scene's fps is left alone
    joints, mapping, motion = ts.sampling.sample_joints(arm, fps=24.0)
    assert motion.skipped == 1  # the T-pose reference frame
    assert joints.shape == (48, 18, 3)  # 240 frames at 120 fps = 2 s = 48 frames at 24 fps
    # Action frame f holds BVH frame f - 1; output frame k is source frame 1 + 5k (after the T-pose).
    np.testing.assert_allclose(motion.source_frames, 2 + 5 * np.arange(48))
    ref = reference_joints(ts, path, 1 + 5 * np.arange(48))
    np.testing.assert_allclose(joints, ref, atol=1e-3)
    cam = add_camera(scene, ortho)
    proj = ts.projection.camera_projection(cam, RES, RES, scene)
    ours = proj.project(joints)
    theirs = blender_pixels(scene, cam, ref)
    assert np.abs(ours - theirs).max() < 0.5
    assert ((ours > 0) & (ours < RES)).all()  # the test camera really sees the walk
    skel = ts.export.skeleton_2d(arm, fps=24.0, resolution=(RES, RES), camera="scene")
    np.testing.assert_allclose(skel.joints, ours, atol=1e-9)


def test_non_square_output_matches_world_to_camera_view(ts):
    scene = bpy.context.scene
    cam = add_camera(scene, ortho=False)
    scene.render.resolution_x, scene.render.resolution_y = 960, 540
    pts = np.random.default_rng(1).uniform([-5, -30, 0], [25, 0, 25], size=(200, 3))
    ours = ts.projection.camera_projection(cam, 960, 540, scene).project(pts)
    for p, q in zip(pts, ours):
        v = world_to_camera_view(scene, cam, __import__("mathutils").Vector(p))
        assert abs(q[0] - v.x * 960) < 1e-3 and abs(q[1] - (1 - v.y) * 540) < 1e-3


def test_resampling_between_source_frames(ts, tmp_path):
    path = ts.bvh_writer.write_bvh(str(tmp_path / "run.bvh"), "run", frames=90, fps=30)
    arm = ts.bvh_import.import_bvh(path)
    joints, _, motion = ts.sampling.sample_joints(arm, fps=24.0, skip_tpose=False)
    assert motion.source_fps == 30.0 and len(motion.source_frames) == 72  # 89 source steps * 24/30 + 1
    ref = reference_joints(ts, path, np.arange(90))
    s = motion.source_frames - 1.0
    lo = np.floor(s).astype(int)
    w = (s - lo)[:, None, None]
    whole = w[:, 0, 0] < 1e-9  # every 4th output frame lands on a source frame: exactly the reference
    np.testing.assert_allclose(joints[whole], ref[lo[whole]], atol=1e-3)
    # In between, bones turn (resample.interpolate_bones): rigid limbs keep the reference's length, and
    # joints stay near the chord between the two source frames (not on it: that shortens limbs).
    parents = ts.canonical.CANONICAL_PARENTS
    names = ts.canonical.CANONICAL_JOINTS
    for j in [names.index(n) for n in ("l_elbow", "l_wrist", "r_elbow", "r_wrist", "l_knee", "l_ankle", "r_knee", "r_ankle")]:
        length = np.linalg.norm(joints[:, j] - joints[:, parents[j]], axis=-1)
        np.testing.assert_allclose(length, np.linalg.norm(ref[0, j] - ref[0, parents[j]]), rtol=1e-5)
    expect = (1 - w) * ref[lo] + w * ref[np.minimum(lo + 1, 89)]
    assert np.abs(joints - expect).max() < 0.2


def test_auto_side_camera_frames_source_and_target_together(ts, tmp_path):
    src = ts.bvh_import.import_bvh(ts.bvh_writer.write_bvh(str(tmp_path / "walk.bvh"), "walk", frames=120))
    tgt = ts.bvh_import.import_bvh(ts.bvh_writer.write_bvh(str(tmp_path / "jump.bvh"), "jump", frames=120))
    proj = ts.export.shared_auto_projection([(src, None, None), (tgt, None, None)], 24.0, (800, 600), margin=0.1)
    a = ts.export.skeleton_2d(src, fps=24.0, resolution=(800, 600), camera=proj)
    b = ts.export.skeleton_2d(tgt, fps=24.0, resolution=(800, 600), camera=proj)
    both = np.concatenate([a.joints.reshape(-1, 2), b.joints.reshape(-1, 2)])
    lo, hi = both.min(axis=0), both.max(axis=0)
    assert (lo >= [80 - 1e-6, 60 - 1e-6]).all() and (hi <= [720 + 1e-6, 540 + 1e-6]).all()
    assert np.isclose(lo[0], 80) or np.isclose(lo[1], 60)  # touches the margin on the tighter axis
    pelvis = a.joints[:, 0, 0]
    assert pelvis[-1] > pelvis[0] + 100  # side view: the walk moves to the right of the image
    head, pelvis_y = a.joints[:, 3, 1], a.joints[:, 0, 1]
    assert (head < pelvis_y).all()  # y down: the head is above the pelvis
    np.testing.assert_array_equal(a.projection, b.projection)
    # In place: the walk stays on the spot and fills more of the image.
    c = ts.export.skeleton_2d(src, fps=24.0, resolution=(800, 600), in_place=True)
    assert c.in_place and np.ptp(c.joints[:, 0, 0]) < 1e-6
    height = lambda s: np.ptp(s.joints[..., 1], axis=1).mean()
    assert height(c) > 1.2 * height(a)


def test_export_writes_npz_and_guides(ts, tmp_path):
    from toonsynth.skeleton_file import load_skeleton
    arm = ts.bvh_import.import_bvh(ts.bvh_writer.write_bvh(str(tmp_path / "w.bvh"), "walk", frames=60,
                                                           tpose_first=True))
    out = str(tmp_path / "out")
    path, guides, skel = ts.export.export_skeleton(arm, fps=12.0, resolution=(256, 192), out_dir=out)
    assert len(guides) == 6 and all(os.path.exists(g) for g in guides)
    back = load_skeleton(path)
    np.testing.assert_array_equal(back.joints, skel.joints)
    assert back.fps == 12.0 and back.source_fps == 120.0 and (back.width, back.height) == (256, 192)
    assert back.source_file.endswith("w.bvh") and back.frame_range == (2.0, 52.0)
    from toonsynth import _native
    img = _native.read_image(guides[0])
    assert img.shape == (192, 256, 3) and (img < 128).any()


def _snapshot():
    return {k: len(getattr(bpy.data, k)) for k in ("objects", "armatures", "actions")}


def test_bad_bvh_files_leave_nothing(ts, tmp_path):
    good = ts.bvh_writer.bvh_text("walk", frames=20)
    cases = {"truncated.bvh": (good[:-300], "truncated"),
             "cyclic.bvh": (good.replace("JOINT LeftLeg", "JOINT LeftUpLeg", 1), "cyclic"),
             "empty.bvh": ("HIERARCHY\nMOTION\nFrames: 1\nFrame Time: 0.1\n0\n", "empty hierarchy")}
    before = _snapshot()
    for name, (text, expect) in cases.items():
        p = tmp_path / name
        p.write_text(text)
        with pytest.raises(ts.bvh_import.BVHImportError, match=expect) as err:
            ts.bvh_import.import_bvh(str(p))
        assert name in str(err.value) and "\n" not in str(err.value)
    with pytest.raises(ts.bvh_import.BVHImportError, match="no such file"):
        ts.bvh_import.import_bvh(str(tmp_path / "missing.bvh"))
    assert _snapshot() == before


def test_importer_failure_is_cleaned_up(ts, tmp_path, monkeypatch):
    """An exception inside Blender's importer (after it created data) leaves nothing behind."""
    module = ts.bvh_import._stock_importer()
    real = module.bvh_node_dict2armature

    def broken(*args, **kwargs):
        real(*args, **kwargs)
        raise RuntimeError("simulated failure")

    monkeypatch.setattr(module, "bvh_node_dict2armature", broken)
    path = ts.bvh_writer.write_bvh(str(tmp_path / "w.bvh"), "walk", frames=10)
    before = _snapshot()
    with pytest.raises(ts.bvh_import.BVHImportError, match="w.bvh.*simulated failure"):
        ts.bvh_import.import_bvh(path)
    assert _snapshot() == before


def test_open_mode_fix_only_where_needed(ts, tmp_path):
    import sys
    import types
    fixed, old = types.ModuleType("fixed"), types.ModuleType("old")
    exec("def read_bvh(p):\n    return open(p, 'r').read()", vars(fixed))
    exec("def read_bvh(p):\n    return open(p, 'rU').read()", vars(old))
    (tmp_path / "f.txt").write_text("ok")
    assert not ts.bvh_import.needs_open_mode_fix(fixed)
    assert ts.bvh_import.needs_open_mode_fix(old) == (sys.version_info >= (3, 11))
    with ts.bvh_import._open_mode_fix(fixed):
        assert "open" not in vars(fixed)  # an importer that works is left untouched
    with ts.bvh_import._open_mode_fix(old):
        assert old.read_bvh(str(tmp_path / "f.txt")) == "ok"
    assert "open" not in vars(old)  # the shadowing ends with the call
    stock = ts.bvh_import._stock_importer()
    assert "open" not in vars(stock)


def test_bad_sampling_input_writes_nothing(ts, tmp_path):
    arm = ts.bvh_import.import_bvh(ts.bvh_writer.write_bvh(str(tmp_path / "w.bvh"), "walk", frames=30))
    out = tmp_path / "out"
    outside = r"frame range \(5, 99\) is outside action 'w' \(frames 1 to 30\)"
    with pytest.raises(ts.sampling.SamplingError, match=outside):
        ts.export.export_skeleton(arm, frame_range=(5, 99), out_dir=str(out))
    bare = bpy.data.objects.new("bare", bpy.data.armatures.new("bare"))
    bpy.context.scene.collection.objects.link(bare)
    with pytest.raises(ts.sampling.SamplingError, match="armature 'bare' has no action"):
        ts.export.export_skeleton(bare, out_dir=str(out))
    # A rig without hands: the error names the joints it could not find.
    mitts = ts.bvh_writer.bvh_text("walk", frames=30).replace("LeftHand", "LeftMitt").replace("RightHand", "RightMitt")
    (tmp_path / "mitts.bvh").write_text(mitts)
    arm2 = ts.bvh_import.import_bvh(str(tmp_path / "mitts.bvh"))
    missing = "armature 'mitts': no bones found for canonical joints l_shoulder, l_elbow, l_wrist, r_shoulder, r_elbow"
    with pytest.raises(ts.canonical.RigMappingError, match=missing):
        ts.export.export_skeleton(arm2, out_dir=str(out))
    assert not out.exists()


@pytest.mark.skipif(not os.path.isdir(BVH_DIR), reason="../shared/data/bvh absent")
def test_every_shared_bvh_imports_maps_and_projects(ts):
    reference = {e["file"]: e for e in json.load(open(REFERENCE))} if os.path.exists(REFERENCE) else {}
    files = sorted(f for f in os.listdir(BVH_DIR) if f.endswith(".bvh"))
    assert files
    for name in files:
        arm = ts.bvh_import.import_bvh(os.path.join(BVH_DIR, name))
        skel = ts.export.skeleton_2d(arm, fps=12.0, resolution=(512, 512))
        assert skel.joints.shape[1] == 18 and np.isfinite(skel.joints).all(), name
        assert (skel.joints >= 51.2 - 1e-6).all() and (skel.joints <= 460.8 + 1e-6).all(), name
        expect_skip = 2 if "07_12" in name else 1 if name.startswith("cmu_0") else 0
        assert skel.frame_range[0] == 1 + expect_skip, name
        assert arm["toonsynth_source_fps"] == (30.0 if name.startswith("bandai") else 120.0), name
        entry = reference.get(name)
        if entry is None:
            bpy.data.objects.remove(arm)
            continue
        assert len(arm.data.bones) == entry["bone_count"], name
        assert list(arm.animation_data.action.frame_range) == entry["action_frame_range"], name
        frames = sorted(int(f) for f in entry["world_heads"])
        for f in frames:  # sample single frames at the source rate: exact action frames
            motion = ts.sampling.sample_bones(arm, frame_range=(f, f), skip_tpose=False)
            for bone, head in entry["world_heads"][str(f)].items():
                got = motion.heads[0, motion.bone_names.index(bone)]
                np.testing.assert_allclose(got, head, atol=2e-3, err_msg="%s %s frame %d" % (name, bone, f))
        bpy.data.objects.remove(arm)


def test_import_operator(ts, tmp_path):
    path = ts.bvh_writer.write_bvh(str(tmp_path / "op.bvh"), "jump", frames=30, fps=60)
    assert bpy.ops.toonsynth.import_bvh(filepath=path) == {"FINISHED"}
    arm = bpy.data.objects["op"]
    assert arm["toonsynth_source_fps"] == 60.0 and arm.animation_data.action["toonsynth_source_fps"] == 60.0
    bad = tmp_path / "bad.bvh"
    bad.write_text(ts.bvh_writer.bvh_text("walk", frames=10)[:-100])
    with pytest.raises(RuntimeError, match="bad.bvh': truncated"):  # an ERROR report raises under bpy.ops
        bpy.ops.toonsynth.import_bvh(filepath=str(bad))


def test_sampling_in_steps_gives_the_same_motion_and_restores_the_scene(ts, tmp_path):
    path = ts.bvh_writer.write_bvh(str(tmp_path / "walk.bvh"), "walk", frames=60, fps=30, tpose_first=True)
    arm = ts.bvh_import.import_bvh(path)
    scene = bpy.context.scene
    scene.frame_set(7)
    action = arm.animation_data.action
    direct = ts.sampling.sample_bones(arm, fps=24.0)
    request = (arm, None, None, 24.0, True)
    # Stopped half-way (Esc while sampling): the scene's frame and the action are as they were (read from
    # the action's curves, the frame does not even change meanwhile).
    steps = ts.sampling.presample([request])
    for _ in range(5):
        next(steps)
    assert scene.frame_current == 7
    steps.close()
    ts.sampling.clear_presampled()
    assert scene.frame_current == 7 and arm.animation_data.action == action
    # To the end, one frame per step: the next sample_bones call takes that result, equal to the direct one.
    steps = ts.sampling.presample([request])
    n = 0
    while not ts.timer_steps.step(steps, budget_s=0.0):
        n += 1
    assert n > len(direct.source_frames) // 2  # many steps, not one
    assert scene.frame_current == 7 and arm.animation_data.action == action
    stepped = ts.sampling.sample_bones(arm, fps=24.0)
    assert [stepped] == list(ts.sampling._PRESAMPLED.values())  # taken, not sampled again
    np.testing.assert_array_equal(stepped.heads, direct.heads)
    np.testing.assert_array_equal(stepped.tails, direct.tails)
    np.testing.assert_array_equal(stepped.source_frames, direct.source_frames)
    assert stepped.skipped == direct.skipped == 1
    ts.sampling.clear_presampled()
    assert ts.sampling.sample_bones(arm, fps=24.0) is not stepped


def test_a_step_as_long_as_a_redraw_runs_alone_in_its_timer_tick(ts, monkeypatch):
    """timer_steps.step_result runs steps while the next one, were it as long as the last, would end within
    the budget: short steps are batched, and a step after a long one waits for the next tick (so one tick
    never holds the interface for two long steps). A fake clock: each step advances it by its length."""
    import time as time_module
    clock = {"t": 0.0}
    monkeypatch.setattr(time_module, "monotonic", lambda: clock["t"])
    lengths = [0.020, 0.050, 0.005, 0.005, 0.005]
    ran = []

    def steps():
        for k, dt in enumerate(lengths):
            clock["t"] += dt
            ran.append(k)
            yield
        return "job"

    gen, per_tick = steps(), []
    while True:
        before = len(ran)
        result = ts.timer_steps.step_result(gen, budget_s=0.03)
        per_tick.append(ran[before:])
        if result is not None:
            break
    assert result == "job"
    assert per_tick == [[0], [1], [2, 3, 4]]


def _posed_rig(scene):
    """An armature whose action uses every rotation mode and the bone options Blender's posing honours
    (connected, no inherited rotation, no inherited scale, no local location), with unkeyed channels left
    at other values than the rest and a rotated, scaled, moved object."""
    import mathutils
    data = bpy.data.armatures.new("rig")
    arm = bpy.data.objects.new("rig", data)
    scene.collection.objects.link(arm)
    bpy.context.view_layer.objects.active = arm
    bpy.ops.object.mode_set(mode="EDIT")
    layout = [("root", None, (0, 0, 0), (0, 0, 1), {}),
              ("spine", "root", (0, 0, 1), (0, 0.2, 2), {"use_connect": True}),
              ("arm", "spine", (0.3, 0, 1.8), (1.2, 0.1, 1.7), {"use_inherit_rotation": False}),
              ("hand", "arm", (1.3, 0.1, 1.7), (1.8, 0, 1.6), {"inherit_scale": "NONE"}),
              ("leg", "root", (0.2, 0, 0), (0.3, 0.1, -1), {"use_local_location": False, "roll": 0.7})]
    for name, parent, head, tail, options in layout:
        eb = data.edit_bones.new(name)
        eb.head, eb.tail = head, tail
        if parent:
            eb.parent = data.edit_bones[parent]
        for k, v in options.items():
            setattr(eb, k, v)
    bpy.ops.object.mode_set(mode="OBJECT")
    arm.matrix_world = mathutils.Matrix.LocRotScale((1, -2, 0.5), mathutils.Euler((0.2, -0.4, 1.1)), (2, 2, 2))
    rng = np.random.default_rng(3)
    modes = {"root": "QUATERNION", "spine": "XYZ", "arm": "ZXY", "hand": "AXIS_ANGLE", "leg": "YXZ"}
    for pb in arm.pose.bones:
        pb.rotation_mode = modes[pb.name]
    arm.pose.bones["arm"].scale = (1.2, 0.8, 1.1)      # unkeyed: stays so on every frame
    arm.pose.bones["leg"].location = (0.1, 0.0, -0.2)  # unkeyed
    for frame in (1, 5, 9, 14):
        for pb in arm.pose.bones:
            if pb.name == "root":
                pb.rotation_quaternion = rng.normal(size=4)  # not normalised: Blender normalises it
                pb.location = rng.normal(scale=0.3, size=3)
                pb.keyframe_insert("rotation_quaternion", frame=frame)
                pb.keyframe_insert("location", frame=frame)
            elif pb.name == "hand":
                pb.rotation_axis_angle = [rng.normal()] + list(rng.normal(size=3))
                pb.scale = 1 + rng.uniform(-0.3, 0.3, size=3)
                pb.keyframe_insert("rotation_axis_angle", frame=frame)
                pb.keyframe_insert("scale", frame=frame)
            else:
                pb.rotation_euler = rng.normal(scale=0.6, size=3)
                pb.keyframe_insert("rotation_euler", frame=frame)
    arm.pose.bones["spine"].keyframe_insert("scale", index=2, frame=1)  # one channel of three keyed
    arm.pose.bones["spine"].scale[2] = 1.5
    arm.pose.bones["spine"].keyframe_insert("scale", index=2, frame=14)
    arm.pose.bones["arm"].scale = (1.2, 0.8, 1.1)
    arm.pose.bones["leg"].location = (0.1, 0.0, -0.2)
    return arm


def test_action_poses_read_from_the_curves_equal_blenders_evaluation(ts):
    """The panel reads an armature posed only by its action from the action's curves (no frame change, no
    scene update); Blender's own evaluation of each frame (frame_set) is the reference."""
    from toonsynth.blender import sampling, timer_steps
    scene = bpy.context.scene
    arm = _posed_rig(scene)
    action = arm.animation_data.action
    frames = np.arange(1, 15)
    channels = sampling._action_channels(arm, action)
    assert channels is not None and ("spine", "scale") in channels
    scene.frame_set(3)
    updates = []
    handler = lambda *_: updates.append(1)
    bpy.app.handlers.depsgraph_update_post.append(handler)
    try:
        heads, tails = timer_steps.drain(sampling._ActionPoseReader(arm, channels).read_steps(frames))
    finally:
        bpy.app.handlers.depsgraph_update_post.remove(handler)
    assert scene.frame_current == 3 and not updates  # the scene was not touched
    with sampling._PoseReader(arm, action, scene) as blender:
        ref_heads, ref_tails = timer_steps.drain(blender.read_steps(frames))
    assert np.ptp(ref_heads, axis=0).max() > 0.5  # the bones do move
    np.testing.assert_allclose(heads, ref_heads, atol=2e-5)
    np.testing.assert_allclose(tails, ref_tails, atol=2e-5)
    # Whatever the action alone does not decide is left to Blender: then the same sampling goes through
    # frame changes, and gives Blender's result again.
    arm.pose.bones["hand"].constraints.new("DAMPED_TRACK").target = arm
    assert sampling._action_channels(arm, action) is None
    motion = sampling.sample_bones(arm, frame_range=(1, 14), skip_tpose=False)
    unconstrained = [i for i, pb in enumerate(arm.pose.bones) if pb.name != "hand"]
    np.testing.assert_allclose(motion.heads[:, unconstrained], ref_heads[:, unconstrained], atol=2e-5)
    assert scene.frame_current == 3
