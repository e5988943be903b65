"""Template puppet, layered ARAP registration (P_d, S_p), puppet files: synthetic ground truth."""
import os

import numpy as np
import pytest

from conftest import SHARED_DATA
from toonsynth import _native
from toonsynth import puppet_create as pc
from toonsynth import puppet_file as pf
from testdata import synthetic_puppet as sp


def _puppet(size, seed=0):
    layers, joints = sp.make_synthetic_layers(size, seed)
    puppet = pc.create_puppet(list(layers.items()), joints, sp.layer_follows())
    return layers, joints, puppet


def _attachments(puppet):
    names = puppet["joint_names"]
    return {l["name"]: {names.index(j): p for j, p in l["attachments"].items()} for l in puppet["layers"]}


@pytest.fixture(scope="module")
def synthetic_1024():
    layers, joints, puppet = _puppet(1024)
    prepared = pc.prepared_puppet(puppet)
    frame = sp.deform_frame(layers, sp.synthetic_bones(joints), _attachments(puppet), seed=1)
    return layers, puppet, prepared, frame


def test_acceptance_synthetic_1024_pd_alone(synthetic_1024):
    """Known per-layer rigid motion (<= 30 deg, <= 10 % stretch) + 5 px elastic warp at 1024x1024.
    P_d alone; the residual P_r (elastic stage) comes on top. Figures: docs/puppet.md."""
    layers, puppet, prepared, frame = synthetic_1024
    names = prepared.layer_names
    start = sp.score_registration(prepared, layers, frame, prepared.initial_deformation(frame["source_joints"]))
    r = prepared.register_frame([frame["frame_layers"][n] for n in names], frame["source_joints"])
    score = sp.score_registration(prepared, layers, frame, r["deformed"])
    print("P_d alone: EPE %.3f px (start %.3f), IoU min %.4f, joints max %.3f px, %d iterations" % (
        score["epe"], start["epe"], min(score["iou"].values()), score["joint_error"].max(), r["iterations"]))
    assert start["epe"] > 4.0  # the skeleton start is far off; registration does the work
    assert score["epe"] <= 1.0
    assert min(score["iou"].values()) >= 0.97
    assert score["joint_error"].max() <= 2.0
    # S_p as register_frame reports it, against the true moved joints (NaN exactly where no layer follows).
    known = np.isfinite(frame["gt_joints"][:, 0])
    assert np.array_equal(np.isfinite(r["stylized_joints"][:, 0]), known)
    assert np.linalg.norm(r["stylized_joints"][known] - frame["gt_joints"][known], axis=1).max() <= 2.0


def test_create_puppet_defaults_and_junctions():
    layers, joints, puppet = _puppet(256)
    by_name = {l["name"]: l for l in puppet["layers"]}
    assert pc.default_follows("l_upper_arm") == ["l_shoulder", "l_elbow"]
    assert pc.default_follows("Right Forearm") == ["r_elbow", "r_wrist"]
    assert pc.default_follows("leg_bottom_L") == ["l_knee", "l_ankle"]
    assert pc.default_follows("head") == ["neck", "head"]
    assert pc.default_follows("boot") is None  # a side is needed
    assert np.allclose(by_name["l_forearm"]["attachments"]["l_wrist"], joints[pc.joint_index("l_wrist")])
    pairs = {tuple(j["layers"]) for j in puppet["junctions"]}
    assert pairs == {("torso", "head"), ("torso", "l_upper_arm"), ("torso", "r_upper_arm"), ("torso", "l_thigh"),
                     ("torso", "r_thigh"), ("l_upper_arm", "l_forearm"), ("r_upper_arm", "r_forearm"),
                     ("l_thigh", "l_shin"), ("r_thigh", "r_shin")}
    # Depth counts from the front: the last layer given is in front.
    assert by_name["r_shin"]["depth"] == 0 and by_name["torso"]["depth"] == len(layers) - 1


def test_create_and_save_puppet_report_progress_per_layer_and_make_the_same_puppet(tmp_path):
    layers, joints, plain = _puppet(128)
    seen = []
    puppet = pc.create_puppet(list(layers.items()), joints, sp.layer_follows(),
                              progress=lambda f, t: seen.append((f, t)))
    n = len(layers)
    # One call after each layer's outline and one after each layer's pairs, in order, ending at 1.
    assert [f for f, _ in seen] == [pytest.approx((i + 1) / (2 * n)) for i in range(2 * n)]
    assert seen[0][1] == "outline of layer 1 of %d (%s)" % (n, next(iter(layers)))
    assert puppet["junctions"] == plain["junctions"]
    written = []
    pf.save_puppet(str(tmp_path), puppet, progress=lambda f, t: written.append((f, t)))
    assert written == [(i / n, "writing layer %d of %d" % (i + 1, n)) for i in range(n)]
    assert len(os.listdir(tmp_path / "layers")) == n


