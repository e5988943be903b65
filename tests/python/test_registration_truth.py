"""Registration inside the parts: the hard ground truth of synthetic_puppet.hard_frame -- parts
moved apart at joints, flat and textured parts, an elastic bend per layer, S_o off, hidden parts -- at a
size that runs in seconds (the 1024² figures are in scripts/bench_registration_truth, docs/benchmarks.md)."""
import os

import cv2
import numpy as np
import pytest

from conftest import SHARED_DATA
from testdata import synthetic_puppet as sp
from toonsynth import _native, analysis, puppet_create as pc, puppet_file

FLAT = ("l_thigh", "r_thigh", "l_forearm", "r_forearm")


def _figure(size):
    layers, joints = sp.make_synthetic_layers(size, 0, flat=FLAT)
    puppet = pc.create_puppet(list(layers.items()), joints, sp.layer_follows())
    atts = {l["name"]: {puppet["joint_names"].index(j): p for j, p in l["attachments"].items()} for l in puppet["layers"]}
    return layers, joints, puppet, atts


def _params(**kw):
    p = _native.RegistrationParams()
    p.max_iterations = 20  # a job's default
    for k, v in kw.items():
        setattr(p, k, v)
    return p


def _epe(prepared, layers, frame, deformed, names):
    return {n: sp.map_errors(layers, frame, n, prepared.meshes[l].dense_map(deformed[l])).mean()
            for l, n in enumerate(names)}


def _one_flat_part(name, size=512):
    """The slide's reproduction: one flat-painted part, no junctions, an exact skeleton."""
    layers, joints = sp.make_synthetic_layers(size, 0, flat=FLAT)
    one = {name: layers[name]}
    puppet = pc.create_puppet(list(one.items()), joints, {name: sp.layer_follows()[name][:2]})
    prepared = pc.prepared_puppet(puppet)
    atts = {name: {puppet["joint_names"].index(j): p for j, p in puppet["layers"][0]["attachments"].items()}}
    bones = {name: sp.synthetic_bones(joints)[name][:2] + (None,)}
    return one, prepared, atts, bones


@pytest.mark.parametrize("name", ["l_thigh", "l_forearm"])
def test_more_pushes_never_make_the_result_worse(name):
    """20, 50 and 200 pushes per level (the push-size stop off, so only the data term's stall stops a
    level): the map of a flat part is no worse after more pushes, at a nearly affine truth (2 px bend)
    and at a 5 px bend. Without the stall stop the lattice random-walks: the thigh, seed 2, went
    0.33 -> 0.57 px (2 px bend) and the forearm 0.81 -> 1.03 px (5 px) from 20 to 200 pushes."""
    one, prepared, atts, bones = _one_flat_part(name)
    for bend, bar in ((2.0, 0.7), (5.0, 1.2)):  # measured at most 0.41 and 1.04 px
        for seed in (1, 2):
            frame = sp.hard_frame(one, bones, atts, seed=seed, elastic_px=bend, skeleton_noise=0.0, hidden=False)
            epe = {}
            for pushes in (20, 50, 200):
                r = prepared.register_frame([frame["frame_layers"][name]], frame["source_joints"],
                                            params=_params(max_iterations=pushes, stop_push=0.0))
                epe[pushes] = _epe(prepared, one, frame, r["deformed"], [name])[name]
            print("%s, %g px bend, seed %d: EPE at 20/50/200 pushes %s" % (name, bend, seed, epe))
            assert epe[50] <= epe[20] + 0.02 and epe[200] <= epe[20] + 0.02
            assert max(epe.values()) <= bar  # and no slide (before the confidence-weighted push: 13-23 px)


def test_junctions_hold_only_where_the_frame_shows_the_parts_joined():
    """Half the parts moved 24 px off their parent: exactly those junctions are let go in this frame
    (the oracle is the generator's list of moved parts), and the map is better than with every
    junction held (the old rule)."""
    size = 512
    layers, joints, puppet, atts = _figure(size)
    prepared = pc.prepared_puppet(puppet)
    names = prepared.layer_names
    frame = sp.hard_frame(layers, sp.synthetic_bones(joints), atts, seed=100, elastic_px=2.5, skeleton_noise=4.0,
                          gap_px=24.0, hidden=False)
    assert 2 <= len(frame["gaps"]) <= 7
    flat = [frame["frame_layers"][n] for n in names]
    r = prepared.register_frame(flat, frame["source_joints"], params=_params())
    expected = [j["layers"][1] not in frame["gaps"] for j in puppet["junctions"]]
    assert r["junction_held"] == expected
    always = prepared.register_frame(flat, frame["source_joints"], params=_params(junction_tolerance=0.0))
    assert all(always["junction_held"])
    held, kept = (np.mean(list(_epe(prepared, layers, frame, x["deformed"], names).values())) for x in (r, always))
    print("EPE %.3f px with the frame's junctions, %.3f px with all held" % (held, kept))
    assert held < kept - 0.1


