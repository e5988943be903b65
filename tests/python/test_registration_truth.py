"""Registration inside the parts (issue 15): the hard ground truth of synthetic_puppet.hard_frame -- parts
moved apart at joints, flat and textured parts, an elastic bend per layer, S_o off, hidden parts -- at a
size that runs in seconds (the 1024² figures are in scripts/bench_registration_truth, docs/benchmarks.md)."""
import os

import numpy as np
import pytest

from conftest import SHARED_DATA
from testdata import synthetic_puppet as sp
from toonsynth import _native, analysis, puppet_create as pc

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


@pytest.fixture(scope="module")
def one_flat_thigh():
    """The issue's reproduction: one flat-painted thigh, no junctions, an exact skeleton, a nearly
    affine truth (2 px bend)."""
    size = 512
    layers, joints = sp.make_synthetic_layers(size, 0, flat=FLAT)
    one = {"l_thigh": layers["l_thigh"]}
    puppet = pc.create_puppet(list(one.items()), joints, {"l_thigh": ["l_hip", "l_knee"]})
    prepared = pc.prepared_puppet(puppet)
    atts = {"l_thigh": {puppet["joint_names"].index(j): p for j, p in puppet["layers"][0]["attachments"].items()}}
    bones = {"l_thigh": sp.synthetic_bones(joints)["l_thigh"][:2] + (None,)}
    return one, prepared, atts, bones


def test_more_pushes_do_not_slide_a_flat_part(one_flat_thigh):
    """20, 50 and 200 pushes per level (no early stop): the map no longer slides along the flat thigh's
    axis (before the confidence-weighted push: 0.5-4.9 px at 20 pushes, 13-23 px at 200). Not yet strictly
    monotone: 0.37 -> 0.47 px (seed 1), 0.33 -> 0.61 px (seed 2) from 20 to 200 pushes (docs/puppet.md)."""
    one, prepared, atts, bones = one_flat_thigh
    for seed in (1, 2):
        frame = sp.hard_frame(one, bones, atts, seed=seed, elastic_px=2.0, skeleton_noise=0.0, hidden=False)
        best_affine = sp.best_affine_epe(one, frame, ["l_thigh"])["l_thigh"].mean()
        epe = {}
        for pushes in (20, 50, 200):
            r = prepared.register_frame([frame["frame_layers"]["l_thigh"]], frame["source_joints"],
                                        params=_params(max_iterations=pushes, stop_push=0.0))
            epe[pushes] = _epe(prepared, one, frame, r["deformed"], ["l_thigh"])["l_thigh"]
        print("seed %d: best affine %.3f px, EPE at 20/50/200 pushes %s" % (seed, best_affine, epe))
        assert max(epe.values()) <= 0.7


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
