"""Elastic stage through the bindings: rectification, residual field P_r, composition, batch."""
import numpy as np
import pytest

from toonsynth import _native


def blob(size, shift=(0.0, 0.0), antialias=False):
    """A body with a limb and an eye; shift moves it by (dx, dy) px. Returns (mask uint8, labels uint8);
    antialias gives the mask as 4 x 4 supersampled coverage."""
    def regions(x, y):
        x = x - shift[0]
        y = y - shift[1]
        c = size / 2
        body = ((x - c) / (0.3 * size)) ** 2 + ((y - c) / (0.22 * size)) ** 2 < 1
        limb = (np.abs(y - c - 0.1 * size) < 0.05 * size) & (x > c) & (x < c + 0.42 * size)
        eye = ((x - c + 0.1 * size) / (0.06 * size)) ** 2 + ((y - c + 0.05 * size) / (0.04 * size)) ** 2 < 1
        return body | limb, eye
    y, x = np.mgrid[0:size, 0:size] + 0.5
    inside, eye = regions(x, y)
    if antialias:
        offsets = (np.arange(4) + 0.5) / 4 - 0.5
        cover = sum(regions(x + dx, y + dy)[0].astype(np.float32) for dx in offsets for dy in offsets) / 16
        return np.round(cover * 255).astype(np.uint8), eye.astype(np.uint8)
    return (inside * 255).astype(np.uint8), eye.astype(np.uint8)


def test_rectify_identity_is_exact():
    rng = np.random.default_rng(1)
    frame = rng.integers(0, 256, (31, 45, 4), dtype=np.uint8)
    out = _native.rectify(frame, _native.identity_map(31, 45))
    assert out.dtype == np.uint8 and np.array_equal(out, frame)
    crop = _native.rectify(frame, _native.identity_map(10, 12, 5, 7))
    assert np.array_equal(crop, frame[7:17, 5:17])


def test_rectify_nan_map_is_transparent():
    frame = np.full((8, 8, 4), 200, np.uint8)
    m = _native.identity_map(8, 8)
    m[2] = np.nan
    out = _native.rectify(frame, m)
    assert not out[2].any() and (out[3] == 200).all()


@pytest.mark.parametrize("antialias", [False, True])
def test_residual_recovers_a_translation(antialias):
    template, _ = blob(160, antialias=antialias)
    inside = template >= 128
    # template(x) = rectified(x + shift). Binary masks resolve a fractional shift only to about their
    # staircase; anti-aliased coverage gives the boundary to a fraction of a pixel.
    for shift, tolerance in [((-2.0, 1.0), 0.05), ((1.6, 2.2), 0.2 if antialias else 0.6)]:
        rectified, _ = blob(160, shift, antialias)
        u = _native.residual_field(template, rectified)
        assert u.shape == (160, 160, 2) and u.dtype == np.float32
        epe = np.linalg.norm(u[inside] - np.array(shift), axis=1).mean()
        assert epe < tolerance, (shift, epe)
        assert not u[:5].any()  # zero far outside the layer


def test_residual_of_identical_masks_is_zero_and_sublabels_are_accepted():
    template, eye = blob(120)
    u = _native.residual_field(template, template, _native.ResidualParams(), eye, eye)
    assert np.abs(u).max() < 0.1


def test_compose_with_zero_field_is_the_map():
    m = _native.identity_map(20, 30, 100, 50)
    assert np.array_equal(_native.compose(m, np.zeros_like(m)), m)


