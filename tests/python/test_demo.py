"""The built-in demo data: determinism, layer sanity, the two exemplar forms agreeing, the intended
motion exaggeration, boiling with a stable palette, and the posing helper."""
import json
import os

import cv2
import numpy as np
import pytest

from toonsynth import bvh_fk, canonical
from toonsynth.canonical import CANONICAL_JOINTS, CANONICAL_PARENTS
from toonsynth.demo import build_puppet, render_skeleton_only, write_demo
from toonsynth.demo import generate, rig
from toonsynth.demo.__main__ import main as demo_main
from toonsynth.demo.posing import BoneWarp, composite
from toonsynth.skeleton_file import load_skeleton

SIZE = 256
FRAMES = 12
PALETTE_TOLERANCE = 0.08  # max per-channel change of a layer's mean colour between paintings


def _read(path):
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert img is not None, path
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGBA if img.shape[2] == 4 else cv2.COLOR_BGR2RGB)
    return img


def _files(root):
    return sorted(os.path.relpath(os.path.join(d, f), root) for d, _, fs in os.walk(root) for f in fs)


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    manifest = write_demo(str(out), SIZE, seed=3, frames=FRAMES)
    return out, manifest


def test_same_seed_gives_byte_identical_files(demo, tmp_path):
    out, _ = demo
    write_demo(str(tmp_path), SIZE, seed=3, frames=FRAMES)
    files = _files(out)
    assert files == _files(tmp_path)
    assert len(files) > 13 * FRAMES
    for rel in files:
        assert (out / rel).read_bytes() == (tmp_path / rel).read_bytes(), rel


def test_other_seed_paints_other_textures_in_the_same_colours(demo):
    a, _ = build_puppet(SIZE, 3)
    b, _ = build_puppet(SIZE, 4)
    for la, lb in zip(a.layers, b.layers):
        assert np.array_equal(la.coverage, lb.coverage)  # same character
        inside = la.coverage > 0.99
        diff = np.abs(la.rgba[..., :3] - lb.rgba[..., :3])[inside].mean()
        assert diff > 0.02, la.spec.name
        mean_a, mean_b = la.rgba[..., :3][inside].mean(0), lb.rgba[..., :3][inside].mean(0)
        assert np.abs(mean_a - mean_b).max() < PALETTE_TOLERANCE, la.spec.name


def test_manifest_lists_existing_files_and_template_rig(demo):
    out, manifest = demo
    assert json.loads((out / "manifest.json").read_text()) == manifest
    assert manifest["resolution"] == [SIZE, SIZE] and manifest["joints"] == rig.JOINTS
    layers = manifest["template"]["layers"]
    assert [l["depth"] for l in layers] == list(range(len(layers)))
    names = [l["name"] for l in layers]
    # facing +x the right side is near: far (left) limbs behind the torso, near (right) ones in front
    assert names.index("l_upper_arm") < names.index("torso") < names.index("r_upper_arm")
    assert names.index("l_thigh") < names.index("torso") < names.index("r_thigh")
    pose = np.array(manifest["template"]["pose"])
    for layer in layers:
        assert (out / layer["image"]).is_file()
        for joint, xy in layer["attachments"].items():
            assert np.allclose(xy, pose[rig.J[joint]])
    assert {"layers": ["l_upper_arm", "l_forearm"], "joint": "l_elbow",
            "points": [pose[rig.J["l_elbow"]].tolist()] * 2} in manifest["template"]["junctions"]
    for f in manifest["exemplar"]["frames"]:
        assert (out / manifest["exemplar"]["color"].format(frame=f)).is_file()
    for entry in [manifest["source"]] + manifest["targets"]:
        motion = load_skeleton(out / entry["path"])
        assert motion.joints.shape == (entry["frames"], 18, 2)
        assert motion.names == CANONICAL_JOINTS and motion.parents == CANONICAL_PARENTS
        assert (motion.fps, motion.width, motion.height, motion.in_place) == (24.0, SIZE, SIZE, True)


