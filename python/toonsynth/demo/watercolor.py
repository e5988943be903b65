"""Procedural watercolor: paper, uneven washes with brush-stroke streaks, pigment pooling and edge
darkening at the shape boundary, backruns, granulation, glazed sub-label details.

Colour model: a wash of pigment transmittance C at density rho over paper P reflects P * C**rho
(Beer-Lambert through a thin glaze), so thicker paint is darker and more saturated, as in real
watercolor, and the paper grain shows through every wash. All lengths scale with `unit` = S / 512.
"""
import cv2
import numpy as np

PAPER_RGB = np.array([0.975, 0.958, 0.918], np.float32)


def fbm(rng, shape, scale_px, octaves=3):
    """Zero-mean, unit-variance smooth noise of feature size ~scale_px (sum of upsampled grids)."""
    h, w = shape
    total = np.zeros(shape, np.float32)
    amp = 1.0
    for _ in range(octaves):
        s = max(scale_px, 1.0)
        grid = rng.standard_normal((max(2, int(h / s) + 2), max(2, int(w / s) + 2)), dtype=np.float32)
        total += amp * cv2.resize(grid, (w, h), interpolation=cv2.INTER_CUBIC)
        scale_px /= 2.0
        amp *= 0.5
    total -= total.mean()
    return total / max(float(total.std()), 1e-6)


def make_paper(rng, shape, unit):
    """Paper for one sheet: (RGB H x W x 3, grain H x W). The grain is the paper's height
    (positive = hill); pigment settles in the valleys, which is what granulation looks like."""
    grain = fbm(rng, shape, 1.2 * unit, octaves=2) + 0.5 * fbm(rng, shape, 6.0 * unit, octaves=2)
    grain /= max(float(grain.std()), 1e-6)
    rgb = PAPER_RGB[None, None, :] * (1.0 - 0.014 * grain[..., None])
    return rgb.astype(np.float32), grain


def _signed_distance(inside):
    """Pixels to the boundary of a boolean mask, positive inside."""
    m = inside.astype(np.uint8)
    return (cv2.distanceTransform(m, cv2.DIST_L2, 5) - cv2.distanceTransform(1 - m, cv2.DIST_L2, 5)).astype(np.float32)


def _streaks(rng, shape, angle, length, width):
    """Noise stretched along `angle`: feature size `length` along it and `width` across it, made by
    sampling a small random grid through a rotated, scaled map (brush bristle marks)."""
    h, w = shape
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    c, s = np.float32(np.cos(angle)), np.float32(np.sin(angle))
    u = (xs * c + ys * s) / np.float32(length)
    v = (ys * c - xs * s) / np.float32(width)
    u -= u.min() - 1.0
    v -= v.min() - 1.0
    grid = rng.standard_normal((int(v.max()) + 3, int(u.max()) + 3), dtype=np.float32)
    return cv2.remap(grid, u, v, cv2.INTER_CUBIC)


def _brush_streaks(rng, shape, unit, n_dirs=3):
    """Density added by the brush: streaky noise along a few stroke directions, each stroke
    direction owning a soft region of the shape (an artist lays a wash in several strokes)."""
    base_angle = rng.uniform(0, np.pi)
    owners = np.stack([fbm(rng, shape, 40 * unit, 2) for _ in range(n_dirs)]) * 3.0
    owners = np.exp(owners - owners.max(axis=0, keepdims=True))
    owners /= owners.sum(axis=0, keepdims=True)
    out = np.zeros(shape, np.float32)
    for i in range(n_dirs):
        angle = base_angle + i * np.pi / n_dirs + rng.uniform(-0.3, 0.3)
        streak = _streaks(rng, shape, angle, 18 * unit, 2.0 * unit)
        streak /= max(float(streak.std()), 1e-6)
        out += owners[i] * np.tanh(streak)
    return out


