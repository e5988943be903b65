"""Strokes and fills of one drawing layer -> a straight-alpha RGBA image (the exemplar-layer PNG).

The Grease Pencil export (addon/blender/painting.py) reads every stroke of a layer in Blender, projects
it through the ToonSynth camera and hands it here as plain arrays, so the rasterizing runs on a worker
thread, headless, without Blender's renderer or the user's render settings. A stroke is what Grease
Pencil draws for a solid material: a line of round-capped, round-joined segments whose width varies
with the points' pressure (a union of capsules), and/or the polygon of its points filled. Colours are
straight (not premultiplied) RGBA in [0, 1], already in the output's colour space; strokes are
composited front over back in list order, each fill under its own line, as Grease Pencil draws them.

Pixel coordinates are the skeleton's: x right, y down, the image's top-left corner at (0, 0), pixel
centres at half-integers.
"""
import cv2
import numpy as np

_SHIFT = 4                  # cv2 sub-pixel bits: polygon corners are placed to 1/16 px
_FILL_SUPERSAMPLE = 4       # fills: coverage from 4 x 4 samples per pixel


class Stroke:
    """points (N, 2) px; radii (N,) px (half line widths); color (N, 4) or (4,) straight RGBA of the line
    (None: no line); fill (4,) straight RGBA of the filled polygon (None: no fill)."""

    __slots__ = ("points", "radii", "color", "fill")

    def __init__(self, points, radii=None, color=None, fill=None):
        self.points = np.asarray(points, np.float64).reshape(-1, 2)
        n = len(self.points)
        self.radii = np.zeros(n) if radii is None else np.broadcast_to(np.asarray(radii, np.float64), (n,))
        self.color = None if color is None else np.broadcast_to(np.asarray(color, np.float64), (n, 4))
        self.fill = None if fill is None else np.asarray(fill, np.float64).reshape(4)


def _box(points, pad, width, height):
    lo = np.floor(points.min(axis=0) - pad - 1).astype(int)
    hi = np.ceil(points.max(axis=0) + pad + 1).astype(int)
    x0, y0 = max(lo[0], 0), max(lo[1], 0)
    x1, y1 = min(hi[0], width), min(hi[1], height)
    return (x0, y0, x1, y1) if x1 > x0 and y1 > y0 else None


_CENTRES = np.arange(16384, dtype=np.float32) + np.float32(0.5)  # pixel centre coordinates (max image side)


def _line_coverage(points, radii, box, track_owner):
    """Coverage in [0, 1] of the union of capsules along the points over `box` (the distance of each
    pixel centre to the nearest segment against the radius interpolated there, ramped over one pixel
    for antialiasing); with track_owner also the point nearest to each pixel along the nearest segment
    (per-point colours: each point's colour over its half of the segments either side)."""
    x0, y0, x1, y1 = box
    cov = np.zeros((y1 - y0, x1 - x0), np.float32)
    best = np.full(cov.shape, np.inf, np.float32) if track_owner else None
    owner = np.zeros(cov.shape, np.int32) if track_owner else None
    segments = [(i, i + 1) for i in range(len(points) - 1)] or [(0, 0)]
    for i, j in segments:
        a, b, ra, rb = points[i], points[j], radii[i], radii[j]
        pad = max(ra, rb) + 1.0
        sx0 = max(int(min(a[0], b[0]) - pad), x0)
        sy0 = max(int(min(a[1], b[1]) - pad), y0)
        sx1 = min(int(max(a[0], b[0]) + pad) + 2, x1)
        sy1 = min(int(max(a[1], b[1]) + pad) + 2, y1)
        if sx1 <= sx0 or sy1 <= sy0:
            continue
        px = _CENTRES[sx0:sx1][None, :] - np.float32(a[0])
        py = _CENTRES[sy0:sy1][:, None] - np.float32(a[1])
        d = (b - a).astype(np.float32)
        dd = float(d @ d)
        if dd > 1e-18:
            t = np.minimum(np.maximum((px * d[0] + py * d[1]) * np.float32(1.0 / dd), 0.0), 1.0)
            dist = np.hypot(px - t * d[0], py - t * d[1])
            edge = np.float32(ra) + t * np.float32(rb - ra) - dist   # > 0 inside the capsule
        else:
            t = np.zeros((1, 1), np.float32)
            edge = np.float32(ra) - np.hypot(px, py)
        c = np.minimum(np.maximum(edge + np.float32(0.5), 0.0), 1.0)
        view = cov[sy0 - y0:sy1 - y0, sx0 - x0:sx1 - x0]
        np.maximum(view, c, out=view)
        if track_owner:
            bview = best[sy0 - y0:sy1 - y0, sx0 - x0:sx1 - x0]
            closer = -edge < bview
            bview[closer] = -edge[closer]
            nearest = np.broadcast_to(np.where(t < 0.5, i, j), edge.shape)  # the segment's nearer end point
            owner[sy0 - y0:sy1 - y0, sx0 - x0:sx1 - x0][closer] = nearest[closer]
    return cov, owner


