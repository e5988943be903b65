"""The joined analysis (P_d, then P_r on top) on the project's synthetic ground truth at 1024x1024."""
import os

import numpy as np
import pytest

from conftest import SHARED_DATA

from toonsynth import _native, analysis
from toonsynth import puppet_create as pc
from toonsynth import puppet_file as pf
from testdata import synthetic_puppet as sp


@pytest.fixture(scope="module")
def registered(tmp_path_factory):
    layers, joints = sp.make_synthetic_layers(1024, 0)
    puppet = pc.create_puppet(list(layers.items()), joints, sp.layer_follows())
    d = str(tmp_path_factory.mktemp("puppet"))
    pf.save_puppet(d, puppet)
    an = analysis.Analyzer(d)
    attach = {l["name"]: {puppet["joint_names"].index(j): p for j, p in l["attachments"].items()}
              for l in puppet["layers"]}
    frame = sp.deform_frame(layers, sp.synthetic_bones(joints), attach, seed=1)
    frame_layers = [frame["frame_layers"][n] for n in an.layer_names]
    result = an.analyze_frame(frame_layers, [None] * len(frame_layers), frame["source_joints"])
    return an, layers, frame, result


def _epe(an, layers, frame, maps, crops=None):
    errors = []
    for l, name in enumerate(an.layer_names):
        inside = layers[name][..., 3] >= 128
        if crops is None:
            d = maps[l]
        else:
            x, y, w, h = crops[l]
            d = np.full(inside.shape + (2,), np.nan, np.float32)
            d[y:y + h, x:x + w] = maps[l]
        errors.append(np.linalg.norm(d[inside] - frame["gt_maps"][name][inside], axis=1))
    return float(np.concatenate(errors).mean())


def test_residual_on_top_of_arap_meets_the_bars_and_helps(registered):
    an, layers, frame, r = registered
    pd_alone = _epe(an, layers, frame, [m.dense_map(v) for m, v in zip(an.meshes, r["deformed"])])
    pd_pr = _epe(an, layers, frame, r["maps"], r["crops"])
    # IoU of each frame layer pulled back into template space against the template layer: through
    # P_d + P_r (the rectified texture P_t) and through P_d alone.
    ious, ious_pd = [], []
    for l, (name, mesh) in enumerate(zip(an.layer_names, an.meshes)):
        x, y, w, h = r["crops"][l]
        tmpl = layers[name][y:y + h, x:x + w, 3] >= 128
        rect = r["textures"][l][..., 3] >= 128
        rect_pd = _native.rectify(frame["frame_layers"][name], mesh.dense_map(r["deformed"][l]))[y:y + h, x:x + w, 3] >= 128
        ious.append((rect & tmpl).sum() / max(1, (rect | tmpl).sum()))
        ious_pd.append((rect_pd & tmpl).sum() / max(1, (rect_pd | tmpl).sum()))
    known = np.isfinite(frame["gt_joints"][:, 0])
    joint_err = np.linalg.norm(r["stylized_joints"][known] - frame["gt_joints"][known], axis=1)
    print("EPE P_d alone %.3f px, P_d + P_r %.3f px; IoU min P_d %.4f, P_d + P_r %.4f (mean %.4f -> %.4f); "
          "joints max %.3f px" % (pd_alone, pd_pr, min(ious_pd), min(ious), np.mean(ious_pd), np.mean(ious),
                                  joint_err.max()))
    assert pd_pr <= 1.0 and min(ious) >= 0.97 and joint_err.max() <= 2.0
    # The residual measurably helps the outline and, matching the texture inside the parts too, the
    # endpoint error (0.714 -> 0.064 px; from the outline alone it was 0.715 -> 0.755 px).
    assert pd_pr < 0.5 * pd_alone
    assert 1 - np.mean(ious) < 0.5 * (1 - np.mean(ious_pd))  # at least half the outline disagreement gone