def test_stylized_joints_weigh_attachments_by_their_distance_from_the_layer():
    """A joint carried by two layers, one with the point on it and one with the point 180 px off it (a
    skirt's "neck"): the far one weighs 1 / (1 + (180 / s)^2), s = max(cell, 2 % of the canvas)."""
    size = 512
    ys, xs = np.mgrid[0:size, 0:size] + 0.5

    def disc(cx, cy, r):
        rgba = np.zeros((size, size, 4), np.uint8)
        rgba[..., 0] = 200
        rgba[..., 3] = (np.hypot(xs - cx, ys - cy) <= r) * 255
        return rgba

    near, far = disc(150, 150, 40), disc(400, 150, 40)
    point = (150.5, 150.5)  # inside `near`; 400 - 40 - 150.5 = 209.5 px from `far`'s edge
    layers = [{"name": "near", "rgba": near, "attachments": [(2, *point)]},
              {"name": "far", "rgba": far, "attachments": [(2, *point), (3, 400.5, 150.5)]}]
    prepared = _native.PreparedPuppet(size, size, layers)
    w = prepared.attachment_weights
    s = max(prepared.meshes[1].cell_size, 0.02 * size)
    assert w[0][0] == pytest.approx(1.0)
    assert w[1][1] == pytest.approx(1.0)
    assert w[1][0] == pytest.approx(1.0 / (1.0 + (209.5 / s) ** 2), rel=0.01)
    # Move the far layer by 30 px: S_p of joint 2 follows the near layer almost alone.
    deformed = [m.rest.copy() for m in prepared.meshes]
    deformed[1] = deformed[1] + [30.0, 0.0]
    sj = prepared.stylized_joints(deformed)
    expected = (np.array(point) * w[0][0] + (np.array(point) + [30, 0]) * w[1][0]) / (w[0][0] + w[1][0])
    np.testing.assert_allclose(sj[2], expected, atol=1e-6)
    assert abs(sj[2][0] - point[0]) < 0.1


def test_the_iou_renderer_reproduces_known_maps():
    """render_map_alpha, the renderer the hard-truth IoU uses for P_d + P_r: the identity map gives the
    template layer back, a map moved by whole pixels gives it moved by those pixels, and the true map
    gives the true frame layer (oracles: the template and the generator's own frame)."""
    size = 256
    layers, bones, atts, _ = sp.hard_figure(size)
    centres = sp.pixel_centres(size, size).astype(np.float32)
    frame = sp.hard_frame(layers, bones, atts, seed=7, elastic_px=3.0, skeleton_noise=0.0, hidden=False)

    def iou(a, b):
        return (a & b).sum() / (a | b).sum()

    for name in ("torso", "l_forearm"):
        inside = layers[name][..., 3] >= 128
        same = sp.render_map_alpha(layers[name], centres)
        assert iou(same, inside) >= 0.995
        moved = sp.render_map_alpha(layers[name], centres + np.float32([3, -2]))
        np.testing.assert_array_equal(moved, np.roll(same, (-2, 3), axis=(0, 1)))
        truth = frame["whole_layers"][name][..., 3] >= 128
        assert iou(sp.render_map_alpha(layers[name], frame["gt_maps"][name]), truth) >= 0.99