def test_lattice_expansion_keeps_strands_apart():
    rgba = np.zeros((64, 64, 4), np.uint8)
    rgba[8:56, 10:14, 3] = 255   # two thin strands 8 px apart: they share grid squares
    rgba[8:56, 22:26, 3] = 255
    mesh = _native.LatticeMesh(rgba, cell_size=16, dilate_px=1)
    cells = mesh.cell_of_pixel
    left, right = set(cells[8:56, 9:15].ravel()) - {-1}, set(cells[8:56, 21:27].ravel()) - {-1}
    assert left.isdisjoint(right)
    lv = set(mesh.cells[sorted(left)].ravel())
    rv = set(mesh.cells[sorted(right)].ravel())
    assert lv.isdisjoint(rv)  # no shared vertex: moving one strand leaves the other alone
    assert mesh.triangles.shape == (2 * mesh.cells.shape[0], 3)
    # A solid square: an ordinary (n+1)^2 lattice.
    solid = np.zeros((64, 64, 4), np.uint8)
    solid[16:48, 16:48, 3] = 255
    m2 = _native.LatticeMesh(solid, cell_size=8, dilate_px=0)
    assert m2.cells.shape[0] == 16 and m2.rest.shape[0] == 25


def test_dense_map_is_bilinear_and_identity_at_rest():
    layers, _, _ = _puppet(256)
    mesh = _native.LatticeMesh(layers["torso"])
    d = mesh.dense_map(mesh.rest)
    covered = mesh.cell_of_pixel >= 0
    ys, xs = np.nonzero(covered)
    assert np.allclose(d[covered], np.stack([xs, ys], -1) + 0.5, atol=1e-4)
    assert np.isnan(d[~covered]).all()
    # An affine deformation of the vertices is reproduced exactly at every pixel.
    a = np.array([[1.1, 0.2], [-0.15, 0.95]])
    t = np.array([7.0, -3.0])
    d2 = mesh.dense_map(mesh.rest @ a.T + t)
    assert np.allclose(d2[covered], (np.stack([xs, ys], -1) + 0.5) @ a.T + t, atol=1e-3)


def test_registration_identity_pins_and_determinism():
    layers, joints, puppet = _puppet(384)
    prepared = pc.prepared_puppet(puppet)
    names = prepared.layer_names
    frame = [layers[n] for n in names]
    r = prepared.register_frame(frame, joints)
    worst = max(np.abs(d - m.rest).max() for d, m in zip(r["deformed"], prepared.meshes))
    assert worst < 0.75  # the template registers to itself
    pin_pos = prepared.meshes[2].rest[5] + (3.0, -2.0)
    pins = [(names[2], 5, tuple(pin_pos))]
    a = pc.register_exemplar_frame(prepared, layers, joints, pins=pins)
    b = pc.register_exemplar_frame(prepared, layers, joints, pins=pins)
    assert np.array_equal(a["deformed"][2][5], pin_pos)
    for da, db in zip(a["deformed"], b["deformed"]):
        assert np.array_equal(da, db)  # bit-identical with OpenMP


def test_registration_progress_and_cancel():
    layers, joints, puppet = _puppet(256)
    prepared = pc.prepared_puppet(puppet)
    frame = [layers[n] for n in prepared.layer_names]
    seen = []
    prepared.register_frame(frame, joints, progress=seen.append)
    assert seen and seen[-1] == 1.0 and all(0 <= f <= 1 for f in seen)
    flag = _native.CancelFlag()
    flag.set()
    with pytest.raises(_native.Cancelled):
        prepared.register_frame(frame, joints, cancel=flag)