def test_rectified_textures_and_fields_are_crops_of_each_layer(registered):
    an, layers, frame, r = registered
    for l, name in enumerate(an.layer_names):
        x, y, w, h = r["crops"][l]
        ys, xs = np.nonzero(layers[name][..., 3])
        assert x <= xs.min() and y <= ys.min() and x + w > xs.max() and y + h > ys.max()
        assert r["residuals"][l].shape == (h, w, 2) and r["textures"][l].shape == (h, w, 4)
        assert r["textures"][l].dtype == np.uint8


PEPPER = os.path.join(SHARED_DATA, "style", "pepper_puppet")


@pytest.mark.skipif(not os.path.isdir(PEPPER), reason="needs ../shared/data/style/pepper_puppet")
def test_pepper_artwork_with_the_residual():
    """Real painted parts (Pepper cut-outs on a 1024 canvas) deformed like the synthetic case: P_d then
    P_r (elastic.residual_batch on the P_d maps), scored against the known deformation."""
    parts, layers, bones, atts, prepared = sp.pepper_puppet(PEPPER)
    for seed in (3, 4):
        frame = sp.deform_frame(layers, bones, atts, seed=seed, max_shift=10.0)
        r = prepared.register_frame([frame["frame_layers"][p] for p in parts], frame["source_joints"])
        maps = [m.dense_map(v) for m, v in zip(prepared.meshes, r["deformed"])]
        res = _native.residual_batch([{"map": d, "template_mask": layers[p][..., 3], "frame_layer": frame["frame_layers"][p]}
                                      for d, p in zip(maps, parts)])
        errs_pd, errs = [], []
        for l, p in enumerate(parts):
            inside = layers[p][..., 3] >= 128
            x, y, w, h = res[l]["crop"]
            full = np.full(inside.shape + (2,), np.nan, np.float32)
            full[y:y + h, x:x + w] = res[l]["map"]
            errs.append(np.linalg.norm(full[inside] - frame["gt_maps"][p][inside], axis=1))
            errs_pd.append(np.linalg.norm(maps[l][inside] - frame["gt_maps"][p][inside], axis=1))
        epe_pd, epe = float(np.concatenate(errs_pd).mean()), float(np.concatenate(errs).mean())
        # S_p as the analysis forms it (attachments through P_d + P_r), against the true joints.
        puppet = {"joint_names": list(range(len(frame["gt_joints"]))),
                  "layers": [{"attachments": atts[p]} for p in parts]}
        joints = analysis.stylized_joints(puppet, prepared.meshes, r["deformed"], [x["map"] for x in res],
                                          [x["crop"] for x in res])
        known = np.isfinite(frame["gt_joints"][:, 0]) & np.isfinite(joints[:, 0])
        joint_err = np.linalg.norm(joints[known] - frame["gt_joints"][known], axis=1).max()
        print("pepper seed %d: EPE P_d alone %.3f px, P_d + P_r %.3f px, joints max %.2f px" % (seed, epe_pd, epe, joint_err))
        # The bars. Measured: seed 3 0.87 -> 0.55 px, joints 1.65 px; seed 4 0.48 -> 0.40 px, 1.14 px
        # (with the rigid skeleton start and rigid shape matching it was 1.13 -> 0.74 and 1.28 -> 1.22 px:
        # the flat arm slid along its axis; the per-layer affine start fixed that, docs/puppet.md).
        # Those joint figures came from one CPU's OpenCV kernels; with the portable build (OpenCV on its
        # baseline kernels, the same on every CPU) the joints are 1.53 px (seed 3) and 1.14 px (seed 4). The
        # seed-3 figure is chaotic in the input (the middle level's push never settles: a +-0.001 px change
        # of S_o spreads it over 1.41-2.37 px), docs/determinism.md.
        assert epe < epe_pd and epe <= 1.0 and joint_err <= 2.0