def test_the_frame_checks_a_cut_layer_only_where_no_layer_in_front_covers_it():
    """hard_frame's `uncovered` and frame_disagreement, what the hidden-parts scores rest on: a cut layer
    is its whole layer on the uncovered pixels and empty elsewhere; the true map renders it with few
    wrong pixels there and a map moved by 3 px with many; a map changed only under the front (3 px off on
    template pixels the frame does not show, away from those it does) is as right for the frame as the
    truth, though its IoU against the whole layer drops (oracle: the generator's own layers)."""
    size = 256
    layers, bones, atts, puppet = sp.hard_figure(size)
    frame = sp.hard_frame(layers, bones, atts, seed=103, elastic_px=3.0, skeleton_noise=0.0,
                          joint_count=len(puppet["joint_names"]), hidden=True)
    names = list(frame["whole_layers"])
    for i, n in enumerate(names):
        front = [frame["whole_layers"][f][..., 3] >= 128 for f in names[i + 1:]]
        free = ~np.any(front, axis=0) if front else np.ones((size, size), bool)
        np.testing.assert_array_equal(frame["uncovered"][n], free)
        np.testing.assert_array_equal(frame["frame_layers"][n][free], frame["whole_layers"][n][free])
        assert not frame["frame_layers"][n][~free].any()
    name = max(names, key=lambda n: (~frame["visible"][n] & (layers[n][..., 3] >= 128)).sum())
    inside, seen = layers[name][..., 3] >= 128, frame["visible"][name]
    assert (inside & ~seen).sum() > 0.3 * inside.sum()  # a layer largely (> 30 %) hidden
    truth = frame["gt_maps"][name]
    shown = (frame["frame_layers"][name][..., 3] >= 128).sum()
    base = sp.frame_disagreement(layers, frame, name, truth)
    assert base <= 0.02 * shown
    assert sp.frame_disagreement(layers, frame, name, truth + np.float32([3, 0])) >= 5 * base + 20
    far = cv2.distanceTransform((~seen).astype(np.uint8), cv2.DIST_L2, 3) > 3
    changed = truth.copy()
    changed[far] += np.float32([3, 0])
    assert abs(sp.frame_disagreement(layers, frame, name, changed) - base) <= 0.002 * shown + 2
    whole = frame["whole_layers"][name][..., 3] >= 128
    rendered = sp.render_map_alpha(layers[name], changed)
    assert (rendered & whole).sum() / (rendered | whole).sum() < 0.97
    # The bench's other two references: a slide of 2 px at the middle, none at the ends; the best affine
    # map is the truth where the truth is affine (no elastic bend).
    moved = (sp.slid_along_bone(layers, name, bones[name], truth, 2.0) - truth)[inside]
    slide = np.linalg.norm(moved, axis=1)
    assert 1.95 <= slide.max() <= 2.0 + 1e-9 and slide.min() <= 0.05
    a, b = (np.asarray(p, np.float64) for p in bones[name][:2])
    tip = truth[int(b[1]), int(b[0])] - truth[int(a[1]), int(a[0])]  # the bone as the truth turns it
    assert moved[slide.argmax()] @ tip / (slide.max() * np.linalg.norm(tip)) >= 0.99
    rigid = sp.hard_frame(layers, bones, atts, seed=103, elastic_px=0.0, skeleton_noise=0.0,
                          joint_count=len(puppet["joint_names"]), hidden=True)
    np.testing.assert_allclose(sp.best_affine_map(layers, rigid, name)[inside], rigid["gt_maps"][name][inside], atol=1e-3)


# The hard settings scaled to a 384² canvas (seconds per frame): S_o off by up to 32 px at 1024² is 12 px
# here; parts still moved 24 px apart, 5 px elastic bends. 1024² figures: scripts/bench_registration_truth.
HARD_SIZE = 384
PEPPER = os.path.join(SHARED_DATA, "style", "pepper_puppet")


def _hard_scores(puppet_parts, tmp_path, seeds, registration=None, **frame_kw):
    """Analyse hard frames as `toonsynth analyze` does; per frame: mean EPE of P_d + P_r, the best
    per-layer affine fit's, the worst layer's EPE (and over the pixels the frame shows: seen_worst), min IoU
    (P_d + P_r forward-rendered; against the whole true layer, and over the frame pixels no layer in front
    covers: uncovered_iou) and mean S_p error."""
    layers, bones, atts, puppet = puppet_parts
    puppet_file.save_puppet(str(tmp_path / "puppet"), puppet)
    an = analysis.Analyzer(str(tmp_path / "puppet"), registration=dict({"max_iterations": 20}, **(registration or {})))
    names = an.layer_names
    rows = []
    for seed in seeds:
        frame = sp.hard_frame(layers, bones, atts, seed=seed, joint_count=len(puppet["joint_names"]), **frame_kw)
        r = an.analyze_frame([frame["frame_layers"][n] for n in names], [None] * len(names), frame["source_joints"])
        sc = sp.score_analysis(layers, frame, r, an.meshes, names)
        affine = np.concatenate(list(sp.best_affine_epe(layers, frame, names).values())).mean()
        rows.append({"epe": np.concatenate(list(sc["epe"].values())).mean(), "affine": affine,
                     "worst": max(e.mean() for e in sc["epe"].values()), "iou": min(sc["iou"].values()),
                     "joints": sc["joint_errors"].mean(),
                     "seen_worst": max(e.mean() for e in sc["epe_seen"].values() if len(e)),
                     "uncovered_iou": min(sc["iou_uncovered"].values())})
        print("seed %d: EPE %.3f px (best affine %.3f), worst layer %.2f px (over the pixels the frame shows %.2f), "
              "IoU min %.4f (where the layer could show %.4f), S_p mean %.2f px"
              % (seed, rows[-1]["epe"], affine, rows[-1]["worst"], rows[-1]["seen_worst"], rows[-1]["iou"],
                 rows[-1]["uncovered_iou"], rows[-1]["joints"]))
    return rows


