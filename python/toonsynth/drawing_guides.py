"""Drawing guides: one PNG per output frame showing the projected skeleton, for the artist to paint over.

Pure numpy drawing (anti-aliased thick segments and discs, a small bitmap font for the frame label),
written through the compiled module's OpenImageIO writer, so it needs nothing Blender may lack.
Colours: left side blue, right side red, the torso and head dark grey; white background.
"""
import os

import numpy as np

from .cpus import worker_count

COLORS = {"left": (0.15, 0.35, 0.95), "right": (0.90, 0.20, 0.15), "center": (0.25, 0.25, 0.25)}
BACKGROUND = (1.0, 1.0, 1.0)

_GLYPHS = {  # 5x7 bitmap glyphs, rows top to bottom
    "0": ["01110", "10001", "10011", "10101", "11001", "10001", "01110"],
    "1": ["00100", "01100", "00100", "00100", "00100", "00100", "01110"],
    "2": ["01110", "10001", "00001", "00010", "00100", "01000", "11111"],
    "3": ["11110", "00001", "00001", "01110", "00001", "00001", "11110"],
    "4": ["00010", "00110", "01010", "10010", "11111", "00010", "00010"],
    "5": ["11111", "10000", "11110", "00001", "00001", "10001", "01110"],
    "6": ["00110", "01000", "10000", "11110", "10001", "10001", "01110"],
    "7": ["11111", "00001", "00010", "00100", "01000", "01000", "01000"],
    "8": ["01110", "10001", "10001", "01110", "10001", "10001", "01110"],
    "9": ["01110", "10001", "10001", "01111", "00001", "00010", "01100"],
    "F": ["11111", "10000", "10000", "11110", "10000", "10000", "10000"],
    "R": ["11110", "10001", "10001", "11110", "10100", "10010", "10001"],
    "A": ["01110", "10001", "10001", "11111", "10001", "10001", "10001"],
    "M": ["10001", "11011", "10101", "10101", "10001", "10001", "10001"],
    "E": ["11111", "10000", "10000", "11110", "10000", "10000", "11111"],
    "/": ["00001", "00010", "00010", "00100", "01000", "01000", "10000"],
    " ": ["00000"] * 7,
}


def side_of(name):
    return "left" if name.startswith("l_") else "right" if name.startswith("r_") else "center"


def _blend(img, y0, x0, alpha, color):
    h, w = alpha.shape
    region = img[y0:y0 + h, x0:x0 + w]
    a = alpha.astype(np.float32)[..., None]
    mixed = region * (1.0 - a) + a * (255.0 * np.asarray(color, dtype=np.float32))
    region[:] = (mixed + 0.5).astype(np.uint8)  # convex combination: stays in [0, 255]


def _segment(img, a, b, radius, color):
    """Anti-aliased capsule of `radius` px around segment a-b (pixel centres at i + 0.5)."""
    H, W = img.shape[:2]
    lo = np.floor(np.minimum(a, b) - radius - 1).astype(int)
    hi = np.ceil(np.maximum(a, b) + radius + 1).astype(int)
    x0, y0 = max(lo[0], 0), max(lo[1], 0)
    x1, y1 = min(hi[0], W), min(hi[1], H)
    if x1 <= x0 or y1 <= y0:
        return
    xs = np.arange(x0, x1) + 0.5
    ys = np.arange(y0, y1) + 0.5
    px, py = np.meshgrid(xs, ys)
    d = b - a
    L2 = float(d @ d)
    t = np.zeros_like(px) if L2 < 1e-12 else np.clip(((px - a[0]) * d[0] + (py - a[1]) * d[1]) / L2, 0, 1)
    dist = np.hypot(px - (a[0] + t * d[0]), py - (a[1] + t * d[1]))
    _blend(img, y0, x0, np.clip(radius + 0.5 - dist, 0.0, 1.0), color)


def _text(img, text, x, y, scale, color):
    for k, ch in enumerate(text.upper()):
        glyph = np.array([[c == "1" for c in row] for row in _GLYPHS[ch]], dtype=np.float64)
        block = np.kron(glyph, np.ones((scale, scale)))
        gx = x + k * 6 * scale
        h = min(block.shape[0], img.shape[0] - y)
        w = min(block.shape[1], img.shape[1] - gx)
        if h > 0 and w > 0:
            _blend(img, y, gx, block[:h, :w], color)


def render_guide(joints, names, parents, width, height, label=""):
    """RGB uint8 image (height, width, 3) of one frame's 2D skeleton (J x 2 pixels)."""
    joints = np.asarray(joints, dtype=np.float64)
    img = np.empty((height, width, 3), dtype=np.uint8)
    img[:] = np.round(255.0 * np.asarray(BACKGROUND))
    scale = max(1.0, min(width, height) / 512.0)
    bone_r, joint_r = 2.0 * scale, 3.5 * scale
    order = sorted(range(len(names)), key=lambda j: side_of(names[j]) != "center")  # torso under the limbs
    for j in order:
        p = parents[j]
        if p >= 0:
            _segment(img, joints[p], joints[j], bone_r, COLORS[side_of(names[j])])
    for j in order:
        _segment(img, joints[j], joints[j], joint_r + scale, (0.0, 0.0, 0.0))
        _segment(img, joints[j], joints[j], joint_r, COLORS[side_of(names[j])])
    if label:
        s = max(1, int(round(2 * scale)))
        _text(img, label, 4 * s, 4 * s, s, (0.0, 0.0, 0.0))
    return img


def guide_path(out_dir, k):
    return os.path.join(out_dir, "guide_%04d.png" % (k + 1))


def write_guides(skel, out_dir, threads=None, progress=None, cancel=None):
    """One PNG per frame of a Skeleton2D: out_dir/guide_0001.png ...; the label is 'FRAME k/F'.
    Frames are drawn and encoded on `threads` threads (default: all cores; PNG encoding releases the GIL).
    progress(fraction, text) after each guide; a set `cancel` flag stops before the next (Cancelled)."""
    from concurrent.futures import ThreadPoolExecutor

    from . import _native
    os.makedirs(out_dir, exist_ok=True)
    n = skel.joints.shape[0]

    def one(k):
        if cancel is not None and cancel.is_set():
            raise _native.Cancelled("cancelled")
        img = render_guide(skel.joints[k], skel.names, skel.parents, skel.width, skel.height,
                           "FRAME %d/%d" % (k + 1, n))
        path = guide_path(out_dir, k)
        _native.write_image(path, img)
        return path

    with ThreadPoolExecutor(max_workers=worker_count(threads)) as pool:
        paths = []
        for path in pool.map(one, range(n)):
            paths.append(path)
            if progress:
                progress(len(paths) / n, "guide %d of %d" % (len(paths), n))
        return paths
