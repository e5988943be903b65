"""Writing what a job produces: frames (PNG 8/16-bit, EXR, TIFF), contact sheets, preview movies.

Every file is written under a unique temporary name, flushed, read back and renamed (atomic_file.py,
and the native write_image for images), so neither a killed run nor a full disk leaves a broken file
under its final name; `Saved: '<path>'` is printed per frame (the line render-farm managers
such as Flamenco parse).
"""
import os
import shutil
import subprocess
import sys
import threading

import numpy as np

from . import _native
from .atomic_file import WriteError, write_atomic


def to_float(image):
    """uint8/uint16/float image -> float32 in [0, 1]."""
    if image.dtype == np.uint8:
        return image.astype(np.float32) / 255.0
    if image.dtype == np.uint16:
        return image.astype(np.float32) / 65535.0
    return image.astype(np.float32)


def to_uint8(image):
    if image.dtype == np.uint8:
        return image
    return (np.clip(to_float(image), 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def write_frame(path, image, bits=8, announce=True):
    """Write one frame atomically in the format of its extension and announce it on stdout."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    img = np.ascontiguousarray(image)
    if img.dtype == np.float64:
        img = img.astype(np.float32)
    ext = os.path.splitext(path)[1].lower()
    if ext in (".png", ".tif", ".tiff") and bits == 8:
        img = to_uint8(img)
    elif ext in (".png", ".tif", ".tiff") and bits == 16 and img.dtype != np.uint16:
        img = (np.clip(to_float(img), 0, 1) * 65535.0 + 0.5).astype(np.uint16)
    elif ext == ".exr":
        img = to_float(img)
    _native.write_image(path, img, bits)
    if announce:
        announce_saved(path)


_stdout_lock = threading.Lock()


def announce_saved(path):
    """One whole `Saved: '<path>'` line per call, also from several worker threads at once (print()
    writes the text and the newline separately, so two threads could share one line)."""
    with _stdout_lock:
        sys.stdout.write("Saved: '%s'\n" % path)
        sys.stdout.flush()


def _label(img, text):
    import cv2
    out = img.copy()
    cv2.putText(out, text, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255, 255), 3, cv2.LINE_AA)
    cv2.putText(out, text, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (20, 20, 20, 255), 1, cv2.LINE_AA)
    return out


def contact_sheet(rows, path, cell=256, background=(250, 248, 242)):
    """rows: list of (row title, [HxWx{3,4} images]) -> one PNG grid, images composited on paper colour."""
    import cv2
    ncols = max(len(imgs) for _, imgs in rows)
    sheet = np.empty((len(rows) * cell, ncols * cell, 3), np.uint8)
    sheet[:] = background
    for r, (title, imgs) in enumerate(rows):
        for c, img in enumerate(imgs):
            im = to_float(img)
            if im.ndim == 2:
                im = np.repeat(im[:, :, None], 3, axis=2)
            if im.shape[2] == 4:
                a = im[:, :, 3:4]
                im = im[:, :, :3] * a + (np.asarray(background, np.float32) / 255.0) * (1 - a)
            h, w = im.shape[:2]
            s = cell / max(h, w)
            small = cv2.resize(im, (max(1, int(w * s)), max(1, int(h * s))), interpolation=cv2.INTER_AREA)
            y0 = r * cell + (cell - small.shape[0]) // 2
            x0 = c * cell + (cell - small.shape[1]) // 2
            sheet[y0:y0 + small.shape[0], x0:x0 + small.shape[1]] = to_uint8(small[:, :, :3])
        sheet[r * cell:(r + 1) * cell, :cell] = _label(sheet[r * cell:(r + 1) * cell, :cell], title)
    write_frame(path, sheet, 8, announce=False)
    return path


def preview_movie(frame_paths, path, fps):
    """An animated preview (MP4 via Debian's ffmpeg, when installed). Returns the path, or None without
    ffmpeg; WriteError naming the file when ffmpeg fails (a full disk must not pass for success)."""
    ffmpeg = shutil.which("ffmpeg")
    if not ffmpeg or not frame_paths:
        return None
    import tempfile

    def encode(tmp):
        with tempfile.TemporaryDirectory() as d:
            lst = os.path.join(d, "frames.txt")
            with open(lst, "w") as f:
                for p in frame_paths:
                    f.write("file '%s'\nduration %f\n" % (os.path.abspath(p).replace("'", r"'\''"), 1.0 / fps))
            cmd = [ffmpeg, "-v", "error", "-y", "-f", "concat", "-safe", "0", "-i", lst,
                   "-vf", "format=yuv420p,pad=ceil(iw/2)*2:ceil(ih/2)*2:color=white", "-r", str(fps),
                   "-c:v", "libx264", "-preset", "veryfast", "-crf", "20", tmp]
            r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode != 0:
            last = (r.stderr.strip().splitlines() or ["exit %d" % r.returncode])[-1]
            raise WriteError("%s: ffmpeg failed (%s)" % (path, last))
    return write_atomic(path, encode)