def _wash_density(rng, inner, unit, granulation, grain):
    """Pigment density of one wash given the distance inner (px, >= 0) to its edge. The random part
    is zero-mean over the wash, so a layer keeps its palette from frame to frame (the same paint
    mixture) however its strokes fall."""
    shape = inner.shape
    rim = np.exp(-inner / (1.8 * unit))
    pool = np.exp(-inner / (9 * unit))
    # Pigment is carried to the drying edge: a dark rim, uneven along the edge, and a broader pool.
    rho = 0.8 + 1.1 * rim + 0.25 * pool
    noise = 0.3 * fbm(rng, shape, 45 * unit, 3) + 0.07 * fbm(rng, shape, 9 * unit, 2)
    noise += 0.17 * _brush_streaks(rng, shape, unit)
    noise += 0.45 * fbm(rng, shape, 18 * unit, 2) * rim + 0.15 * fbm(rng, shape, 25 * unit, 2) * pool
    # Backruns: water creeping back into a drying wash pushes pigment out into a hard, lighter-centred ring.
    bloom = fbm(rng, shape, 28 * unit, 2)
    threshold = 1.4
    noise -= 0.25 * np.clip(bloom - threshold, 0.0, 0.5) / 0.5
    noise += 0.35 * np.exp(-np.abs(bloom - threshold) / 0.05) * (bloom > threshold - 0.15)
    inside = inner > 0
    if inside.any():
        noise -= noise[inside].mean()
    # Granulation: pigment settles into the paper's valleys and into its own clumps.
    speckle = fbm(rng, shape, 1.3 * unit, 2)
    rho = (rho + noise) * (1.0 + granulation * (0.5 * np.clip(-grain, -1.0, 2.5) + 0.4 * speckle))
    return np.clip(rho, 0.05, None)


def _wash(rng, inner, color, paper_rgb, grain, unit, granulation):
    """RGB of one wash of `color` over the paper (pigments drift in hue across a wash)."""
    rho = _wash_density(rng, inner, unit, granulation, grain)
    color = np.asarray(color, np.float32)
    shifted = np.clip(color * np.array([1.06, 0.97, 0.93], np.float32), 0.02, 1.0)
    drift = fbm(rng, inner.shape, 50 * unit, 2)
    inside = inner > 0
    if inside.any():
        drift -= drift[inside].mean()
    mix = np.clip(0.5 + 0.35 * drift, 0.0, 1.0)[..., None]
    return paper_rgb * np.power(color * (1 - mix) + shifted * mix, rho[..., None])


def paint_layer(rng, coverage, sublabels, color, sub_colors, paper_rgb, grain, unit, granulation=0.15):
    """Paints one layer shape. coverage: H x W float in [0, 1]; sublabels: H x W uint8 (0 = the
    layer's own colour, k = sub_colors[k-1]); paper_rgb/grain: the sheet under the crop.
    Returns (RGBA float32 H x W x 4, painted sub-label map H x W uint8). Every sub-label is its own
    wash next to the layer's (so both darken along their shared edge); RGB is defined everywhere in
    the crop, alpha bounds it."""
    shape = coverage.shape
    sd = _signed_distance(coverage >= 0.5) + (coverage - 0.5)
    edge = sd + 1.1 * unit * fbm(rng, shape, 10 * unit, 2)  # a hand-drawn boundary wobbles
    alpha = np.clip(edge + 0.5, 0.0, 1.0)
    inner = np.maximum(edge, 0.0)
    regions = []
    for k in range(1, len(sub_colors) + 1):
        inside = sublabels == k
        if inside.any():
            sd_k = _signed_distance(inside) + 0.5 * unit * fbm(rng, shape, 5 * unit, 2)
            regions.append((k, sd_k))
            inner = np.minimum(inner, np.maximum(-sd_k, 0.0))  # the base wash stops at the detail
    rgb = _wash(rng, inner, color, paper_rgb, grain, unit, granulation)
    painted_labels = np.zeros(shape, np.uint8)
    for k, sd_k in regions:
        a_k = (np.clip(sd_k + 0.5, 0.0, 1.0) * (alpha > 0.5))[..., None]
        rgb_k = _wash(rng, np.maximum(sd_k, 0.0), sub_colors[k - 1], paper_rgb, grain, unit, granulation)
        rgb = rgb * (1 - a_k) + rgb_k * a_k
        painted_labels[a_k[..., 0] >= 0.5] = k
    return np.dstack([np.clip(rgb, 0.0, 1.0), alpha]).astype(np.float32), painted_labels