def test_bad_input_raises_value_error_naming_the_argument():
    frame = np.zeros((8, 8, 4), np.uint8)
    with pytest.raises(ValueError, match="map"):
        _native.rectify(frame, np.zeros((8, 8, 2), np.float64))
    with pytest.raises(ValueError, match="map"):
        _native.rectify(frame, np.zeros((8, 8), np.float32))
    mask = np.full((16, 16), 255, np.uint8)
    with pytest.raises(ValueError, match="template_mask: is empty"):
        _native.residual_field(np.zeros_like(mask), mask)
    with pytest.raises(ValueError, match="rectified_mask: size"):
        _native.residual_field(mask, np.full((16, 17), 255, np.uint8))
    with pytest.raises(ValueError, match="field"):
        _native.compose(_native.identity_map(16, 16), np.zeros((16, 15, 2), np.float32))


def layer(size, shift, offset):
    """A batch layer: template blob, frame layer = shifted blob placed at offset, D = pixel + offset."""
    template, eye = blob(size)
    rectified, r_eye = blob(size, shift)
    frame = np.zeros((size + 40, size + 40, 4), np.uint8)
    frame[offset[1]:offset[1] + size, offset[0]:offset[0] + size, :3] = (200, 120, 40)
    frame[offset[1]:offset[1] + size, offset[0]:offset[0] + size, 3] = rectified
    labels = np.zeros(frame.shape[:2], np.uint8)
    labels[offset[1]:offset[1] + size, offset[0]:offset[0] + size] = r_eye
    return {"map": _native.identity_map(size, size, *offset), "template_mask": template,
            "frame_layer": frame, "template_labels": eye, "frame_labels": labels}


def test_batch_returns_crops_and_reports_progress():
    layers = [layer(128, (1.5, 2.0), (10, 20)), layer(96, (-2.0, 1.0), (30, 5))]
    seen = []
    out = _native.residual_batch(layers, progress=seen.append)
    assert len(out) == 2 and seen and seen[-1] == 1.0
    for r, shift in zip(out, [(1.5, 2.0), (-2.0, 1.0)]):
        x, y, w, h = r["crop"]
        assert r["field"].shape == (h, w, 2) and r["map"].shape == (h, w, 2) and r["texture"].shape == (h, w, 4)
    x, y, w, h = out[0]["crop"]
    inside = layers[0]["template_mask"][y:y + h, x:x + w] > 0
    assert np.linalg.norm(out[0]["field"][inside] - np.array([1.5, 2.0]), axis=1).mean() < 0.3


def test_batch_errors_name_the_layer():
    layers = [layer(64, (1, 1), (0, 0)), layer(64, (1, 1), (0, 0))]
    del layers[1]["frame_layer"]
    with pytest.raises(ValueError, match=r"layers\[1\]: missing key 'frame_layer'"):
        _native.residual_batch(layers)
    layers[1] = layer(64, (1, 1), (0, 0))
    layers[1]["frame_layer"] = layers[1]["frame_layer"][..., :3].copy()
    with pytest.raises(ValueError, match=r"layers\[1\].frame_layer"):
        _native.residual_batch(layers)
    layers[1] = layer(64, (1, 1), (0, 0))
    del layers[1]["frame_labels"]
    with pytest.raises(ValueError, match=r"layers\[1\].frame_labels"):
        _native.residual_batch(layers)


def test_batch_cancel():
    flag = _native.CancelFlag()
    flag.set()
    with pytest.raises(_native.Cancelled):
        _native.residual_batch([layer(64, (1, 1), (0, 0))], cancel=flag)