def test_bad_input_errors(tmp_path):
    layers, joints, puppet = _puppet(128)
    items = list(layers.items())
    small = [(n, (im[:64] if n == "head" else im)) for n, im in items]
    with pytest.raises(pc.PuppetError, match="layer 'head': image is 128x64"):
        pc.create_puppet(small, joints, sp.layer_follows())
    empty = [(n, (np.zeros_like(im) if n == "torso" else im)) for n, im in items]
    with pytest.raises(pc.PuppetError, match="layer 'torso': is empty"):
        pc.create_puppet(empty, joints, sp.layer_follows())
    follows = dict(sp.layer_follows(), head=["neck", "tail"])
    with pytest.raises(pc.PuppetError, match="layer 'head': follows joint 'tail', which the rig lacks"):
        pc.create_puppet(items, joints, follows)
    # The native side names the same problems for hand-made puppet dicts.
    bad = [{"name": "a", "rgba": layers["torso"], "attachments": [(25, 1.0, 1.0)]}]
    with pytest.raises(ValueError, match="layer 'a': attachment to joint 25"):
        _native.PreparedPuppet(128, 128, bad)
    with pytest.raises(ValueError, match="layer 'a': image is 128x128, the template canvas is 100x128"):
        _native.PreparedPuppet(128, 100, bad[:1])
    prepared = pc.prepared_puppet(puppet)
    with pytest.raises(ValueError, match="frame_layers"):
        prepared.register_frame([layers["torso"]], joints)
    partial = {n: im for n, im in items if n != "head"}
    with pytest.raises(pc.PuppetError, match="exemplar frame: layer 'head' is missing"):
        pc.register_exemplar_frame(prepared, partial, joints)
    # Exemplar on disk: a frame with a layer missing, and a frame count that does not match the source.
    names = [n for n, _ in items]
    for i in range(0, 6, 2):
        os.makedirs(tmp_path / f"{i:04d}")
        for n in names:
            if not (i == 4 and n == "l_shin"):
                pf.write_rgba(str(tmp_path / f"{i:04d}" / f"{n}.png"), layers[n])
    with pytest.raises(pc.PuppetError, match="exemplar frame 0004: layer 'l_shin' is missing"):
        pf.exemplar_frame_paths(str(tmp_path), names, source_frame_count=6, step=2)
    with pytest.raises(pc.PuppetError, match="the source has 12 frames"):
        pf.exemplar_frame_paths(str(tmp_path), names, source_frame_count=12, step=2)


def test_puppet_and_analysis_files_reload_bit_exactly(tmp_path):
    layers, joints, puppet = _puppet(192)
    puppet["layers"][1]["labels"] = (layers["head"][..., 3] > 0).astype(np.int32) * 3
    pf.save_puppet(str(tmp_path), puppet)
    back = pf.load_puppet(str(tmp_path))
    assert back["joint_names"] == puppet["joint_names"] and back["junctions"] == puppet["junctions"]
    for a, b in zip(puppet["layers"], back["layers"]):
        assert a["name"] == b["name"] and a["depth"] == b["depth"] and a["follows"] == b["follows"]
        assert np.array_equal(a["rgba"], b["rgba"]) and a["attachments"] == b["attachments"]
        assert (a["labels"] is None) == (b["labels"] is None)
    assert np.array_equal(back["layers"][1]["labels"], puppet["layers"][1]["labels"])
    prepared = pc.prepared_puppet(back)
    names = prepared.layer_names
    frames = [0, 2]
    results = [prepared.register_frame([layers[n] for n in names], joints + i) for i in frames]
    deformed = [r["deformed"] for r in results]
    sj = np.stack([r["stylized_joints"] for r in results])
    so = np.stack([joints + i for i in frames])
    textures = [{n: f"exemplar/{i:04d}/{n}.png" for n in names} for i in frames]
    pf.save_analysis(str(tmp_path), names, prepared.meshes, frames, deformed, sj, so, textures,
                     params={"stop_push": 0.1})
    an = pf.load_analysis(str(tmp_path), prepared.meshes)
    assert list(an["frames"]) == frames and an["textures"] == textures and an["pose_difference"] is None
    assert np.array_equal(an["stylized_joints"], sj, equal_nan=True) and np.array_equal(an["source_joints"], so)
    for da, db in zip(deformed, an["deformed"]):
        for a, b in zip(da, db):
            assert a.dtype == b.dtype == np.float64 and np.array_equal(a, b)
    other = pc.prepared_puppet(back, cell_size=7)
    with pytest.raises(pc.PuppetError, match="mesh differs"):
        pf.load_analysis(str(tmp_path), other.meshes)


def test_split_labeled_frame():
    color = np.random.default_rng(0).integers(0, 255, (20, 30, 3), dtype=np.uint8)
    labels = np.zeros((20, 30), np.int32)
    labels[:, 10:] = 1
    labels[:, 20:] = 2
    parts = pf.split_labeled_frame(color, labels, {"a": 1, "b": [0, 2]})
    assert (parts["a"][:, 10:20, 3] == 255).all() and (parts["a"][:, :10, 3] == 0).all()
    assert np.array_equal(parts["b"][:, 20:, :3], color[:, 20:])
    with pytest.raises(pc.PuppetError, match="label map is 30x19"):
        pf.split_labeled_frame(color, labels[:19], {"a": 1})


PEPPER = os.path.join(SHARED_DATA, "style", "pepper_puppet")


