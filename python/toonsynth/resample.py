"""Frame-rate resampling of sampled joint positions and detection of leading T-pose frames (bpy-free)."""
import numpy as np


def source_positions(first, last, source_fps, out_fps):
    """Source frame positions (float, in source frames) of the output frames covering [first, last].

    Output frame k sits at time k / out_fps after `first`; the last output frame is the last one not
    after `last`. 120 fps -> 24 fps picks every 5th source frame exactly.
    """
    if not source_fps > 0 or not out_fps > 0:
        raise ValueError("fps: source %r and output %r must be positive" % (source_fps, out_fps))
    if last < first:
        raise ValueError("frame range: last %r is before first %r" % (last, first))
    step = source_fps / out_fps
    count = int(np.floor((last - first) / step + 1e-9)) + 1
    return first + step * np.arange(count)


def needed_frames(positions):
    """The whole source frames that linear interpolation at `positions` reads."""
    p = np.asarray(positions, dtype=np.float64)
    lo = np.floor(p + 1e-9)
    hi = np.where(p - lo > 1e-9, lo + 1, lo)
    return np.unique(np.concatenate([lo, hi]).astype(np.int64))


def interpolate(frames, values, positions):
    """Linear interpolation of values (len(frames), ...) sampled at whole `frames` to float `positions`."""
    frames = np.asarray(frames, dtype=np.int64)
    values = np.asarray(values, dtype=np.float64)
    p = np.asarray(positions, dtype=np.float64)
    lo = np.floor(p + 1e-9).astype(np.int64)
    w = np.clip(p - lo, 0.0, 1.0)
    w = np.where(w < 1e-9, 0.0, w)
    i0 = np.searchsorted(frames, lo)
    i1 = np.minimum(np.searchsorted(frames, lo + 1), len(frames) - 1)
    if np.any(frames[i0] != lo) or np.any((w > 0) & (frames[i1] != lo + 1)):
        raise ValueError("interpolate: positions need frames that were not sampled")
    shape = (-1,) + (1,) * (values.ndim - 1)
    return (1.0 - w).reshape(shape) * values[i0] + w.reshape(shape) * values[i1]


def leading_reference_frames(positions, max_frames=3):
    """How many leading frames are reference poses (a T-pose, an all-zero frame) rather than motion.

    positions: (F, N, 3) joint positions of the first frames (a few dozen are enough). A leading frame
    counts as a reference frame when the jump to the next frame is far larger than the motion's
    typical frame-to-frame change: more than 15% of the skeleton's size and 5x the median step.
    CMU files start with one T-pose frame (cmu_07_12 with two); edited loops and other sources with none.
    """
    p = np.asarray(positions, dtype=np.float64)
    if p.shape[0] < max_frames + 3:
        return 0
    steps = np.linalg.norm(np.diff(p, axis=0), axis=2).max(axis=1)
    size = max(float(np.ptp(p[-1], axis=0).max()), 1e-12)
    typical = float(np.median(steps[max_frames:]))
    skip = 0
    while skip < max_frames and steps[skip] > max(0.15 * size, 5.0 * typical):
        skip += 1
    return skip