def _fill_coverage(points, box):
    """Coverage of the points' polygon over `box` from a supersampled even-odd fill."""
    x0, y0, x1, y1 = box
    k = _FILL_SUPERSAMPLE
    fine = np.zeros(((y1 - y0) * k, (x1 - x0) * k), np.uint8)
    # Fine pixel centres sit at fine integer + 0.5; cv2 puts them at integers.
    corners = np.round(((points - (x0, y0)) * k - 0.5) * (1 << _SHIFT)).astype(np.int32)
    cv2.fillPoly(fine, [corners], 1, cv2.LINE_8, _SHIFT)
    return fine.reshape(y1 - y0, k, x1 - x0, k).mean(axis=(1, 3), dtype=np.float32)


def _over(premult, box, coverage, rgba):
    """Composite straight `rgba` ((4,) or per pixel (h, w, 4)) times `coverage` over the premultiplied image."""
    x0, y0, x1, y1 = box
    a = coverage * (rgba[..., 3] if np.ndim(rgba) == 3 else float(rgba[3]))
    rgb = rgba[..., :3] if np.ndim(rgba) == 3 else np.asarray(rgba[:3], np.float32)
    dst = premult[y0:y1, x0:x1]
    dst *= (1.0 - a)[..., None]
    dst[..., :3] += rgb * a[..., None]
    dst[..., 3] += a


def rasterize_layer(strokes, width, height):
    """The layer's strokes -> (height, width, 4) uint8 straight-alpha RGBA."""
    premult = np.zeros((height, width, 4), np.float32)
    drawn = []
    for s in strokes:
        if len(s.points) == 0 or not np.isfinite(s.points).all():
            continue
        if s.fill is not None and len(s.points) >= 3:
            box = _box(s.points, 0.0, width, height)
            if box is not None:
                _over(premult, box, _fill_coverage(s.points, box), s.fill.astype(np.float32))
                drawn.append(box)
        if s.color is not None:
            box = _box(s.points, float(np.max(s.radii)), width, height)
            if box is None:
                continue
            drawn.append(box)
            colors = s.color.astype(np.float32)
            uniform = bool((colors == colors[0]).all())
            coverage, owner = _line_coverage(s.points, s.radii, box, not uniform)
            if uniform:
                _over(premult, box, coverage, colors[0])
            else:
                _over(premult, box, coverage, colors[owner])
    out = np.zeros((height, width, 4), np.uint8)
    if drawn:  # only the strokes' bounding box needs converting: the rest stays transparent
        x0, y0 = min(b[0] for b in drawn), min(b[1] for b in drawn)
        x1, y1 = max(b[2] for b in drawn), max(b[3] for b in drawn)
        out[y0:y1, x0:x1] = straight_rgba8(premult[y0:y1, x0:x1])
    return out