@pytest.mark.skipif(not os.path.isdir(PEPPER), reason="needs ../shared/data/style/pepper_puppet")
def test_pepper_artwork_registers_to_deformed_copies():
    """A puppet of the real Pepper cut-out parts (one layer each, laid out on a 1024 canvas) registers to
    copies of itself deformed like the synthetic case. P_d alone: the outline fits (IoU), long parts
    with flat paint slide a little along their axis (EPE ~1.3 px); the elastic residual P_r, not
    tested here, is what brings it under 1 px."""
    parts, layers, bones, atts, prepared = sp.pepper_puppet(PEPPER)
    for seed in (3, 4):
        frame = sp.deform_frame(layers, bones, atts, seed=seed, max_shift=10.0)
        r = prepared.register_frame([frame["frame_layers"][p] for p in parts], frame["source_joints"])
        score = sp.score_registration(prepared, layers, frame, r["deformed"])
        print("pepper seed %d: EPE %.3f px, IoU min %.4f, joints max %.3f px" % (
            seed, score["epe"], min(score["iou"].values()), score["joint_error"].max()))
        print({p: (round(score["layer_epe"][p], 2), round(score["iou"][p], 3)) for p in parts},
              np.round(score["joint_error"], 2))
        assert score["epe"] <= 2.0
        assert min(score["iou"].values()) >= 0.97
        assert score["joint_error"].max() <= 4.5


_DETERMINISM_SCRIPT = """
import hashlib, numpy as np
from toonsynth import puppet_create as pc
from testdata import synthetic_puppet as sp
layers, joints = sp.make_synthetic_layers(256, 0)
puppet = pc.create_puppet(list(layers.items()), joints, sp.layer_follows())
names = puppet["joint_names"]
atts = {l["name"]: {names.index(j): p for j, p in l["attachments"].items()} for l in puppet["layers"]}
frame = sp.deform_frame(layers, sp.synthetic_bones(joints), atts, seed=5, elastic_px=2.0)
r = pc.register_exemplar_frame(pc.prepared_puppet(puppet), frame["frame_layers"], frame["source_joints"])
print(hashlib.sha1(b"".join(d.tobytes() for d in r["deformed"])).hexdigest())
"""


def test_registration_is_identical_for_any_thread_count():
    import subprocess
    import sys
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    digests = set()
    for threads in ("1", "3"):
        env = dict(os.environ, OMP_NUM_THREADS=threads,
                   PYTHONPATH=os.pathsep.join([os.path.join(root, "python"), os.path.join(root, "tests")]))
        out = subprocess.run([sys.executable, "-c", _DETERMINISM_SCRIPT], env=env, capture_output=True, text=True,
                             check=True)
        digests.add(out.stdout.strip())
    assert len(digests) == 1


def test_sub_labels_drive_the_push():
    """A flat-coloured disc turned 20 degrees: its outline cannot tell the rotation, its sub-labels can."""
    size, c, radius = 256, 128.0, 70.0
    ys, xs = np.mgrid[0:size, 0:size] + 0.5
    disc = np.hypot(xs - c, ys - c) <= radius
    rgba = np.zeros((size, size, 4), np.uint8)
    rgba[disc] = (180, 120, 60, 255)
    ang = np.arctan2(ys - c, xs - c)
    labels = np.where(disc, 1 + ((ang + np.pi) // (np.pi / 3)).astype(np.int32) % 2, 0).astype(np.int32)
    theta = np.radians(20)
    rot = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    # Frame = template turned about the centre; labels sampled by nearest neighbour.
    back = (np.stack([xs - c, ys - c], -1) @ rot) + c  # rot^T applied to each frame point
    bi = np.clip(np.floor(back[..., 1]).astype(int), 0, size - 1)
    bj = np.clip(np.floor(back[..., 0]).astype(int), 0, size - 1)
    frame_labels = labels[bi, bj].astype(np.int32)
    frame = rgba[bi, bj]
    att = [(0, c - 40.0, c), (1, c + 40.0, c)]
    prepared = _native.PreparedPuppet(size, size, [{"name": "disc", "rgba": rgba, "labels": labels, "attachments": att}])
    joints = np.full((18, 2), np.nan)
    joints[0], joints[1] = (c - 40.0, c), (c + 40.0, c)  # the skeleton says: not turned
    truth = (prepared.meshes[0].rest - c) @ rot.T + c
    inside = np.hypot(*(prepared.meshes[0].rest - c).T) < radius - 8
    with_labels = prepared.register_frame([frame], joints, frame_labels=[frame_labels])["deformed"][0]
    without = prepared.register_frame([frame], joints)["deformed"][0]
    err_with = np.linalg.norm(with_labels - truth, axis=1)[inside].mean()
    err_without = np.linalg.norm(without - truth, axis=1)[inside].mean()
    print("sub-labels: %.2f px with, %.2f px without" % (err_with, err_without))
    assert err_without > 5.0
    assert err_with < 1.5
