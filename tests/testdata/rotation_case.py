"""A cut-out character whose parts the target turns 30-60 degrees away from how they were painted, with the
known answer: the test and benchmark case of rectified synthesis (docs/synthesis.md, Rotation).

Each part is one layer pinned to two joints of its own, so the bone frame of the target skeleton is exactly
the part's rotation. Two painted frames, both nearly upright: frame A at the template pose, frame B with every
part turned 10 degrees; each is "painted afresh" (the template's art with a per-frame tint, wash and grain, so
the skeleton-only puppet, which shows the template's art, is not the answer). The target votes A 0.65, B 0.35
and turns part l by angles[l] about its centre; the known answer is the paint of the painted frame a part was
synthesized from (A, or B where the synthesis drew B's paint) carried by that rotation (cv2.warpAffine from the
painted pixels, one resampling, in premultiplied alpha, composited back to front): what the artist painted, where
the target puts it.
"""
import cv2
import numpy as np

from toonsynth import _native

PEPPER_LAYOUT = [  # part, file, centre (fraction of the canvas), mirrored, rotation of the target (degrees)
    ("hat", "hat", (0.50, 0.17), False, 30), ("torso", "torso", (0.50, 0.41), False, 45),
    ("skirt", "skirt", (0.50, 0.59), False, 30),
    ("upperarm_l", "upperarm", (0.32, 0.35), False, 60), ("upperarm_r", "upperarm", (0.68, 0.35), True, -60),
    ("arm_l", "arm", (0.24, 0.45), False, 45), ("arm_r", "arm", (0.76, 0.45), True, -45),
    ("leg_top_l", "leg_top", (0.45, 0.68), False, 30), ("leg_top_r", "leg_top", (0.55, 0.68), True, -30),
    ("leg_bottom_l", "leg_bottom", (0.45, 0.81), False, 45), ("leg_bottom_r", "leg_bottom", (0.55, 0.81), True, -60),
    ("boot_l", "boot", (0.44, 0.95), False, 60), ("boot_r", "boot", (0.56, 0.95), True, -45),
]
# Back to front.
PEPPER_DRAW_ORDER = ["arm_r", "upperarm_r", "leg_bottom_r", "leg_top_r", "boot_r", "leg_bottom_l", "leg_top_l",
                     "boot_l", "skirt", "torso", "upperarm_l", "arm_l", "hat"]
VOTE = (0.65, 0.35)
FRAME_B_TURN = 10.0


def pepper_parts(pepper_dir, size=1024):
    """The real Pepper cut-out parts (13: hat, torso, skirt, two each of upper arm, forearm, thigh, shin, boot)
    at 0.3 x their painted size per 1024 px of canvas: [(name, template RGBA canvas, centre, angle)]."""
    scale = 0.3 * size / 1024.0
    parts = []
    for name, file, (fx, fy), mirrored, angle in PEPPER_LAYOUT:
        img = _native.read_image("%s/pepper_%s.png" % (pepper_dir, file))
        img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        if mirrored:
            img = img[:, ::-1]
        parts.append((name, _place(img, size, (fx * size, fy * size)), (fx * size, fy * size), angle))
    return parts, list(PEPPER_DRAW_ORDER)