def straight_rgba8(premult):
    """Premultiplied float RGBA -> straight uint8 RGBA (colour where alpha is 0 is black)."""
    alpha = np.clip(premult[..., 3:4], 0.0, 1.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        rgb = np.where(alpha > 0, premult[..., :3] / np.maximum(alpha, 1e-12), 0.0)
    out = np.concatenate([np.clip(rgb, 0.0, 1.0), alpha], axis=2)
    return (out * 255.0 + 0.5).astype(np.uint8)


def linear_to_srgb(c):
    """Blender's linear scene colours -> sRGB-encoded values (the PNG's colour space); alpha kept."""
    c = np.asarray(c, np.float64).copy()
    rgb = np.clip(c[..., :3], 0.0, None)
    c[..., :3] = np.where(rgb <= 0.0031308, rgb * 12.92, 1.055 * np.power(rgb, 1 / 2.4) - 0.055)
    return c


# ---- every core: the layers rasterized in child processes ----------------------------------------
# The rasterizing is numpy driven by Python loops (one capsule per segment): on threads it would run one
# at a time under the interpreter lock (in Blender, the lock its interface needs), so the layers are
# spread over child processes, one per core, each writing its PNGs and naming each one on stderr.

def rasterize_files(items, width, height, workers=0, on_written=None, cancel=None, on_start=None, on_cancel=None):
    """items: [(PNG path, [Stroke])]: every layer rasterized (rasterize_layer) and written (straight
    alpha) by `workers` child processes (0 = one per core), each taking a run of consecutive items, so
    frames complete in order within each run. on_written(path) after each file; on_start(pid) per child,
    on_cancel(pid) per child before it is told to stop.
    Raises _native.Cancelled when cancelled (cancel.is_set(): the children stop after the file in hand)
    and RuntimeError naming a child's error."""
    import pickle

    from . import _native, job_process
    from .cpus import worker_count
    if not items:
        return
    k = max(1, min(worker_count(workers), len(items)))
    bounds = [len(items) * i // k for i in range(k + 1)]
    procs = []
    for a, b in zip(bounds, bounds[1:]):
        chunk = [(path, [(s.points, s.radii, s.color, s.fill) for s in strokes]) for path, strokes in items[a:b]]
        procs.append(job_process.spawn("stroke_raster", [str(width), str(height)],
                                       stdin=pickle.dumps(chunk, protocol=pickle.HIGHEST_PROTOCOL)))
        if on_start is not None:
            on_start(procs[-1].pid)
    errors = []

    def on_line(_proc, line):
        if line.startswith("written: "):
            if on_written is not None:
                on_written(line[len("written: "):])
        elif line.startswith("toonsynth: error: "):
            errors.append(line[len("toonsynth: error: "):])
    codes, signalled = job_process.follow(procs, on_line, cancel, on_cancel=on_cancel)
    if signalled or job_process.CANCELLED_EXIT in codes:
        raise _native.Cancelled("cancelled")
    if any(codes):
        raise RuntimeError(errors[0] if errors else "rasterizing: a child process ended with exit status %d"
                           % next(c for c in codes if c))


def main(argv):
    """The child of rasterize_files: WIDTH HEIGHT, the pickled items on stdin."""
    import pickle
    import signal
    import sys

    from .job_process import CANCELLED_EXIT, stop_when_orphaned
    from .puppet_file import write_rgba
    width, height = int(argv[0]), int(argv[1])
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(True))
    stop_when_orphaned()
    items = pickle.load(sys.stdin.buffer)
    for path, strokes in items:
        if stop:
            return CANCELLED_EXIT
        try:
            write_rgba(path, rasterize_layer([Stroke(*s) for s in strokes], width, height))
        except Exception as exc:  # noqa: BLE001 -- one line for the parent, naming the file
            print("toonsynth: error: %s: %s" % (path, str(exc).strip().splitlines()[0] if str(exc).strip()
                                                else type(exc).__name__), file=sys.stderr, flush=True)
            return 1
        print("written: " + path, file=sys.stderr, flush=True)
    return 0
