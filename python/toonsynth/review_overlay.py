"""How the analysis understood one painted frame: the registered puppet drawn over the painting.

For painted frame k of the style-aware puppet: every layer's template outline and lattice carried into
the frame by its registration P_d(k), the stylized skeleton S_p(k) (and the source skeleton S_o(k)
faintly), over the painted layers; plus per-layer fit numbers and the list of bad fits. The Blender
add-on shows the image (addon/blender/review.py); the numbers are plain data for tests and scripts.

Fit numbers per layer: `iou` (intersection over union of the registered template's pixels and the
painted layer's, alpha > 0.5), `flipped` (lattice triangles turned over by P_d), `turn_deg` (angle between
the layer's bone in S_p and in S_o: a limb registered the wrong way round shows up here).
"""
import cv2
import numpy as np

from .canonical import CANONICAL_PARENTS

IOU_MIN = 0.80       # below: listed as a bad fit
TURN_MAX_DEG = 60.0  # above: listed as a bad fit (a flipped limb)
_OUTLINE_COLORS = [(230, 25, 75), (60, 180, 75), (0, 130, 200), (245, 130, 48), (145, 30, 180), (70, 240, 240),
                   (240, 50, 230), (210, 245, 60), (250, 190, 212), (0, 128, 128), (170, 110, 40), (128, 0, 0),
                   (128, 128, 0), (0, 0, 128), (255, 225, 25), (128, 128, 128)]


def template_outline(alpha):
    """Outer boundary of a layer's template mask: (M, 2) pixel centres in canvas pixels, or empty."""
    contours, _ = cv2.findContours((np.asarray(alpha) > 127).astype(np.uint8), cv2.RETR_EXTERNAL,
                                   cv2.CHAIN_APPROX_NONE)
    if not contours:
        return np.zeros((0, 2))
    c = max(contours, key=len).reshape(-1, 2).astype(np.float64)
    return c + 0.5


def lattice_edges(mesh, vertices):
    """(E, 2, 2) segments of the lattice cells' sides at the given vertex positions."""
    cells = np.asarray(mesh.cells)
    v = np.asarray(vertices)
    pairs = {tuple(sorted((int(c[i]), int(c[(i + 1) % 4])))) for c in cells for i in range(4)}
    idx = np.array(sorted(pairs), np.int64).reshape(-1, 2)
    return v[idx]


def _flipped(mesh, vertices):
    t = np.asarray(mesh.triangles)
    v = np.asarray(vertices)
    a, b, c = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
    area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    return int((area <= 0).sum())


def _turn(layer, names, stylized, source):
    follows = [j for j in layer.get("follows", []) if j in names]
    if len(follows) < 2:
        return 0.0
    a, b = names.index(follows[0]), names.index(follows[-1])
    u, w = stylized[b] - stylized[a], source[b] - source[a]
    if not (np.isfinite(u).all() and np.isfinite(w).all()) or np.hypot(*u) < 1e-6 or np.hypot(*w) < 1e-6:
        return 0.0
    return float(np.degrees(abs(np.arctan2(u[0] * w[1] - u[1] * w[0], u @ w))))


def review_frame(analyzer, style, k, painted_layers, iou_min=IOU_MIN, turn_max_deg=TURN_MAX_DEG):
    """Fit of painted frame k (index into style.frames): dict frame, layers [{name, outline (M, 2),
    lattice (E, 2, 2), iou, flipped, turn_deg, bad}], stylized (J, 2), source (J, 2), bad [text]."""
    names = analyzer.puppet["joint_names"]
    stylized, source = np.asarray(style.stylized_joints[k]), np.asarray(style.source_joints[k])
    h, w = analyzer.puppet["height"], analyzer.puppet["width"]
    layers, bad = [], []
    for l, (layer, mesh) in enumerate(zip(analyzer.puppet["layers"], analyzer.meshes)):
        d = np.asarray(style.deformed[k][l])
        outline = template_outline(analyzer.template_alpha[l])
        outline = np.asarray(mesh.deform_points(d, outline)) if len(outline) else outline
        warped = np.asarray(mesh.render(layer["rgba"], d, h, w))[..., 3] > 0.5  # float32 straight RGBA
        painted = np.asarray(painted_layers[l])[..., 3] > 127
        union = np.logical_or(warped, painted).sum()
        iou = float(np.logical_and(warped, painted).sum() / union) if union else 1.0
        entry = {"name": layer["name"], "outline": outline, "lattice": lattice_edges(mesh, d), "iou": iou,
                 "flipped": _flipped(mesh, d), "turn_deg": _turn(layer, names, stylized, source)}
        why = []
        if iou < iou_min:
            why.append("overlap %.2f < %.2f" % (iou, iou_min))
        if entry["turn_deg"] > turn_max_deg:
            why.append("turned %.0f° from the skeleton" % entry["turn_deg"])
        if entry["flipped"]:
            why.append("%d folded lattice triangles" % entry["flipped"])
        entry["bad"] = why
        if why:
            bad.append("frame %04d %s: %s" % (style.frames[k], layer["name"], ", ".join(why)))
        layers.append(entry)
    return {"frame": style.frames[k], "layers": layers, "stylized": stylized, "source": source, "bad": bad}


def _poly(img, pts, color, thickness, closed):
    pts = np.asarray(pts, np.float64)
    if len(pts) < 2 or not np.isfinite(pts).all():
        return
    fixed = np.round((pts - 0.5) * 16).astype(np.int32)  # pixel centres at half-integers, 4 sub-pixel bits
    cv2.polylines(img, [fixed], closed, color, thickness, cv2.LINE_AA, 4)


def overlay_image(review, painted_layers, width, height, show_lattice=True):
    """The review as an (H, W, 4) uint8 straight RGBA image: the painted frame (back to front, lightened)
    on white, each layer's lattice (thin) and outline (thick) in its colour, S_o thin grey, S_p black."""
    premult = np.zeros((height, width, 3), np.float32)
    alpha = np.zeros((height, width, 1), np.float32)
    for rgba in painted_layers:
        a = np.asarray(rgba)[..., 3:4].astype(np.float32) / 255.0
        premult = np.asarray(rgba)[..., :3].astype(np.float32) / 255.0 * a + premult * (1 - a)
        alpha = a + alpha * (1 - a)
    paint = premult + (1 - alpha)  # over white
    img = np.ascontiguousarray(((0.45 * paint + 0.55) * 255 + 0.5).astype(np.uint8))
    for l, layer in enumerate(review["layers"]):
        color = _OUTLINE_COLORS[l % len(_OUTLINE_COLORS)]
        if show_lattice:
            soft = tuple(int(0.5 * c + 127) for c in color)
            for seg in layer["lattice"]:
                _poly(img, seg, soft, 1, False)
    for l, layer in enumerate(review["layers"]):
        _poly(img, layer["outline"], _OUTLINE_COLORS[l % len(_OUTLINE_COLORS)], 2, True)
    for joints, color, t in ((review["source"], (150, 150, 150), 1), (review["stylized"], (0, 0, 0), 2)):
        for j, p in enumerate(CANONICAL_PARENTS):
            if p >= 0:
                _poly(img, [joints[p], joints[j]], color, t, False)
        for q in joints:
            if np.isfinite(q).all():
                c = tuple(int(v) for v in np.round((np.asarray(q) - 0.5) * 16))
                cv2.circle(img, c, 3 * 16, color, -1, cv2.LINE_AA, 4)
    return np.concatenate([img, np.full((height, width, 1), 255, np.uint8)], axis=2)