def _assert_within(rows, epe, ratio, worst, iou, joints, iou_key="iou"):
    for row in rows:
        assert row["epe"] <= epe and row["epe"] <= ratio * row["affine"]
        assert row["worst"] <= worst and row[iou_key] >= iou and row["joints"] <= joints


def test_hard_truth_skeleton_off_by_a_lot(tmp_path):
    """S_o off by up to 12 px at 384² (32 px at 1024²). Measured: EPE 0.31 / 0.44 px, 0.39 / 0.36 of the
    best affine fit, worst layer 0.97 / 1.69 px, IoU min 0.992 / 0.986, S_p 0.30 / 0.36 px."""
    rows = _hard_scores(sp.hard_figure(HARD_SIZE), tmp_path, (101, 102), elastic_px=5.0, skeleton_noise=12.0,
                        hidden=False)
    _assert_within(rows, epe=0.6, ratio=0.6, worst=2.5, iou=0.97, joints=0.6)


@pytest.mark.skipif(not os.path.isdir(PEPPER), reason="needs ../shared/data/style/pepper_puppet")
def test_hard_truth_on_the_pepper_artwork(tmp_path):
    """The real Pepper parts at 384², S_o off by 8 px. Measured: EPE 0.48 / 0.36 px, 0.66 / 0.45 of the best
    affine fit, worst layer 0.97 / 0.69 px, IoU min 0.979 / 0.965, S_p 0.37 / 0.49 px."""
    rows = _hard_scores(sp.hard_pepper(PEPPER, HARD_SIZE), tmp_path, (101, 102), elastic_px=5.0, skeleton_noise=8.0,
                        hidden=False)
    _assert_within(rows, epe=0.7, ratio=0.8, worst=1.5, iou=0.95, joints=0.8)


@pytest.fixture(scope="module")
def hidden_rows(tmp_path_factory):
    """Each layer cut where the layers in front cover it (the artist paints only what shows)."""
    return _hard_scores(sp.hard_figure(HARD_SIZE), tmp_path_factory.mktemp("hidden"), (101, 102), elastic_px=5.0,
                        skeleton_noise=8.0, hidden=True)


def test_hard_truth_with_hidden_parts_where_the_frame_shows_them(hidden_rows):
    """The goal's bars with parts cut by the layers in front, IoU taken over the frame pixels no layer in
    front covers (the outline the frame shows; under the front a cut part's shape is not in the frame).
    Measured: EPE 0.43 / 0.55 px, 0.54 / 0.45 of the best affine fit, worst layer 0.68 / 1.86 px, IoU
    there 0.990 / 0.987, S_p 0.30 / 0.43 px."""
    _assert_within(hidden_rows, epe=0.6, ratio=0.6, worst=2.5, iou=0.97, joints=0.6, iou_key="uncovered_iou")


@pytest.mark.xfail(strict=True, reason="hidden parts' shape under the layers in front: IoU min against the whole "
                                       "true layer 0.977 / 0.952 at 384² (0.990 / 0.987 where the layer could show)")
def test_hard_truth_with_hidden_parts(hidden_rows):
    """The goal's bars as with parts painted whole, IoU against the whole true layer. What a cut part's
    shape is under the layers in front is not in the frame (docs/puppet.md), so this is expected to fail
    until the frames carry it; strict, so a pass (a change in the scoring or the generator) is seen."""
    _assert_within(hidden_rows, epe=0.6, ratio=0.6, worst=2.5, iou=0.97, joints=0.6)