def test_residual_follows_the_texture_where_the_outline_cannot_tell():
    """A textured disc turned 4 degrees about its centre: its outline is the same disc, so the outline
    alone says nothing of the turn; the interior texture gives it. Oracle: the rotation itself."""
    import cv2
    size, c = 128, 64.0
    y, x = np.mgrid[0:size, 0:size] + 0.5
    disc = (x - c) ** 2 + (y - c) ** 2 < (0.3 * size) ** 2
    lum = 0.5 + 0.4 * np.sin(2 * np.pi * x / 13) * np.sin(2 * np.pi * y / 11)
    template = np.zeros((size, size, 4), np.uint8)
    template[..., :3] = (lum * 255).astype(np.uint8)[..., None]
    template[..., 3] = disc * 255
    rot = cv2.getRotationMatrix2D((c - 0.5, c - 0.5), 4.0, 1.0)  # cv2's pixel centres are integers
    frame = cv2.warpAffine(template, rot, (size, size), flags=cv2.INTER_LINEAR)
    frame[..., 3] = template[..., 3]  # the same disc: a turned staircase would give the turn away
    truth = np.stack([rot[0, 0] * x + rot[0, 1] * y + rot[0, 2] + 0.5 * (1 - rot[0, 0] - rot[0, 1]),
                      rot[1, 0] * x + rot[1, 1] * y + rot[1, 2] + 0.5 * (1 - rot[1, 0] - rot[1, 1])], axis=-1)
    inside = (x - c) ** 2 + (y - c) ** 2 < (0.3 * size - 3) ** 2
    epe = {}
    for weight in (0.0, 0.25):
        p = _native.ResidualParams()
        p.texture_weight = weight
        r = _native.residual_batch([{"map": _native.identity_map(size, size), "template_mask": template[..., 3],
                                     "frame_layer": frame, "template_layer": template}], params=p)[0]
        bx, by, w, h = r["crop"]
        full = np.full((size, size, 2), np.nan, np.float32)
        full[by:by + h, bx:bx + w] = r["map"]
        epe[weight] = float(np.linalg.norm(full[inside] - truth[inside], axis=1).mean())
    print("turned disc: EPE outline only %.3f px, with the texture %.3f px" % (epe[0.0], epe[0.25]))
    assert epe[0.0] > 1.0  # the turn moves the disc's pixels 1.5 px on average: the outline does not see it
    assert epe[0.25] < 0.3


def test_hidden_frame_pixels_do_not_pull_the_residual_to_the_cut_line():
    """A layer the frame shows cut where a layer in front covers it (the artist paints only what shows),
    with P_d already right (identity map, frame = template minus the covered part): the pixels the front
    covers say nothing of the layer, so P_r stays at zero (oracle: the identity). Told nothing of them,
    the fit pulls the layer onto its cut line."""
    size, c = 160, 80.0
    y, x = np.mgrid[0:size, 0:size] + 0.5
    capsule = (np.abs(y - c) < 18) & (np.abs(x - c) < 55) | ((np.abs(x - c) - 55) ** 2 + (y - c) ** 2 < 18 ** 2)
    lum = 0.5 + 0.3 * np.sin(2 * np.pi * x / 17) * np.sin(2 * np.pi * y / 13)
    template = np.zeros((size, size, 4), np.uint8)
    template[..., :3] = (lum * 255).astype(np.uint8)[..., None]
    template[..., 3] = capsule * 255
    front = (x - (c + 45)) ** 2 + (y - c) ** 2 < 34 ** 2  # a disc in front over the right end
    frame = template.copy()
    frame[front] = 0
    hidden = (front * 255).astype(np.uint8)
    inside = capsule & ~front
    epe = {}
    for told in (False, True):
        layer = {"map": _native.identity_map(size, size), "template_mask": template[..., 3], "frame_layer": frame,
                 "template_layer": template}
        if told:
            layer["frame_hidden"] = hidden
        r = _native.residual_batch([layer])[0]
        bx, by, w, h = r["crop"]
        full = np.full((size, size, 2), np.nan, np.float32)
        full[by:by + h, bx:bx + w] = r["map"]
        e = np.linalg.norm(full - np.stack([x, y], -1), axis=-1)
        epe[told] = (float(e[capsule].mean()), float(e[inside].mean()))
    print("cut capsule, EPE all / seen pixels: hidden not told %.3f / %.3f px, told %.3f / %.3f px"
          % (*epe[False], *epe[True]))
    assert epe[False][0] > 1.0  # the covered end is pulled onto the cut line
    assert epe[True][0] < 0.05 and epe[True][1] < 0.05