def procedural_parts(size=256, seed=0):
    """Three generated parts (no data files): a brown striped torso, a thin green dotted forearm across it, and a blue hatched
    leg, each a distinct palette, turned 30, 45 and 60 degrees. Same form as pepper_parts."""
    rng = np.random.default_rng(seed)
    h, w = size, size
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    grain = cv2.GaussianBlur(rng.normal(0, 1, (h, w)).astype(np.float32), (0, 0), 0.8)
    specs = [  # name, box (x0, y0, x1, y1) in fractions, pattern, base colour, angle
        ("torso", (0.30, 0.20, 0.62, 0.75), "stripes", (0.55, 0.30, 0.15), 45),
        ("forearm", (0.18, 0.42, 0.82, 0.50), "dots", (0.25, 0.85, 0.35), 30),
        ("leg", (0.62, 0.30, 0.80, 0.85), "hatch", (0.20, 0.35, 0.75), 60),
    ]
    parts = []
    for name, (x0, y0, x1, y1), pattern, colour, angle in specs:
        if pattern == "stripes":
            tex = 0.5 + 0.5 * np.sign(np.sin(xx * 2 * np.pi / 9.0))
        elif pattern == "dots":
            tex = ((np.mod(xx, 7) - 3) ** 2 + (np.mod(yy, 7) - 3) ** 2 < 5).astype(np.float32)
        else:
            tex = 0.5 + 0.5 * np.sign(np.sin((xx + yy) * 2 * np.pi / 8.0))
        shade = (0.55 + 0.45 * tex + 0.08 * grain)[..., None] * np.asarray(colour, np.float32)
        inside = (xx >= x0 * w) & (xx < x1 * w) & (yy >= y0 * h) & (yy < y1 * h)
        rgba = np.zeros((h, w, 4), np.uint8)
        rgba[..., :3] = np.clip(shade * 255 + 0.5, 0, 255).astype(np.uint8)
        rgba[..., 3] = inside * 255
        rgba[~inside] = 0
        parts.append((name, rgba, ((x0 + x1) * w / 2, (y0 + y1) * h / 2), angle))
    return parts, ["leg", "torso", "forearm"]


def _place(img, size, centre):
    canvas = np.zeros((size, size, 4), np.uint8)
    y0, x0 = int(round(centre[1] - img.shape[0] / 2)), int(round(centre[0] - img.shape[1] / 2))
    ys, xs = slice(max(0, y0), min(size, y0 + img.shape[0])), slice(max(0, x0), min(size, x0 + img.shape[1]))
    canvas[ys, xs] = img[ys.start - y0:ys.stop - y0, xs.start - x0:xs.stop - x0]
    return canvas


def fresh_paint(rgba, frame, layer):
    """The template's art painted again: a per-frame, per-part tint, a soft wash and a fine grain (deterministic)."""
    rng = np.random.default_rng(1000 * frame + layer + 1)
    h, w = rgba.shape[:2]
    tint = 1.0 + rng.uniform(-0.12, 0.12, 3)
    wash = cv2.GaussianBlur(rng.normal(0, 1, (h, w)).astype(np.float32), (0, 0), 12.0)
    wash *= 0.08 / max(1e-6, float(np.abs(wash).max()))
    grain = cv2.GaussianBlur(rng.normal(0, 0.08, (h, w)).astype(np.float32), (0, 0), 1.0)  # ~2 px paper grain
    rgb = rgba[..., :3].astype(np.float32) / 255.0 * tint + (wash + grain)[..., None]
    out = rgba.copy()
    out[..., :3] = np.clip(rgb * 255.0 + 0.5, 0, 255).astype(np.uint8)
    out[rgba[..., 3] == 0] = 0
    return out


def rotation_about(centre, degrees):
    """2 x 3 affine map turning points by `degrees` (counter-clockwise on screen, y down) about centre."""
    return cv2.getRotationMatrix2D((float(centre[0]), float(centre[1])), float(degrees), 1.0)


def _apply(affine, pts):
    pts = np.asarray(pts, np.float64)
    return pts @ affine[:, :2].T + affine[:, 2]


