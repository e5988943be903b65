"""Registration inside the parts (issue 15): the hard ground truth of synthetic_puppet.hard_frame -- parts
moved apart at joints, flat and textured parts, an elastic bend per layer, S_o off, hidden parts -- at a
size that runs in seconds (the 1024² figures are in scripts/bench_registration_truth, docs/benchmarks.md)."""
import os

import numpy as np
import pytest

from conftest import SHARED_DATA
from toonsynth import _native, analysis, puppet_create as pc, synthetic_puppet as sp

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


def test_more_pushes_never_make_a_flat_part_worse(one_flat_thigh):
    """20, 50 and 200 pushes per level (no early stop): the map converges instead of sliding along the
    flat thigh's axis, and stays near the best affine fit of the truth."""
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
        assert epe[50] <= epe[20] + 0.05 and epe[200] <= epe[20] + 0.05
        assert epe[200] <= max(0.6, 1.5 * best_affine)
