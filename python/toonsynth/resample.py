"""Frame-rate resampling of sampled joints and detection of leading T-pose frames (bpy-free).

Between whole source frames a skeleton is interpolated by its bones, not its points: each bone's
vector (parent point -> point) turns along the shortest arc between its two whole-frame directions
and its length is interpolated linearly, and only roots move linearly. A rigid bone therefore keeps
its length exactly at every output frame (interpolating positions shortens limbs in between: 4.3 %
on 30 fps Bandai files resampled to 24 fps).
"""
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
    values = np.asarray(values, dtype=np.float64)
    i0, i1, w = _bracket(frames, positions)
    shape = (-1,) + (1,) * (values.ndim - 1)
    return (1.0 - w).reshape(shape) * values[i0] + w.reshape(shape) * values[i1]


def _bracket(frames, positions):
    """Indices of the whole frames below and above each position, and the weight of the upper one."""
    frames = np.asarray(frames, dtype=np.int64)
    p = np.asarray(positions, dtype=np.float64)
    lo = np.floor(p + 1e-9).astype(np.int64)
    w = np.clip(p - lo, 0.0, 1.0)
    w = np.where(w < 1e-9, 0.0, w)
    i0 = np.searchsorted(frames, lo)
    i1 = np.minimum(np.searchsorted(frames, lo + 1), len(frames) - 1)
    if np.any(i0 >= len(frames)) or np.any(frames[np.minimum(i0, len(frames) - 1)] != lo) \
            or np.any((w > 0) & (frames[i1] != lo + 1)):
        raise ValueError("interpolate: positions need frames that were not sampled")
    return i0, i1, w


def slerp_vectors(a, b, w):
    """Vectors (..., D) turned from a towards b along the shortest arc by fraction w (...), their
    length interpolated linearly. Antiparallel or zero-length pairs fall back to linear interpolation."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    w = np.asarray(w, dtype=np.float64)[..., None]
    la = np.linalg.norm(a, axis=-1, keepdims=True)
    lb = np.linalg.norm(b, axis=-1, keepdims=True)
    tiny = 1e-12 * np.maximum(np.maximum(la, lb), 1e-300)
    ua, ub = a / np.maximum(la, tiny), b / np.maximum(lb, tiny)
    cos = np.clip((ua * ub).sum(axis=-1, keepdims=True), -1.0, 1.0)
    angle = np.arccos(cos)
    sin = np.sin(angle)
    ok = (sin > 1e-9) & (la > tiny) & (lb > tiny)
    safe = np.where(ok, sin, 1.0)
    turned = (np.sin((1 - w) * angle) * ua + np.sin(w * angle) * ub) / safe  # a unit vector
    return np.where(ok, turned * ((1 - w) * la + w * lb), (1 - w) * a + w * b)


def interpolate_tree(frames, points, positions, parents):
    """Points (len(frames), N, D) of a tree (parents: per point its parent's index, -1 for a root) sampled at whole `frames`, interpolated to float `positions` bone by bone: every
    point = its interpolated parent + the slerped (parent -> point) vector (see slerp_vectors);
    roots linearly. Exact at whole frames; a bone of constant length keeps it in between."""
    points = np.asarray(points, dtype=np.float64)
    parents = [int(p) for p in parents]
    if points.ndim != 3 or points.shape[1] != len(parents):
        raise ValueError("interpolate_tree: points %s do not fit %d parents" % (points.shape, len(parents)))
    i0, i1, w = _bracket(frames, positions)
    out = np.empty((len(w),) + points.shape[1:])
    done = np.zeros(len(parents), dtype=bool)
    order, pending = [], list(range(len(parents)))
    while pending:  # parents before children, whatever order the points come in
        nxt = [n for n in pending if parents[n] < 0 or done[parents[n]]]
        if not nxt:
            raise ValueError("interpolate_tree: parents form a cycle")
        for n in nxt:
            done[n] = True
        order += nxt
        pending = [n for n in pending if not done[n]]
    for n in order:
        p = parents[n]
        if p < 0:
            out[:, n] = (1 - w)[:, None] * points[i0, n] + w[:, None] * points[i1, n]
        else:
            a = points[i0, n] - points[i0, p]
            b = points[i1, n] - points[i1, p]
            out[:, n] = out[:, p] + slerp_vectors(a, b, w)
    return out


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


def interpolate_bones(frames, heads, tails, parents, positions):
    """Bone heads and tails (len(frames), N, 3) sampled at whole `frames` -> (heads, tails) at float
    `positions`, bone by bone (interpolate_tree): a head hangs off its parent's head, a tail off its head."""
    heads = np.asarray(heads, dtype=np.float64)
    n = heads.shape[1]
    tree = [int(p) if p is not None and p >= 0 else -1 for p in parents] + list(range(n))
    out = interpolate_tree(frames, np.concatenate([heads, np.asarray(tails, dtype=np.float64)], axis=1), positions, tree)
    return out[:, :n], out[:, n:]
