"""Synthetic ground truth for the puppet stage: a layered puppet and frames deformed by known motion.

A frame deforms every layer by its own rigid motion (rotation about the layer's proximal joint up to
`max_angle` degrees, stretch along the bone up to `max_stretch`), chained like a skeleton so joined
layers stay joined, then by one smooth elastic warp E (|E(y) - y| <= `elastic_px`) shared by all
layers. The true template -> frame map of layer l is G_l(x) = E(M_l(x)); it is returned per pixel,
with the true stylized joints E(M(joint)), so registration can be scored exactly (bpy-free, numpy + cv2).
"""
import cv2
import numpy as np

from toonsynth.puppet_create import joint_index

# name, proximal joint, distal joint, capsule radius (as a fraction of the canvas), colour (RGB)
_LAYERS = [
    ("torso", "pelvis", "neck", 0.075, (200, 90, 60)),
    ("head", "neck", "head", 0.062, (230, 190, 150)),
    ("l_upper_arm", "l_shoulder", "l_elbow", 0.030, (70, 120, 200)),
    ("l_forearm", "l_elbow", "l_wrist", 0.026, (90, 160, 220)),
    ("r_upper_arm", "r_shoulder", "r_elbow", 0.030, (70, 200, 120)),
    ("r_forearm", "r_elbow", "r_wrist", 0.026, (90, 220, 160)),
    ("l_thigh", "l_hip", "l_knee", 0.040, (150, 80, 170)),
    ("l_shin", "l_knee", "l_ankle", 0.032, (180, 110, 200)),
    ("r_thigh", "r_hip", "r_knee", 0.040, (170, 150, 60)),
    ("r_shin", "r_knee", "r_ankle", 0.032, (200, 180, 90)),
]
# Template skeleton in canvas fractions (x right, y down): a figure standing with arms spread.
_TEMPLATE_JOINTS = {
    "pelvis": (0.50, 0.53), "spine": (0.50, 0.40), "neck": (0.50, 0.26), "head": (0.50, 0.13),
    "l_shoulder": (0.42, 0.28), "l_elbow": (0.33, 0.38), "l_wrist": (0.26, 0.49),
    "r_shoulder": (0.58, 0.28), "r_elbow": (0.67, 0.38), "r_wrist": (0.74, 0.49),
    "l_hip": (0.455, 0.55), "l_knee": (0.44, 0.72), "l_ankle": (0.435, 0.89), "l_toe": (0.40, 0.92),
    "r_hip": (0.545, 0.55), "r_knee": (0.56, 0.72), "r_ankle": (0.565, 0.89), "r_toe": (0.60, 0.92),
}
# Parent layer of each layer in the chain (its proximal joint moves with the parent's motion).
_LAYER_PARENT = {"head": "torso", "l_upper_arm": "torso", "r_upper_arm": "torso", "l_forearm": "l_upper_arm",
                 "r_forearm": "r_upper_arm", "l_thigh": "torso", "r_thigh": "torso", "l_shin": "l_thigh",
                 "r_shin": "r_thigh"}


