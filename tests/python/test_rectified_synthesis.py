"""Rectified synthesis (docs/synthesis.md, Rotation): parts the target turns 30-60 degrees keep the paint of the
painted frame they were drawn from, on their own part, against the known answer (that painted frame carried by the
rotation, composited in numpy: tests/testdata/rotation_case.py)."""
import os

import cv2
import numpy as np
import pytest

from conftest import SHARED_DATA
from toonsynth import _native
from testdata import rotation_case as rc

PEPPER = os.path.join(SHARED_DATA, "style", "pepper_puppet")
PARAMS = _native.SynthesisParams(search_vote_iters=3, patchmatch_iters=2, guide_weights=[2, 1])


def rectified(case, seed=0, **kw):
    return _native.synthesize_rectified(case["poser"], seed=seed, params=PARAMS, **kw, **rc.vote_args(case))


def skeleton_only(case):
    va = rc.vote_args(case)
    return _native.target_guides(case["poser"], va["weights"], va["source_joints"], va["meshes"],
                                 target_joints=va["target_joints"], size=va["size"], draw_order=va["draw_order"],
                                 mode=_native.BlendMode.SKELETON_ONLY)["rgba"]


def seeds_drawing_each_frame(case, **kw):
    """{painted frame: (seed, result)} for the first seeds of 0..19 whose draw took that frame's paint."""
    found = {}
    for seed in range(20):
        r = rectified(case, seed=seed, **kw)
        found.setdefault(r["rectified_frame"][0], (seed, r))
        if len(found) == len(case["frames"]):
            break
    return found


def palette_leakage(case, image, frame=0):
    """Per part: share of its pixels (where it is on top in the answer, 3 px inside) whose colour is nearer another
    part's mean colour in painted `frame` than its own (for parts of distinct palettes, as the generated ones)."""
    img = image.astype(np.float32) / 255.0
    top = rc.answer(case, [frame] * len(case["names"]))[1]
    means = []
    for layer in case["frames"][frame]:
        f = layer.astype(np.float32) / 255.0
        means.append(f[f[..., 3] >= 0.5][:, :3].mean(axis=0))
    means = np.asarray(means)
    out = {}
    for l, name in enumerate(case["names"]):
        d = np.linalg.norm(img[rc.interior(top == l)][:, None, :3] - means[None], axis=2)
        out[name] = float(np.mean(np.argmin(d, axis=1) != l))
    return out


def wrong_paint(case, image, chosen, tolerance=0.2):
    """Per part: share of its pixels (where it is on top in the answer, 3 px inside) whose colour, averaged over
    3 x 3, is off the answer's by more than `tolerance` (mean |RGB|, 0..1): paint that is not this part's there
    (a patch of another part, or of the wrong place). No tint or grain of the fresh paint comes near it."""
    blur = lambda x: cv2.blur(np.ascontiguousarray(x[..., :3] * x[..., 3:]), (3, 3))
    truth, top = rc.answer(case, chosen)
    err = np.abs(blur(image.astype(np.float32) / 255.0) - blur(truth)).mean(axis=2)
    return {name: float(np.mean(err[rc.interior(top == l)] > tolerance))
            for l, name in enumerate(case["names"])}


def test_turned_generated_parts_keep_their_paint():
    """Three generated parts of distinct palettes (brown stripes, a thin green dotted forearm, blue hatching), turned 45, 30 and 60
    degrees: each keeps its texture's detail and its own palette (the forearm's dots may shift in phase), with the paint
    of painted frame A or of B, whichever the seed drew, against that frame's answer."""
    case = rc.build(*rc.procedural_parts(256), 256)
    drawn = seeds_drawing_each_frame(case)
    assert sorted(drawn) == [0, 1]  # the seed decides which painted frame's paint a target frame shows
    for frame, (seed, r) in sorted(drawn.items()):
        assert r["rectified_frame"] == [frame] * 3  # one draw for the whole frame
        s, answer = rc.scores(case, r["image"], r["rectified_frame"]), rc.scores(case, rc.answer(case, r["rectified_frame"])[0], r["rectified_frame"])
        leaks = palette_leakage(case, r["image"], frame)
        for name, p in s["parts"].items():
            print("frame %d (seed %d) %s %d deg: detail %.2f of the answer's, colour error %.4f, leakage %.2f %%" % (
                frame, seed, name, p["angle"], p["detail"] / answer["parts"][name]["detail"], p["colour_error"], 100 * leaks[name]))
        for name, p in s["parts"].items():
            assert 0.9 <= p["detail"] / answer["parts"][name]["detail"] <= 1.1
            assert leaks[name] <= 0.01
        again = rectified(case, seed=seed)
        assert np.array_equal(again["image"], r["image"]) and np.array_equal(again["labels"], r["labels"])


def test_no_smoothing_keeps_the_heaviest_frames_paint():
    """Boiling (sigma_space) 0: every seed takes the paint of the heaviest voted frame (A, 0.65)."""
    case = rc.build(*rc.procedural_parts(128), 128)
    assert [rectified(case, seed=seed, sigma_space=0.0)["rectified_frame"] for seed in range(6)] == [[0, 0, 0]] * 6


def test_bad_input_names_the_argument():
    case = rc.build(*rc.procedural_parts(128), 128)
    va = rc.vote_args(case)
    va["painted"] = None
    with pytest.raises(ValueError, match="painted"):
        _native.synthesize_rectified(case["poser"], **va)
    with pytest.raises(TypeError):  # settings are a SynthesisParams, not a dict of names
        _native.synthesize_rectified(case["poser"], params={"bogus": 1}, **rc.vote_args(case))


@pytest.mark.skipif(not os.path.isdir(PEPPER), reason="needs ../shared/data/style/pepper_puppet")
def test_pepper_parts_turned_up_to_60_degrees():
    """The 13 real Pepper cut-out parts, turned 30-60 degrees, with a seed that draws painted frame A's paint and one
    that draws B's: every part (the thin thighs below the skirt included) keeps >= 0.9 of the answer's detail, colour
    error inside the character below the skeleton-only puppet's, every part's paint on its own part."""
    case = rc.build(*rc.pepper_parts(PEPPER, 384), 384)
    skel = rc.scores(case, skeleton_only(case))
    drawn = seeds_drawing_each_frame(case)
    assert sorted(drawn) == [0, 1]
    for frame, (seed, r) in sorted(drawn.items()):
        chosen = r["rectified_frame"]
        s = rc.scores(case, r["image"], chosen)
        answer = rc.scores(case, rc.answer(case, chosen)[0], chosen)
        detail = {n: s["parts"][n]["detail"] / answer["parts"][n]["detail"] for n in case["names"]}
        leaks = wrong_paint(case, r["image"], chosen)
        print("frame %d (seed %d): colour error %.4f (skeleton only %.4f); worst detail %.2f (%s); worst leakage %.2f %% (%s)" % (
            frame, seed, s["colour_error"], skel["colour_error"], min(detail.values()), min(detail, key=detail.get),
            100 * max(leaks.values()), max(leaks, key=leaks.get)))
        assert s["colour_error"] <= skel["colour_error"]
        assert min(detail.values()) >= 0.9
        assert max(leaks.values()) <= 0.01
