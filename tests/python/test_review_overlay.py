"""Registration review (review_overlay): on a frame registered from a known warp the drawn outline lies
within 1 px of the truth, a layer registered the wrong way round is listed as a bad fit."""
import os

import numpy as np
import pytest

from toonsynth import analysis, puppet_create as pc, puppet_file as pf, review_overlay as ro
from testdata import synthetic_puppet as sp

SIZE = 384


@pytest.fixture(scope="module")
def reviewed(tmp_path_factory):
    """The synthetic puppet, one exemplar frame made from it by known rigid motions per layer (no elastic
    warp, no skeleton noise), analysed; the review of that frame."""
    tmp = tmp_path_factory.mktemp("review")
    layers, joints = sp.make_synthetic_layers(SIZE, 0)
    puppet = pc.create_puppet(list(layers.items()), joints, sp.layer_follows())
    pdir = str(tmp / "puppet")
    pf.save_puppet(pdir, puppet)
    attach = {l["name"]: {puppet["joint_names"].index(j): p for j, p in l["attachments"].items()}
              for l in puppet["layers"]}
    frame = sp.deform_frame(layers, sp.synthetic_bones(joints), attach, seed=3, max_angle=12.0, max_stretch=0.0,
                            elastic_px=0.0, skeleton_noise=0.0, max_shift=8.0)
    ex = tmp / "exemplar" / "0000"
    os.makedirs(ex)
    for name, rgba in frame["frame_layers"].items():
        pf.write_rgba(str(ex / (name + ".png")), rgba)
    source = np.where(np.isfinite(frame["source_joints"]), frame["source_joints"], joints)[None]
    an = analysis.Analyzer(pdir)
    cache = analysis.analyze(pdir, str(tmp / "exemplar"), source, str(tmp / "cache"), workers=1)
    style = analysis.StylePuppet(cache, an)
    painted = [frame["frame_layers"][n] for n in an.layer_names]
    return an, style, frame, painted, ro.review_frame(an, style, 0, painted)


def test_the_outline_of_a_frame_registered_from_a_known_warp_is_within_1px_of_the_truth(reviewed):
    an, style, frame, painted, review = reviewed
    worst = {}
    for l, entry in enumerate(review["layers"]):
        rest = ro.template_outline(an.template_alpha[l])
        ij = np.floor(rest).astype(int)   # outline points are template pixel centres
        truth = frame["gt_maps"][entry["name"]][ij[:, 1], ij[:, 0]]
        err = np.linalg.norm(entry["outline"] - truth, axis=1)
        worst[entry["name"]] = (float(np.mean(err)), float(np.percentile(err, 95)))
    print("outline error per layer (mean, 95th percentile px):", worst)
    assert all(m <= 1.0 and p95 <= 1.5 for m, p95 in worst.values()), worst
    assert all(e["iou"] > 0.9 and e["flipped"] == 0 and not e["bad"] for e in review["layers"]), \
        [(e["name"], e["iou"], e["flipped"], e["bad"]) for e in review["layers"]]
    assert review["bad"] == []


def test_the_overlay_image_draws_each_outline_where_the_review_puts_it(reviewed):
    an, style, frame, painted, review = reviewed
    img = ro.overlay_image(review, painted, SIZE, SIZE, show_lattice=False)
    assert img.shape == (SIZE, SIZE, 4) and (img[..., 3] == 255).all()
    for l, entry in enumerate(review["layers"]):
        color = np.array(ro._OUTLINE_COLORS[l % len(ro._OUTLINE_COLORS)])
        pts = np.floor(entry["outline"][::7]).astype(int)
        near = [np.abs(img[max(y - 1, 0):y + 2, max(x - 1, 0):x + 2, :3].astype(int) - color).sum(axis=2).min()
                for x, y in pts]
        assert np.mean(np.array(near) < 60) > 0.8, entry["name"]


def test_a_layer_registered_the_wrong_way_round_is_listed(reviewed):
    an, style, frame, painted, review = reviewed
    l = next(i for i, l in enumerate(an.puppet["layers"]) if len(l["follows"]) == 2)
    name = an.layer_names[l]
    j0, j1 = (an.puppet["joint_names"].index(j) for j in an.puppet["layers"][l]["follows"])
    flipped = style.stylized_joints.copy()
    flipped[0, [j0, j1]] = flipped[0, [j1, j0]]   # the limb's two ends swapped in S_p
    style.stylized_joints, kept = flipped, style.stylized_joints
    try:
        bad = ro.review_frame(an, style, 0, painted)
    finally:
        style.stylized_joints = kept
    entry = next(e for e in bad["layers"] if e["name"] == name)
    assert entry["turn_deg"] > 150 and any(name in b and "turned" in b for b in bad["bad"])