def _capsule(size, x0, x1, y, radius, stretch=1.0):
    """A flat-painted capsule from x0 to x1 (px) at height y, anti-aliased from its exact distance; with
    stretch, that capsule stretched along x about the middle of x0 and x1."""
    yy, xx = np.mgrid[0:size, 0:size] + 0.5
    xx = (x0 + x1) / 2 + (xx - (x0 + x1) / 2) / stretch
    d = np.hypot(xx - np.clip(xx, x0, x1), yy - y) - radius
    img = np.zeros((size, size, 4), np.uint8)
    img[..., :3] = (170, 90, 60)
    img[..., 3] = (np.clip(0.5 - d, 0, 1) * 255 + 0.5).astype(np.uint8)
    return img


def test_a_part_painted_past_where_p_d_reaches_is_matched_to_its_tips(tmp_path):
    """The frame's part is 8 % longer than P_d (here one push from the rigid pose) puts it: its tips lie
    5.4 px past the deformed template, beyond the lattice's 2 px margin. P_r sees them only if P_d's map
    reaches that far (analysis.PD_MAP_EXTEND_PX); the oracle is the exact stretch and the frame's own
    outline."""
    size, c, half, radius, k = 256, 128.0, 68.0, 14.0, 1.08
    template = _capsule(size, c - half, c + half, c, radius)
    frame = _capsule(size, c - half, c + half, c, radius, stretch=k)
    puppet = {"height": size, "width": size, "joint_names": ["a", "b"], "junctions": [],
              "layers": [{"name": "part", "rgba": template, "depth": 0, "follows": [],
                          "attachments": {"a": [c - half, c], "b": [c + half, c]}}]}
    pf.save_puppet(str(tmp_path), puppet)
    an = analysis.Analyzer(str(tmp_path), registration={"max_iterations": 1, "levels": 1, "affine_start": False})
    r = an.analyze_frame([frame], [None], np.array([[c - half, c], [c + half, c]]))
    ys, xs = np.nonzero(template[..., 3] >= 128)
    x, y, w, h = r["crops"][0]
    full = np.full((size, size, 2), np.nan, np.float32)
    full[y:y + h, x:x + w] = r["maps"][0]
    truth = np.stack([c + k * (xs + 0.5 - c), ys + 0.5], -1)
    ends = np.abs(xs + 0.5 - c) > half + radius - 3  # the last 3 px of each rounded end
    err = np.linalg.norm(full[ys, xs] - truth, axis=1)[ends]
    shown, painted = sp.render_map_alpha(template, full), frame[..., 3] >= 128
    iou = (shown & painted).sum() / (shown | painted).sum()
    print("ends EPE %.3f px, IoU %.4f" % (err.mean(), iou))
    # Measured 0.29 px, IoU 0.9975; with P_d's map ending at the lattice, 2.79 px and IoU 0.9763.
    assert iou >= 0.99 and err.mean() <= 0.6


def test_dense_maps_are_made_over_each_layers_crop_only(registered):
    """analyze_frame() builds P_d's dense map over the residual's crop alone, extended past the lattice:
    the same values as the full map, extended alike."""
    an, layers, frame, r = registered
    for l, mesh in enumerate(an.meshes):
        crop = an.map_crops[l]
        assert crop == r["crops"][l]
        x, y, w, h = crop
        for extend in (0.0, analysis.PD_MAP_EXTEND_PX):
            full = mesh.dense_map(r["deformed"][l], extend=extend)
            np.testing.assert_array_equal(mesh.dense_map(r["deformed"][l], crop=crop, extend=extend), full[y:y + h, x:x + w])
    with pytest.raises(ValueError, match=r"crop: \(1000, 0, 100, 10\) is empty or leaves the 1024 x 1024 canvas"):
        an.meshes[0].dense_map(r["deformed"][0], crop=(1000, 0, 100, 10))
    with pytest.raises(ValueError, match=r"extend: must be >= 0 pixels, got -1"):
        an.meshes[0].dense_map(r["deformed"][0], extend=-1)