def test_layers_are_painted_and_inside_the_frame(demo):
    out, manifest = demo
    images = [out / l["image"] for l in manifest["template"]["layers"]]
    images += [out / manifest["exemplar"]["layers"].format(frame=f, layer=l["name"])
               for f in (0, FRAMES // 2) for l in manifest["template"]["layers"]]
    for path in images:
        alpha = _read(path)[..., 3]
        assert alpha.shape == (SIZE, SIZE)
        assert (alpha > 200).sum() > 60, path
        border = np.concatenate([alpha[0], alpha[-1], alpha[:, 0], alpha[:, -1]])
        assert border.max() == 0, path  # nothing cut off at the frame edge


def test_exemplar_layers_agree_with_composite_and_label_map(demo):
    out, manifest = demo
    ex = manifest["exemplar"]
    table = {t["id"]: t for t in ex["label_table"]}
    names = [l["name"] for l in manifest["template"]["layers"]]
    for f in (0, 5):
        layers = [_read(out / ex["layers"].format(frame=f, layer=n)).astype(np.float32) / 255 for n in names]
        color = _read(out / ex["color"].format(frame=f)).astype(np.float32) / 255
        labels = _read(out / ex["labels"].format(frame=f))
        again = composite([(l, 0, 0) for l in layers], SIZE)
        assert np.abs(again[..., 3] - color[..., 3]).max() <= 1 / 255 + 1e-6
        visible = color[..., 3] > 0.05
        assert np.abs(again[..., :3] - color[..., :3])[visible].max() <= 1.5 / 255
        top = np.zeros((SIZE, SIZE), np.int32)
        for i, l in enumerate(layers):
            top[l[..., 3] >= 0.5] = i + 1
        layer_of_label = np.array([0] + [names.index(table[i]["layer"]) + 1 for i in range(1, len(table) + 1)])
        assert np.array_equal(layer_of_label[labels], top)
        subs = {table[i]["sublabel"] for i in np.unique(labels) if i and table[i]["sublabel"]}
        assert {"eye", "mouth", "stripe"} <= subs


def test_stylized_walk_exaggerates_the_source_by_the_intended_amounts(demo):
    out, manifest = demo
    src = load_skeleton(out / manifest["source"]["path"]).joints / SIZE
    sty = load_skeleton(out / manifest["source"]["stylized_path"]).joints / SIZE
    style = manifest["source"]["style"]

    def arm_angle(m):
        d = m[:, rig.J["l_elbow"]] - m[:, rig.J["l_shoulder"]]
        return np.arctan2(d[:, 0], d[:, 1])
    ratio = np.ptp(arm_angle(sty)) / np.ptp(arm_angle(src))
    assert ratio == pytest.approx(style["arm_swing_gain"], rel=0.02)

    def knee_height(m):
        return np.max(rig.GROUND - m[:, rig.J["l_knee"], 1])
    assert knee_height(sty) > knee_height(src) + 0.02  # knee raise: 2 % of the frame or more

    def torso(m):
        return np.linalg.norm(m[:, rig.J["neck"]] - m[:, rig.J["spine"]], axis=1)
    contact, passing = 0, FRAMES // 4
    assert torso(sty)[contact] / torso(src)[contact] == pytest.approx(1 - style["squash"], abs=1e-9)
    assert torso(sty)[passing] / torso(src)[passing] == pytest.approx(1 + style["stretch"], abs=1e-9)
    # planted feet stay where the source plants them (the exaggeration lives in the swing)
    stance = np.arange(FRAMES) / FRAMES < rig.SOURCE_WALK.duty
    assert np.abs(sty[stance, rig.J["l_toe"]] - src[stance, rig.J["l_toe"]]).max() < 1e-9


def test_targets_are_a_slow_crouched_sneak_and_a_run_with_flight(demo):
    out, manifest = demo
    src = load_skeleton(out / manifest["source"]["path"]).joints / SIZE
    t = {e["name"]: load_skeleton(out / e["path"]).joints / SIZE for e in manifest["targets"]}
    assert rig.SNEAK.cycle_frames > 1.5 * rig.SOURCE_WALK.cycle_frames
    assert t["sneak"][:, 0, 1].mean() > src[:, 0, 1].mean() + 0.04  # pelvis lower (y down)
    ground = rig.GROUND - rig.ANKLE_HEIGHT
    airborne = np.all(t["run"][:, [rig.J["l_toe"], rig.J["r_toe"]], 1] < ground - 0.005, axis=1)
    assert airborne.any() and not np.all(src[:, [rig.J["l_ankle"], rig.J["r_ankle"]], 1] < ground - 0.005, axis=1).any()
    for m in (src, t["sneak"], t["run"]):  # same character, same camera: bone lengths agree
        for a, b, length in (("l_hip", "l_knee", rig.THIGH), ("r_knee", "r_ankle", rig.SHIN),
                             ("l_elbow", "l_wrist", rig.FOREARM), ("spine", "neck", rig.SPINE_NECK)):
            assert np.allclose(np.linalg.norm(m[:, rig.J[b]] - m[:, rig.J[a]], axis=1), length)


def test_exemplar_frames_keep_each_layers_palette(demo):
    out, manifest = demo
    ex = manifest["exemplar"]
    for layer in manifest["template"]["layers"]:
        means = []
        for f in range(4):
            img = _read(out / ex["layers"].format(frame=f, layer=layer["name"])).astype(np.float32) / 255
            means.append(img[..., :3][img[..., 3] > 0.99].mean(0))
        assert np.ptp(np.array(means), axis=0).max() < PALETTE_TOLERANCE, layer["name"]


def test_boiling_changes_strokes_keeps_palette():
    puppet, _ = build_puppet(SIZE, 0)
    joints = rig.gait_frames(rig.SOURCE_WALK)[3] * SIZE
    _, a = generate.paint_frame(puppet, joints, 0, 3)
    _, b = generate.paint_frame(puppet, joints, 0, 4)
    for (ra, _, xa, ya, i), (rb, _, xb, yb, _) in zip(a, b):
        assert (xa, ya) == (xb, yb)
        inside = (ra[..., 3] > 0.99) & (rb[..., 3] > 0.99)
        assert np.abs(ra[..., :3] - rb[..., :3])[inside].mean() > 0.02, puppet.layers[i].spec.name
        shift = np.abs(ra[..., :3][inside].mean(0) - rb[..., :3][inside].mean(0)).max()
        assert shift < PALETTE_TOLERANCE, puppet.layers[i].spec.name


def test_bone_warp_inverse_undoes_forward_and_keeps_joints():
    tpl = rig.neutral_pose() * 512
    posed = rig.gait_frames(rig.stylized(rig.SOURCE_WALK))[5] * 512
    rng = np.random.default_rng(1)
    for follows in (("pelvis", "spine", "neck"), ("l_elbow", "l_wrist"), ("neck", "head")):
        w = BoneWarp(follows, tpl, posed, volume=True, bend=0.1, bulge=0.1)
        x, y = rng.uniform(0, 512, 200), rng.uniform(0, 512, 200)
        bx, by = w.inverse(*w.forward(x, y))
        assert np.allclose(bx, x, atol=1e-9) and np.allclose(by, y, atol=1e-9)
        for j in (follows[0], follows[-1]):
            assert np.allclose(w.forward(*tpl[rig.J[j]]), posed[rig.J[j]], atol=1e-9)


def test_skeleton_only_render_of_the_template_pose_is_the_template():
    puppet, _ = build_puppet(SIZE, 0)
    render = render_skeleton_only(puppet, puppet.joints, SIZE)
    template = composite([(l.rgba, l.x0, l.y0) for l in puppet.layers], SIZE)
    assert np.abs(render - template).max() < 1e-4
    walking = render_skeleton_only(puppet, rig.gait_frames(rig.SOURCE_WALK)[6] * SIZE, SIZE)
    assert walking[..., 3].sum() == pytest.approx(template[..., 3].sum(), rel=0.1)
    assert np.abs(walking[..., 3] - template[..., 3]).mean() > 0.005


def test_on_twos_and_bad_arguments(tmp_path, capsys):
    assert demo_main([str(tmp_path / "twos"), "--size", "128", "--frames", "8", "--on-twos"]) == 0
    manifest = json.loads((tmp_path / "twos" / "manifest.json").read_text())
    assert manifest["exemplar"]["frames"] == [0, 2, 4, 6]
    assert not (tmp_path / "twos" / "exemplar" / "color" / "0001.png").exists()
    assert demo_main([str(tmp_path / "bad"), "--size", "16"]) == 2
    assert "size" in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()
    (tmp_path / "file").write_text("")
    assert demo_main([str(tmp_path / "file" / "out"), "--size", "64"]) == 2
    assert "out_dir" in capsys.readouterr().err


def test_png_writer_round_trips_crops_on_a_canvas(tmp_path):
    rng = np.random.default_rng(0)
    for shape, canvas, x0, y0 in [((5, 7), None, 0, 0), ((5, 7, 3), (9, 12), 2, 3), ((3, 4, 4), (10, 10), 6, 7)]:
        img = rng.integers(0, 256, shape).astype(np.uint8)
        path = tmp_path / "x.png"
        generate._write_png(str(path), img, canvas, x0, y0)
        full = img if canvas is None else np.zeros(canvas + shape[2:], np.uint8)
        full[y0:y0 + shape[0], x0:x0 + shape[1]] = img
        assert np.array_equal(_read(path), full)
    assert [p.name for p in tmp_path.iterdir()] == ["x.png"]  # no temporary left behind


def test_painted_crops_hold_the_whole_layer():
    puppet, _ = build_puppet(SIZE, 0)
    styled = rig.gait_frames(rig.stylized(rig.SOURCE_WALK)) * SIZE
    bends = generate.bone_bends(styled, [l.spec.follows for l in puppet.layers])
    crops = [l.rgba for l in puppet.layers]
    for f in (0, 4):
        _, painted = generate.paint_frame(puppet, styled[f], 0, f, bends[f], bulge=0.12)
        crops += [rgba for rgba, *_ in painted]
    for rgba in crops:
        a = rgba[..., 3]
        assert max(a[0].max(), a[-1].max(), a[:, 0].max(), a[:, -1].max()) == 0.0


def test_bvh_files_project_back_onto_the_2d_motions(demo):
    out, manifest = demo
    proj = np.array(manifest["projection"])
    for entry in [manifest["source"]] + manifest["targets"]:
        b = bvh_fk.read_bvh(str(out / entry["bvh"]))
        rest, rest_tails = bvh_fk.rest_bones(b)
        mapping = canonical.map_rig(b.names, b.parents, rest, rest_tails)  # the head's top is the Head tail
        assert mapping.preset == "cmu_cgspeed" and mapping.use_tail[canonical.CANONICAL_JOINTS.index("head")]
        world = mapping.joint_positions(b.names, *bvh_fk.pose_bones(b))
        px = np.einsum("ij,fkj->fki", proj, np.concatenate([world, np.ones(world.shape[:-1] + (1,))], -1))
        skel = load_skeleton(out / entry["path"])
        assert np.abs(px[..., :2] / px[..., 2:] - skel.joints).max() < 1e-3
        assert b.fps == 24.0 and np.allclose(skel.projection, proj)
        # the near (right) side faces the camera: the character's left lies farther away, at +X
        assert rest[b.names.index("LeftUpLeg"), 0] > rest[b.names.index("RightUpLeg"), 0]


def test_exemplar_frames_are_posed_on_the_stylized_skeleton(demo):
    out, manifest = demo
    src = load_skeleton(out / manifest["source"]["path"]).joints
    sty = load_skeleton(out / manifest["source"]["stylized_path"]).joints
    for side in "lr":
        gain = []  # how much nearer the painted forearm lies to S_p's forearm than to S_o's, per frame
        for f in manifest["exemplar"]["frames"]:
            img = _read(out / manifest["exemplar"]["layers"].format(frame=f, layer=side + "_forearm"))
            ys, xs = np.nonzero(img[..., 3] > 128)
            centroid = np.array([xs.mean() + 0.5, ys.mean() + 0.5])
            elbow, wrist = rig.J[side + "_elbow"], rig.J[side + "_wrist"]
            d_sty = np.linalg.norm(centroid - (sty[f, elbow] + sty[f, wrist]) / 2)
            d_src = np.linalg.norm(centroid - (src[f, elbow] + src[f, wrist]) / 2)
            gain.append(d_src - d_sty)
        assert np.mean(gain) > 2.0, side  # pixels at 256 x 256