def warp_rgba(rgba, affine, size):
    """rgba moved by the affine map (pixel centres at +0.5), bilinear in premultiplied alpha; float32 straight."""
    f = rgba.astype(np.float32) / 255.0
    pre = np.concatenate([f[..., :3] * f[..., 3:], f[..., 3:]], axis=2)
    # warpAffine works on pixel indices (centres at 0): shift the centre convention by half a pixel.
    a = affine.copy()
    a[:, 2] += a[:, :2].sum(axis=1) * 0.5 - 0.5
    out = cv2.warpAffine(pre, a, (size, size), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    alpha = out[..., 3:]
    with np.errstate(invalid="ignore", divide="ignore"):
        rgb = np.where(alpha > 0, out[..., :3] / np.maximum(alpha, 1e-12), 0)
    return np.concatenate([np.clip(rgb, 0, 1), np.clip(alpha, 0, 1)], axis=2).astype(np.float32)


def composite(layers, order):
    """Straight float RGBA layers (dict name -> image) "over" back to front; returns (rgba, label index image)."""
    first = next(iter(layers.values()))
    pre = np.zeros(first.shape, np.float32)
    top = np.full(first.shape[:2], -1, np.int32)
    for name in order:
        img = layers[name]
        a = img[..., 3:]
        pre = np.concatenate([img[..., :3] * a, a], axis=2) + pre * (1 - a)
        top[img[..., 3] >= 0.5] = list(layers).index(name)
    alpha = pre[..., 3:]
    rgb = np.where(alpha > 0, pre[..., :3] / np.maximum(alpha, 1e-12), 0)
    return np.concatenate([rgb, alpha], axis=2), top


def build(parts, order, size):
    """The case from parts [(name, template RGBA, centre, angle)] and a back-to-front order of names.
    Returns a dict of everything the synthesis calls take and the known answer (see the module doc)."""
    names = [p[0] for p in parts]
    n = len(parts)
    pts, atts = [], []
    for k, (name, rgba, centre, angle) in enumerate(parts):
        ys, xs = np.nonzero(rgba[..., 3] >= 128)
        half = 0.35 * max(xs.max() - xs.min(), ys.max() - ys.min())
        horizontal = xs.max() - xs.min() >= ys.max() - ys.min()
        a = (centre[0] - half, centre[1]) if horizontal else (centre[0], centre[1] - half)
        b = (centre[0] + half, centre[1]) if horizontal else (centre[0], centre[1] + half)
        pts += [a, b]
        atts.append([(2 * k, a), (2 * k + 1, b)])
    template_joints = np.asarray(pts, np.float64)
    parents = [-1 if j % 2 == 0 else j - 1 for j in range(2 * n)]
    prepared = _native.PreparedPuppet(size, size, [
        {"name": name, "rgba": rgba, "attachments": [(j, x, y) for j, (x, y) in att]}
        for (name, rgba, _, _), att in zip(parts, atts)], joint_count=2 * n)
    meshes = prepared.meshes
    poser = _native.PuppetPoser(prepared, parents)  # its template skeleton: the attachment points above
    crops = [tuple(_native.layer_crop(np.ascontiguousarray(p[1][..., 3]), 16)) for p in parts]
    draw_order = [names.index(o) for o in order]

    painted, frames, deformed, joints = [], [], [], []
    for f, turn in enumerate((0.0, FRAME_B_TURN)):
        layers, dfm, jts = [], [], template_joints.copy()
        for k, (name, rgba, centre, _) in enumerate(parts):
            rot = rotation_about(centre, turn)
            paint = fresh_paint(rgba, f, k)
            layers.append(paint if turn == 0 else _to_u8(warp_rgba(paint, rot, size)))
            dfm.append(_apply(rot, meshes[k].rest))
            jts[2 * k:2 * k + 2] = _apply(rot, template_joints[2 * k:2 * k + 2])
        painted.append(_native.PaintedFrame(poser, layers, dfm, None, crops))
        frames.append(layers)
        deformed.append(dfm)
        joints.append(jts)

    target_joints = template_joints.copy()
    truth_layers = [{}, {}]  # per painted frame: its layers carried into the target
    for k, (name, rgba, centre, angle) in enumerate(parts):
        target_joints[2 * k:2 * k + 2] = _apply(rotation_about(centre, angle), template_joints[2 * k:2 * k + 2])
        for f, turn in enumerate((0.0, FRAME_B_TURN)):  # both turns are about the same centre: they compose
            truth_layers[f][name] = warp_rgba(frames[f][k], rotation_about(centre, angle - turn), size)
    truth, truth_top = composite(truth_layers[0], order)
    return {"names": names, "angles": [p[3] for p in parts], "size": size, "poser": poser, "crops": crops,
            "draw_order": draw_order, "order": list(order), "painted": painted, "frames": frames,
            "deformed": deformed, "joints": joints, "weights": list(VOTE), "target_joints": target_joints,
            "templates": [p[1] for p in parts], "truth": truth, "truth_top": truth_top, "truth_layers": truth_layers}


def answer(case, chosen=None):
    """The known answer when part l shows painted frame chosen[l]'s paint (None: frame A everywhere): (RGBA
    float32 straight, index of the top part per pixel)."""
    if chosen is None or not any(chosen):
        return case["truth"], case["truth_top"]
    return composite({n: case["truth_layers"][max(0, c)][n] for n, c in zip(case["names"], chosen)}, case["order"])


def vote_args(case):
    """The vote keywords target_guides and synthesize_rectified share."""
    n = len(case["names"])
    return dict(weights=case["weights"], source_joints=case["joints"],
                meshes=[[d[l] for d in case["deformed"]] for l in range(n)],
                residuals=[[np.zeros((c[3], c[2], 2), np.float32)] * len(case["weights"]) for c in case["crops"]],
                crops=case["crops"], painted=case["painted"], target_joints=case["target_joints"],
                size=(case["size"], case["size"]), draw_order=case["draw_order"])


def exemplar_frame(case, f):
    """Painted frame f as the per-frame synthesis sees it: composite RGBA uint8, G_seg, G_app (uint8 RGB)."""
    layers = [case["frames"][f][l] for l in case["draw_order"]]
    comp = _native.composite_layers(layers, [])
    labels = np.asarray(comp["labels"], np.int32).copy()
    fg = labels > 0
    labels[fg] = 1 + 16 * np.asarray(case["draw_order"], np.int32)[(labels[fg] - 1) // 16]
    return _to_u8(comp["rgba"]), _native.segmentation_guide(labels), _to_u8(_native.appearance_guide(comp["rgba"], labels, 5.0)[..., :3]), labels


def _to_u8(img):
    return (np.clip(img, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


# -- scores (numpy, independent of the synthesis) ---------------------------------------------------

def laplacian_energy(rgb, mask):
    grey = cv2.cvtColor(np.ascontiguousarray(rgb, np.float32), cv2.COLOR_RGB2GRAY)
    lap = cv2.Laplacian(grey, cv2.CV_32F, ksize=3)
    return float(np.mean(lap[mask] ** 2)) if mask.sum() >= 16 else float("nan")


def interior(mask, px=3):
    return cv2.erode(mask.astype(np.uint8), np.ones((2 * px + 1, 2 * px + 1), np.uint8)) > 0


def scores(case, image, chosen=None):
    """Per part: detail (Laplacian energy of the output inside the part, where it is on top in the answer,
    3 px in from its outline, over that of the painted part upright), colour error (mean |RGB| there,
    premultiplied, 0..1, against the answer); and over the whole character the colour error. `chosen`: per
    part the painted frame its paint came from (answer())."""
    img = image.astype(np.float32) / 255.0 if image.dtype == np.uint8 else image.astype(np.float32)
    truth, top = answer(case, chosen)
    out = {"parts": {}}
    pre = lambda x: x[..., :3] * x[..., 3:]
    err = np.abs(pre(img) - pre(truth)).mean(axis=2)
    for l, name in enumerate(case["names"]):
        region = interior(top == l)
        painted = case["frames"][0 if chosen is None else max(0, chosen[l])][l].astype(np.float32) / 255.0
        ref = laplacian_energy(painted[..., :3], interior(painted[..., 3] >= 0.5))
        out["parts"][name] = {"angle": case["angles"][l], "detail": laplacian_energy(img[..., :3], region) / ref,
                              "colour_error": float(err[region].mean()) if region.any() else float("nan")}
    fg = truth[..., 3] >= 0.5
    out["colour_error"] = float(err[fg].mean())
    return out