def test_native_stages_read_frame_arrays_in_place_whatever_their_layout(registered):
    """register_frame and residual_batch read the frame layers without copying them: a
    non-contiguous array (here every layer a view into one wider buffer) gives the same result, and
    the caller's arrays are left untouched."""
    an, layers, frame, r = registered
    flat = [frame["frame_layers"][n] for n in an.layer_names]
    wide = np.zeros(flat[0].shape[:2] + (4 * len(flat) + 1,), np.uint8)
    views = []
    for l, img in enumerate(flat):
        wide[..., 4 * l + 1:4 * l + 5] = img
        views.append(wide[..., 4 * l + 1:4 * l + 5])
    assert not views[0].flags["C_CONTIGUOUS"]
    before = wide.copy()
    again = an.analyze_frame(views, [None] * len(views), frame["source_joints"])
    for l in range(len(flat)):
        np.testing.assert_array_equal(again["deformed"][l], r["deformed"][l])
        np.testing.assert_array_equal(again["textures"][l], r["textures"][l])
    np.testing.assert_array_equal(wide, before)


@pytest.fixture(scope="module")
def small_cache(tmp_path_factory):
    """A 256² synthetic puppet, one painted frame of it, analysed once into a cache."""
    tmp = tmp_path_factory.mktemp("cache_key")
    layers, joints = sp.make_synthetic_layers(256, 0)
    puppet = pc.create_puppet(list(layers.items()), joints, sp.layer_follows())
    pdir = str(tmp / "puppet")
    pf.save_puppet(pdir, puppet)
    attach = {l["name"]: {puppet["joint_names"].index(j): p for j, p in l["attachments"].items()}
              for l in puppet["layers"]}
    frame = sp.deform_frame(layers, sp.synthetic_bones(joints), attach, seed=2)
    os.makedirs(tmp / "exemplar" / "0000")
    for name, rgba in frame["frame_layers"].items():
        pf.write_rgba(str(tmp / "exemplar" / "0000" / (name + ".png")), rgba)
    source = np.where(np.isfinite(frame["source_joints"]), frame["source_joints"], joints)[None]
    exemplar, cache = str(tmp / "exemplar"), str(tmp / "cache")
    analysis.analyze(pdir, exemplar, source, cache, workers=1, analyzer=analysis.Analyzer(pdir))
    return pdir, exemplar, source, cache


def _changed(value):
    return (not value) if isinstance(value, bool) else value + 1 if isinstance(value, int) else value * 1.5 + 0.01


def test_every_registration_setting_is_in_the_cache_key(small_cache):
    pdir, exemplar, source, cache = small_cache
    assert analysis.is_up_to_date(pdir, exemplar, source, cache, analysis.Analyzer(pdir))
    fields = [k for k, v in vars(_native.RegistrationParams).items() if isinstance(v, property)]
    assert len(fields) >= 16 and "max_iterations" in fields and "affine_max_stretch" in fields
    stale = []
    for key in fields:
        an = analysis.Analyzer(pdir)
        setattr(an.params, key, _changed(getattr(an.params, key)))  # set on the object the analysis reads
        if analysis.is_up_to_date(pdir, exemplar, source, cache, an):
            stale.append(key)
    assert stale == [], "a changed registration setting left the cache 'up to date': %s" % stale
    assert not analysis.is_up_to_date(pdir, exemplar, source, cache, analysis.Analyzer(pdir, cell_size=7))


def test_a_changed_registration_setting_analyses_again(small_cache, tmp_path):
    import shutil
    pdir, exemplar, source, cache = small_cache
    mine = str(tmp_path / "cache")
    shutil.copytree(cache, mine)
    said = []
    an = analysis.Analyzer(pdir, registration={"max_iterations": 7})
    analysis.analyze(pdir, exemplar, source, mine, workers=1, analyzer=an, progress=lambda f, t="": said.append(t))
    assert said == ["analysed exemplar frame 0"]
    said.clear()
    analysis.analyze(pdir, exemplar, source, mine, workers=1, analyzer=an, progress=lambda f, t="": said.append(t))
    assert said == ["analysis up to date"]