def _smooth_noise(rng, h, w, scale):
    """Low-frequency noise in [0, 1]: bicubic upsampling of a coarse random grid."""
    coarse = rng.random((max(2, h // scale), max(2, w // scale))).astype(np.float32)
    return cv2.resize(coarse, (w, h), interpolation=cv2.INTER_CUBIC).clip(0, 1)


def _capsule_alpha(h, w, a, b, radius):
    """Anti-aliased capsule (all points within `radius` of segment ab), float32 in [0, 1]."""
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64) + 0.5
    ab = np.subtract(b, a)
    t = np.clip(((xs - a[0]) * ab[0] + (ys - a[1]) * ab[1]) / max(ab @ ab, 1e-9), 0, 1)
    dist = np.hypot(xs - a[0] - t * ab[0], ys - a[1] - t * ab[1])
    return np.clip(radius - dist + 0.5, 0, 1).astype(np.float32)


def template_skeleton(size):
    """(18, 2) template joint positions of the synthetic figure on a size x size canvas."""
    joints = np.zeros((18, 2))
    for name, (fx, fy) in _TEMPLATE_JOINTS.items():
        joints[joint_index(name)] = (fx * size, fy * size)
    return joints


def make_synthetic_layers(size=1024, seed=0, flat=()):
    """Ten textured capsule layers (dict name -> (H, W, 4) uint8, back to front) and their skeleton.
    Layers named in `flat` are painted in one colour (nothing inside them to match, only the outline)."""
    rng = np.random.default_rng(seed)
    joints = template_skeleton(size)
    layers = {}
    for name, j0, j1, radius, colour in _LAYERS:
        alpha = _capsule_alpha(size, size, joints[joint_index(j0)], joints[joint_index(j1)], radius * size)
        # Interior texture (stripes + blotches) so the block matching sees more than the outline.
        tex = _smooth_noise(rng, size, size, 24)
        ys, xs = np.mgrid[0:size, 0:size]
        stripes = 0.5 + 0.5 * np.sin((xs * rng.uniform(0.05, 0.12) + ys * rng.uniform(0.05, 0.12)))
        shade = (0.55 + 0.3 * tex + 0.15 * stripes)[..., None]
        rgb = np.clip(np.asarray(colour, np.float32)[None, None, :] * shade, 0, 255)
        rgba = np.zeros((size, size, 4), np.uint8)
        rgba[..., :3] = np.asarray(colour, np.uint8) if name in flat else rgb.astype(np.uint8)
        rgba[..., 3] = np.round(alpha * 255).astype(np.uint8)
        rgba[alpha == 0, :3] = 0
        layers[name] = rgba
    return layers, joints


def layer_follows():
    """Joints each synthetic layer follows (proximal, distal; the torso also follows the spine)."""
    follows = {name: [j0, j1] for name, j0, j1, _, _ in _LAYERS}
    follows["torso"] = ["pelvis", "spine", "neck"]
    return follows


class ElasticWarp:
    """E(y) = y + w(y): a sum of random low-frequency sinusoids scaled so max |w| ~= amplitude."""

    def __init__(self, size, amplitude, rng, waves=4):
        self.k = rng.uniform(0.5, 2.0, (2, waves, 2)) * (2 * np.pi / size) * rng.choice([-1, 1], (2, waves, 2))
        self.phase = rng.uniform(0, 2 * np.pi, (2, waves))
        self.weight = rng.uniform(0.5, 1.0, (2, waves))
        ys, xs = np.mgrid[0:size:8, 0:size:8].astype(np.float64)
        peak = np.max(np.hypot(*self._raw(np.stack([xs, ys], -1))))
        self.scale = amplitude / max(peak, 1e-9)

    def _raw(self, p):
        out = []
        for c in range(2):
            arg = p[..., None, 0] * self.k[c, :, 0] + p[..., None, 1] * self.k[c, :, 1] + self.phase[c]
            out.append((self.weight[c] * np.sin(arg)).sum(-1))
        return out

    def offset(self, p):
        wx, wy = self._raw(p)
        return np.stack([wx, wy], -1) * self.scale

    def apply(self, p):
        return p + self.offset(p)

    def invert(self, y, iterations=8):
        z = y.copy()
        for _ in range(iterations):  # fixed point z = y - w(z); converges since |dw| << 1
            z = y - self.offset(z)
        return z


def synthetic_bones(joints):
    """Bones of the synthetic figure: layer -> (proximal point, distal point, parent layer or None)."""
    return {name: (joints[joint_index(j0)], joints[joint_index(j1)], _LAYER_PARENT.get(name))
            for name, j0, j1, _, _ in _LAYERS}


def _rigid_motions(bones, rng, max_angle, max_stretch, max_shift, gaps=None):
    """Per layer a 2x3 affine M_l: rotation about its proximal point, stretch along the bone; a layer
    with a parent keeps its proximal point where the parent's motion takes it (joined layers stay joined)
    plus gaps[name] (px), when given: the artist moved the part away from its parent."""
    motions = {}
    pending = dict(bones)
    while pending:
        for name, (a, b, parent) in list(pending.items()):
            if parent is not None and parent not in motions:
                continue
            a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
            axis = (b - a) / np.linalg.norm(b - a)
            theta = np.radians(rng.uniform(-max_angle, max_angle))
            k = 1 + rng.uniform(-max_stretch, max_stretch)
            rot = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
            lin = rot @ (np.eye(2) + (k - 1) * np.outer(axis, axis))
            if parent is not None:
                a_new = motions[parent][:, :2] @ a + motions[parent][:, 2]
                if gaps is not None:
                    a_new = a_new + gaps.get(name, 0.0)
            else:
                a_new = a + rng.uniform(-max_shift, max_shift, 2)
            motions[name] = np.hstack([lin, (a_new - lin @ a)[:, None]])
            del pending[name]
    return motions


def pixel_centres(h, w):
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64) + 0.5
    return np.stack([xs, ys], -1)


def remap_straight_rgba(rgba, src):
    """Straight-alpha uint8 RGBA sampled at src (H, W, 2 array coordinates of rgba), bilinear on premultiplied
    colour (no dark fringe at the outline), transparent outside."""
    premul = rgba.astype(np.float32) / 255.0
    premul[..., :3] *= premul[..., 3:4]
    out = cv2.remap(premul, src[..., 0].astype(np.float32), src[..., 1].astype(np.float32), cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    a = out[..., 3:4]
    rgb = np.where(a > 1e-6, out[..., :3] / np.maximum(a, 1e-6), 0)
    return np.round(np.concatenate([rgb, a], -1).clip(0, 1) * 255).astype(np.uint8)


def warp_layer(rgba, motion, warp, unwarped=None):
    """Frame image of a layer under G(x) = E(M x), and G at every template pixel centre (H, W, 2).

    unwarped: E^-1 at every frame pixel centre, when the caller already has it (it is per frame)."""
    h, w = rgba.shape[:2]
    centres = pixel_centres(h, w)
    z = warp.invert(centres) if unwarped is None else unwarped
    lin_inv = np.linalg.inv(motion[:, :2])
    src = (z - motion[:, 2]) @ lin_inv.T - 0.5  # template array coordinates of each frame pixel
    frame = remap_straight_rgba(rgba, src)
    gt = warp.apply(centres @ motion[:, :2].T + motion[:, 2])
    return frame, gt.astype(np.float32)


def deform_frame(layers, bones, attachments, seed, max_angle=30.0, max_stretch=0.10, elastic_px=5.0,
                 skeleton_noise=8.0, max_shift=20.0, joint_count=18):
    """One ground-truth frame of a layered puppet.

    layers: name -> RGBA (square canvas); bones: name -> (proximal, distal, parent layer or None), see
    synthetic_bones; attachments: name -> {joint index: template point}.
    Returns dict: frame_layers (name -> RGBA), gt_maps (name -> (H, W, 2) float32 G_l), gt_joints
    ((J, 2) true S_p, NaN for joints no layer follows) and source_joints (S_o: the rigidly moved joints,
    not warped, plus uniform noise of +-skeleton_noise px, as an unstylized mocap skeleton would be).
    """
    rng = np.random.default_rng(seed)
    size = next(iter(layers.values())).shape[0]
    motions = _rigid_motions(bones, rng, max_angle, max_stretch, max_shift)
    warp = ElasticWarp(size, elastic_px, rng)
    unwarped = warp.invert(pixel_centres(size, size))
    frame_layers, gt_maps = {}, {}
    for name, rgba in layers.items():
        frame_layers[name], gt_maps[name] = warp_layer(rgba, motions[name], warp, unwarped)
    moved_sum, count = np.zeros((joint_count, 2)), np.zeros(joint_count)
    for name, atts in attachments.items():
        for j, p in atts.items():
            moved_sum[j] += motions[name][:, :2] @ np.asarray(p, np.float64) + motions[name][:, 2]
            count[j] += 1
    with np.errstate(invalid="ignore", divide="ignore"):
        moved = moved_sum / count[:, None]
    gt_joints = warp.apply(moved)
    source = moved + rng.uniform(-skeleton_noise, skeleton_noise, moved.shape)
    return {"frame_layers": frame_layers, "gt_maps": gt_maps, "gt_joints": gt_joints, "source_joints": source}


def score_registration(prepared, layers, frame, deformed):
    """Mean endpoint error over layer pixels (alpha >= 0.5) of P_d against the truth, per-layer IoU of
    the forward-rendered template vs the frame layer, and per-joint S_p error. Returns a dict."""
    names = prepared.layer_names
    errors, ious, epe = [], [], {}
    for l, (name, mesh) in enumerate(zip(names, prepared.meshes)):
        inside = layers[name][..., 3] >= 128
        d = mesh.dense_map(deformed[l])
        e = np.linalg.norm(d[inside] - frame["gt_maps"][name][inside], axis=1)
        errors.append(e)
        epe[name] = float(e.mean())
        h, w = frame["frame_layers"][name].shape[:2]
        rendered = mesh.render(layers[name], deformed[l], h, w)[..., 3] >= 0.5
        truth = frame["frame_layers"][name][..., 3] >= 128
        ious.append(float((rendered & truth).sum() / max(1, (rendered | truth).sum())))
    sj = prepared.stylized_joints(deformed)
    known = np.isfinite(frame["gt_joints"][:, 0])
    return {"epe": float(np.concatenate(errors).mean()), "layer_epe": epe, "iou": dict(zip(names, ious)),
            "joint_error": np.linalg.norm(sj[known] - frame["gt_joints"][known], axis=1)}


def principal_bone(rgba, extent=0.35):
    """Two points on a layer's principal axis, +-extent of its length around its centroid (for
    layers with no skeleton, e.g. loose artwork parts)."""
    ys, xs = np.nonzero(rgba[..., 3] >= 128)
    pts = np.stack([xs, ys], -1) + 0.5
    c = pts.mean(0)
    evals, evecs = np.linalg.eigh(np.cov((pts - c).T))
    axis = evecs[:, np.argmax(evals)]
    proj = (pts - c) @ axis
    half = extent * (proj.max() - proj.min())
    return c - half * axis, c + half * axis


PEPPER_PARTS = ["torso", "upperarm", "arm", "leg_top", "leg_bottom", "boot", "skirt", "hat"]


def pepper_puppet(pepper_dir, size=1024):
    """The real Pepper cut-out parts (one layer each, laid out on a 3 x 3 grid of a size x size canvas),
    each pinned to two points on its principal axis. Returns (parts, layers, bones, attachments,
    PreparedPuppet) in the form deform_frame and score_registration take."""
    from toonsynth import _native
    cell = size // 3
    layers, bones, atts = {}, {}, {}
    for k, part in enumerate(PEPPER_PARTS):
        img = _native.read_image(f"{pepper_dir}/pepper_{part}.png")
        s = 0.62 * cell / max(img.shape[:2])
        img = cv2.resize(img, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
        canvas = np.zeros((size, size, 4), np.uint8)
        cx, cy = (k % 3) * cell + cell // 2, (k // 3) * cell + cell // 2
        y0, x0 = cy - img.shape[0] // 2, cx - img.shape[1] // 2
        canvas[y0:y0 + img.shape[0], x0:x0 + img.shape[1]] = img
        layers[part] = canvas
        a, b = principal_bone(canvas)
        bones[part] = (a, b, None)
        atts[part] = {2 * k: tuple(a), 2 * k + 1: tuple(b)}
    prepared = _native.PreparedPuppet(size, size, [
        {"name": p, "rgba": layers[p], "attachments": [(j, x, y) for j, (x, y) in atts[p].items()]}
        for p in PEPPER_PARTS])
    return list(PEPPER_PARTS), layers, bones, atts, prepared


class LayerWarp:
    """A smooth elastic warp of one layer in template space, x -> x + w(x), on the scale of the layer
    itself: a bend across the bone (anchor -> tip) that varies along it (0.25-0.75 waves over the layer:
    a limb bent into a C or an S) plus a quarter as much of a free 2D warp; max |w| ~= amplitude over
    the layer, w = 0 at `anchor` (the proximal joint: a bent limb stays on its joint)."""

    def __init__(self, rgba, amplitude, rng, anchor, tip, waves=4):
        ys, xs = np.nonzero(rgba[..., 3])
        self.origin = np.array([xs.min(), ys.min()], np.float64)
        extent = float(max(xs.max() - xs.min(), ys.max() - ys.min(), 8))
        self.k = rng.uniform(0.25, 0.75, (2, waves, 2)) * (2 * np.pi / extent) * rng.choice([-1, 1], (2, waves, 2))
        self.phase = rng.uniform(0, 2 * np.pi, (2, waves))
        self.weight = rng.uniform(0.5, 1.0, (2, waves))
        self.bend_k = rng.uniform(0.25, 0.75, waves) * (2 * np.pi / extent)
        self.bend_phase = rng.uniform(0, 2 * np.pi, waves)
        self.bend_weight = rng.uniform(0.5, 1.0, waves) * rng.choice([-1, 1], waves)
        self.anchor = np.asarray(anchor, np.float64)
        axis = np.asarray(tip, np.float64) - self.anchor
        self.axis = axis / max(np.linalg.norm(axis), 1e-9)
        self.scale = 1.0
        self.at_anchor = np.zeros(2)
        self.at_anchor = self._unscaled(self.anchor)
        pts = np.stack([xs[::7], ys[::7]], -1) + 0.5
        self.scale = amplitude / max(np.max(np.linalg.norm(self.offset(pts), axis=-1)), 1e-9)

    _raw = ElasticWarp._raw

    def _unscaled(self, p):
        p = np.asarray(p, np.float64)
        wx, wy = self._raw(p - self.origin)
        s = (p - self.anchor) @ self.axis
        bend = (self.bend_weight * np.sin(s[..., None] * self.bend_k + self.bend_phase)).sum(-1)
        normal = np.array([-self.axis[1], self.axis[0]])
        return bend[..., None] * normal + 0.25 * np.stack([wx, wy], -1)

    def offset(self, p):
        return (self._unscaled(p) - self.at_anchor) * self.scale

    def apply(self, p):
        return p + self.offset(p)

    def invert(self, y, iterations=30):
        z = y.copy()
        for _ in range(iterations):  # fixed point z = y - w(z); |dw| < 1 at these wavelengths
            z = y - self.offset(z)
        return z


def _uncovered(frame_layers):
    """Per layer the frame pixels that no layer in front of it (dict order = back to front) covers."""
    names = list(frame_layers)
    out, cover = {}, np.zeros(next(iter(frame_layers.values())).shape[:2], bool)
    for name in reversed(names):
        out[name] = ~cover
        cover = cover | (frame_layers[name][..., 3] >= 128)
    return {n: out[n] for n in names}


def hard_frame(layers, bones, attachments, seed, elastic_px=5.0, skeleton_noise=8.0, gap_px=24.0, hidden=True,
               max_angle=30.0, max_stretch=0.10, max_shift=20.0, joint_count=18, gap_share=0.5):
    """One ground-truth frame made to look like what artists paint (the hard generator): per-layer rigid
    motion as deform_frame, but every child part moved `gap_px` away from its parent in a random direction
    (a `gap_share` of them; joints drawn apart), an elastic warp per layer on the scale of the layer (C/S bends of
    up to `elastic_px`), S_o off by up to `skeleton_noise` px, and with `hidden` each layer cut where the
    layers in front cover it. The true map of layer l is G_l(x) = M_l(E_l(x)) (gt_maps: over the layer's box,
    NaN elsewhere).

    Returns deform_frame's dict plus gaps (name -> the 2-vector a part was moved off its parent), whole_layers (the frame layers before hiding), gt_attachments:
    name -> {joint: true frame position of that layer's attachment}, visible: name -> template pixels (alpha >= 0.5) that still show in the frame,
    and uncovered: name -> the frame pixels no layer in front covers (where the layer could show; all of them
    without `hidden`)."""
    rng = np.random.default_rng(seed)
    side = np.random.default_rng([seed, 15])  # gaps and warps: their own stream
    size = next(iter(layers.values())).shape[0]
    gaps = {}
    for name, (_, _, parent) in bones.items():
        if parent is not None and side.random() < gap_share:
            phi = side.uniform(0, 2 * np.pi)
            gaps[name] = gap_px * np.array([np.cos(phi), np.sin(phi)])
    motions = _rigid_motions(bones, rng, max_angle, max_stretch, max_shift, gaps)
    centres = pixel_centres(size, size)
    frame_layers, gt_maps, warps = {}, {}, {}
    for name, rgba in layers.items():
        m = motions[name]
        warp = LayerWarp(rgba, elastic_px, side, anchor=bones[name][0], tip=bones[name][1])
        warps[name] = warp
        # The layer's box in the template, and where it lands in the frame (+ the warp's reach): only
        # those frame pixels are pulled back (the fixed point costs 30 warp evaluations per pixel).
        ys, xs = np.nonzero(rgba[..., 3])
        pad = 2 + 2 * elastic_px
        corners = np.array([[xs.min() - pad, ys.min() - pad], [xs.max() + 1 + pad, ys.min() - pad],
                            [xs.min() - pad, ys.max() + 1 + pad], [xs.max() + 1 + pad, ys.max() + 1 + pad]], np.float64)
        landed = corners @ m[:, :2].T + m[:, 2]
        x0, y0 = np.clip(np.floor(landed.min(0)).astype(int) - 2, 0, size)
        x1, y1 = np.clip(np.ceil(landed.max(0)).astype(int) + 2, 0, size)
        frame = np.zeros((size, size, 4), np.uint8)
        if x1 > x0 and y1 > y0:
            z = (centres[y0:y1, x0:x1] - m[:, 2]) @ np.linalg.inv(m[:, :2]).T  # M^-1 of each frame pixel
            src = warp.invert(z) - 0.5
            frame[y0:y1, x0:x1] = remap_straight_rgba(rgba, src)
        frame_layers[name] = frame
        gt = np.full((size, size, 2), np.nan, np.float32)  # the true map over the layer's box
        bx0, by0 = max(0, xs.min() - 2), max(0, ys.min() - 2)
        bx1, by1 = min(size, xs.max() + 3), min(size, ys.max() + 3)
        gt[by0:by1, bx0:bx1] = warp.apply(centres[by0:by1, bx0:bx1]) @ m[:, :2].T + m[:, 2]
        gt_maps[name] = gt
    if hidden:  # the artist paints only what shows: a part behind the torso is cut where the torso is
        uncovered = _uncovered(frame_layers)
        shown = {n: np.where(uncovered[n][..., None], rgba, 0).astype(np.uint8) for n, rgba in frame_layers.items()}
    else:
        uncovered, shown = {n: np.ones((size, size), bool) for n in frame_layers}, frame_layers
    visible = {}
    for name, rgba in layers.items():
        g = gt_maps[name] - 0.5
        g = np.nan_to_num(g, nan=-10.0)
        seen = cv2.remap((shown[name][..., 3] >= 128).astype(np.float32), g[..., 0], g[..., 1], cv2.INTER_NEAREST,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        visible[name] = (rgba[..., 3] >= 128) & (seen > 0.5)
    gt_att, moved_sum, count = {}, np.zeros((joint_count, 2)), np.zeros(joint_count)
    for name, atts in attachments.items():
        m = motions[name]
        gt_att[name] = {}
        for j, p in atts.items():
            q = warps[name].apply(np.asarray(p, np.float64)) @ m[:, :2].T + m[:, 2]
            gt_att[name][j] = q
            moved_sum[j] += m[:, :2] @ np.asarray(p, np.float64) + m[:, 2]
            count[j] += 1
    with np.errstate(invalid="ignore", divide="ignore"):
        moved = moved_sum / count[:, None]
    gt_joints = np.full((joint_count, 2), np.nan)
    for j in range(joint_count):
        pts = [gt_att[n][j] for n in gt_att if j in gt_att[n]]
        if pts:
            gt_joints[j] = np.mean(pts, 0)
    source = moved + rng.uniform(-skeleton_noise, skeleton_noise, moved.shape)
    return {"frame_layers": shown, "whole_layers": frame_layers, "gt_maps": gt_maps, "gt_joints": gt_joints,
            "source_joints": source, "gt_attachments": gt_att, "visible": visible, "uncovered": uncovered, "gaps": gaps}


FLAT_PARTS = ("l_thigh", "r_thigh", "l_forearm", "r_forearm")  # painted in one colour in hard_figure


def hard_figure(size):
    """The synthetic figure for hard_frame, thighs and forearms flat: (layers, bones, attachments, puppet)
    with the puppet as create_puppet makes it (its automatic junctions included)."""
    from toonsynth import puppet_create
    layers, joints = make_synthetic_layers(size, 0, flat=FLAT_PARTS)
    puppet = puppet_create.create_puppet(list(layers.items()), joints, layer_follows())
    atts = {l["name"]: {puppet["joint_names"].index(j): p for j, p in l["attachments"].items()} for l in puppet["layers"]}
    return layers, synthetic_bones(joints), atts, puppet


def hard_pepper(pepper_dir, size):
    """The real Pepper parts (pepper_puppet) for hard_frame: (layers, bones, attachments, puppet), the
    puppet a puppet-file dict (two joints per part, no junctions, the first part furthest back)."""
    parts, layers, bones, atts, _ = pepper_puppet(pepper_dir, size)
    puppet = {"height": size, "width": size, "joint_names": [str(n) for n in range(2 * len(parts))],
              "layers": [{"name": p, "rgba": layers[p], "depth": len(parts) - 1 - k, "follows": [],
                          "attachments": {str(j): list(pt) for j, pt in atts[p].items()}} for k, p in enumerate(parts)],
              "junctions": []}
    return layers, bones, atts, puppet


def score_analysis(layers, frame, result, meshes, names):
    """An analysis of a hard_frame (Analyzer.analyze_frame's dict) against its truth. Per layer: EPE of
    P_d + P_r (epe) and of P_d alone (epe_pd), arrays over the layer's pixels, and of P_d + P_r over the
    pixels the frame shows (epe_seen); IoU against the whole true layer of P_d forward-rendered (iou_pd, the
    lattice renderer) and of P_d + P_r (iou, render_map_alpha), and that IoU over the frame pixels no layer
    in front covers (iou_uncovered: where the frame can show the layer's outline); the full maps
    (canvas-sized); and joint_errors, S_p against the true joints."""
    size = next(iter(layers.values())).shape[0]
    out = {"epe": {}, "epe_pd": {}, "epe_seen": {}, "iou": {}, "iou_pd": {}, "iou_uncovered": {}, "maps": {}}
    for l, n in enumerate(names):
        x, y, w, h = result["crops"][l]
        full = np.full((size, size, 2), np.nan, np.float32)
        full[y:y + h, x:x + w] = result["maps"][l]
        out["maps"][n] = full
        out["epe"][n] = map_errors(layers, frame, n, full)
        out["epe_seen"][n] = out["epe"][n][frame["visible"][n][layers[n][..., 3] >= 128]]
        out["epe_pd"][n] = map_errors(layers, frame, n, meshes[l].dense_map(result["deformed"][l]))
        truth = frame["whole_layers"][n][..., 3] >= 128
        rendered = render_map_alpha(layers[n], full)
        for key, r in (("iou_pd", meshes[l].render(layers[n], result["deformed"][l], size, size)[..., 3] >= 0.5),
                       ("iou", rendered)):
            out[key][n] = (r & truth).sum() / max(1, (r | truth).sum())
        uncovered = frame["uncovered"][n]
        either = ((rendered | truth) & uncovered).sum()  # 0: the layer is hidden whole and none is drawn there
        out["iou_uncovered"][n] = (rendered & truth & uncovered).sum() / either if either else 1.0
    known = np.isfinite(frame["gt_joints"][:, 0])
    out["joint_errors"] = np.linalg.norm(np.asarray(result["stylized_joints"])[known] - frame["gt_joints"][known], axis=1)
    return out


def _homogeneous(mask):
    """The pixel centres of a mask's pixels as rows [x, y, 1]."""
    ys, xs = np.nonzero(mask)
    return np.stack([xs + 0.5, ys + 0.5, np.ones(len(xs))], -1)


def _affine_fit(layers, name, full_map):
    """The least-squares affine map (3 x 2: [x, y, 1] @ coef) of the layer's pixels (alpha >= 0.5) onto
    where full_map takes them."""
    inside = layers[name][..., 3] >= 128
    coef, *_ = np.linalg.lstsq(_homogeneous(inside), full_map[inside].astype(np.float64), rcond=None)
    return coef


def best_affine_map(layers, frame, name):
    """The oracle's reference map of one layer: the least-squares affine map of the template pixels
    (alpha >= 0.5) onto their true positions (no elastic recovery at all), over the true map's box (NaN
    elsewhere)."""
    coef = _affine_fit(layers, name, frame["gt_maps"][name])
    out = np.full(frame["gt_maps"][name].shape, np.nan)
    box = np.isfinite(frame["gt_maps"][name]).all(-1)
    out[box] = _homogeneous(box) @ coef
    return out


def best_affine_epe(layers, frame, names):
    """best_affine_map's endpoint errors per layer: name -> errors over the layer's pixels."""
    out = {}
    for name in names:
        inside = layers[name][..., 3] >= 128
        out[name] = np.linalg.norm(best_affine_map(layers, frame, name)[inside] - frame["gt_maps"][name][inside], axis=1)
    return out


def slid_along_bone(layers, name, bone, full_map, amount):
    """A template -> frame map with the layer's middle slid `amount` px along its bone (a, b) as the map
    turns it, nothing at the layer's two ends (a half sine along the bone): a move the paint of a flat
    part shows only at its outline's ends and bends."""
    inside = layers[name][..., 3] >= 128
    a, b = (np.asarray(p, np.float64) for p in bone[:2])
    axis = (b - a) / np.linalg.norm(b - a)
    ys, xs = np.nonzero(inside)
    s = (np.stack([xs + 0.5, ys + 0.5], -1) - a) @ axis
    lo, hi = s.min(), s.max()
    along = _affine_fit(layers, name, full_map)[:2].T @ axis  # the bone as the map turns it
    along /= np.linalg.norm(along)
    h, w = full_map.shape[:2]
    grid = pixel_centres(h, w)
    share = np.clip(((grid - a) @ axis - lo) / (hi - lo), 0, 1)
    return full_map + (amount * np.sin(np.pi * share))[..., None] * along


def render_map_alpha(rgba, full_map, supersample=4):
    """A layer forward-rendered through a dense template -> frame map (H, W, 2, NaN = not reached): the
    frame pixels (a boolean mask of the canvas) whose square is at least half covered by the template
    layer's inside (alpha >= 0.5), the layer and the map sampled bilinearly supersample² times per template
    pixel and each sample dropped into the frame pixel it lands in (an independent renderer, for IoU)."""
    h, w = rgba.shape[:2]
    ok = np.isfinite(full_map).all(-1)
    ys, xs = np.nonzero(ok)
    out = np.zeros((h, w), bool)
    if len(ys) == 0:
        return out
    y0, y1, x0, x1 = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
    m = np.where(ok[y0:y1, x0:x1, None], full_map[y0:y1, x0:x1], np.nan).astype(np.float32)
    a = rgba[y0:y1, x0:x1, 3].astype(np.float32) / 255.0
    s = supersample
    size = ((x1 - x0) * s, (y1 - y0) * s)
    mu = cv2.resize(m, size, interpolation=cv2.INTER_LINEAR)  # sub-sample centres: (k + 0.5) / s - 0.5
    au = cv2.resize(a, size, interpolation=cv2.INTER_LINEAR) >= 0.5
    keep = np.isfinite(mu).all(-1)
    px = np.floor(mu[keep]).astype(np.int64)
    inb = (px[:, 0] >= 0) & (px[:, 0] < w) & (px[:, 1] >= 0) & (px[:, 1] < h)
    idx = px[inb, 1] * w + px[inb, 0]
    hits = np.bincount(idx, weights=au[keep][inb].astype(np.float64), minlength=h * w)
    count = np.bincount(idx, minlength=h * w)
    return (hits >= 0.5 * np.maximum(count, 1)).reshape(h, w) & (count.reshape(h, w) > 0)


def frame_disagreement(layers, frame, name, full_map):
    """How many frame pixels that no layer in front covers a template -> frame map renders
    (render_map_alpha) differently from the frame's own layer: the part of a map the frame can check.
    The true map's count is the renderer's floor; a map whose count is as low explains the frame as well."""
    rendered = render_map_alpha(layers[name], full_map)
    return int((frame["uncovered"][name] & (rendered ^ (frame["frame_layers"][name][..., 3] >= 128))).sum())


def map_errors(layers, frame, name, full_map):
    """Endpoint errors of a template -> frame map (H, W, 2, NaN = not reached; counted as missing) over
    the layer's pixels (alpha >= 0.5) against the truth; unreached pixels take the largest error seen."""
    inside = layers[name][..., 3] >= 128
    e = np.linalg.norm(full_map[inside] - frame["gt_maps"][name][inside], axis=1)
    if np.isnan(e).any():
        e[np.isnan(e)] = np.nanmax(e) if np.isfinite(e).any() else 1e3
    return e
