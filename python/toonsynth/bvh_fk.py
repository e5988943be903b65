"""A small bpy-free BVH reader and numpy forward kinematics.

Two uses: the add-on validates a file with `read_bvh` before handing it to Blender's importer (clear
one-line errors, and the `Frame Time` the scene's fps must not replace), and tests use
`forward_kinematics` as a reference independent of Blender. The bpy-free command line reads BVH
motions through `rest_bones` / `pose_bones` (the bones Blender's importer would make) instead of
starting Blender.

BVH semantics (as Blender's importer reads them): a joint's local transform is T(p) R, where p is its
position channels if it has any, else its OFFSET, and R = R_c1 R_c2 R_c3 in channel order (degrees).
"""
from dataclasses import dataclass, field

import numpy as np

_AXES = {"x": 0, "y": 1, "z": 2}


class BVHError(ValueError):
    """A BVH file that cannot be read; the message names the file."""


@dataclass
class BVH:
    path: str
    names: list            # joint names, in file order (parents before children)
    parents: list          # parent index per joint, -1 for a root
    offsets: np.ndarray    # (N, 3) OFFSET of each joint
    channels: list         # per joint, channel names as written ("Xposition", "Zrotation", ...)
    end_sites: dict = field(default_factory=dict)  # joint index -> End Site offset
    frame_time: float = 0.0
    motion: np.ndarray = None  # (F, total channels)

    @property
    def fps(self):
        return fps_from_frame_time(self.frame_time)

    @property
    def frame_count(self):
        return self.motion.shape[0]


def fps_from_frame_time(frame_time):
    """Frames per second of a `Frame Time`, snapped to a whole number within 1e-4 (files write 1/120 s
    as .0083333, so output frames at 24 fps land exactly on every 5th source frame)."""
    fps = 1.0 / frame_time
    return float(round(fps)) if abs(fps - round(fps)) <= 1e-4 * fps else fps


def _fail(path, msg):
    raise BVHError("BVH '%s': %s" % (path, msg))


def read_bvh(path):
    """Parse a BVH file (any line endings and whitespace). Raises BVHError naming the file."""
    try:
        with open(path, "r", encoding="utf-8", errors="replace") as f:
            text = f.read()
    except OSError as exc:
        _fail(path, "cannot be read (%s)" % (exc.strerror or exc))
    head, sep, motion_text = text.partition("MOTION")
    if not sep:
        head, sep, motion_text = text.partition("motion")
    tokens = head.split()
    if not tokens or tokens[0].upper() != "HIERARCHY":
        _fail(path, "not a BVH file (no HIERARCHY at the start)")
    if not sep:
        _fail(path, "truncated: no MOTION section")

    names, parents, offsets, channels, end_sites = [], [], [], [], {}
    stack, i, in_end, depth = [], 1, False, 0
    pending = None  # (name, parent) of a joint whose '{' comes next

    def take(n):
        nonlocal i
        if i + n > len(tokens):
            _fail(path, "truncated hierarchy")
        out = tokens[i:i + n]
        i += n
        return out

    while i < len(tokens):
        t = tokens[i]
        i += 1
        u = t.upper()
        if u in ("ROOT", "JOINT"):
            if u == "JOINT" and not stack:
                _fail(path, "JOINT outside any ROOT")
            j = i
            while j < len(tokens) and tokens[j] != "{":
                j += 1
            name = "_".join(tokens[i:j])  # Blender joins names with spaces by '_'
            if not name:
                _fail(path, "a %s without a name" % u)
            if name in names:
                _fail(path, "joint name '%s' appears twice: the hierarchy would be cyclic" % name)
            i = j
            pending = (name, stack[-1] if stack else -1)
        elif u == "END":
            take(1)  # "Site"
            in_end = True
        elif t == "{":
            depth += 1
            if pending is not None:
                names.append(pending[0])
                parents.append(pending[1])
                offsets.append([0.0, 0.0, 0.0])
                channels.append([])
                stack.append(len(names) - 1)
                pending = None
            elif not in_end:
                _fail(path, "'{' without a joint")
        elif t == "}":
            depth -= 1
            if depth < 0:
                _fail(path, "unbalanced braces in HIERARCHY")
            if in_end:
                in_end = False
            else:
                stack.pop()
        elif u == "OFFSET":
            try:
                v = [float(x) for x in take(3)]
            except ValueError:
                _fail(path, "OFFSET with a non-number")
            if in_end:
                end_sites[stack[-1]] = v
            elif stack:
                offsets[stack[-1]] = v
        elif u == "CHANNELS":
            if not stack:
                _fail(path, "CHANNELS outside a joint")
            try:
                n = int(take(1)[0])
            except ValueError:
                _fail(path, "CHANNELS count is not a number")
            chans = take(n)
            for c in chans:
                if len(c) < 2 or c[0].lower() not in _AXES or c[1:].lower() not in ("position", "rotation"):
                    _fail(path, "unknown channel '%s' on joint '%s'" % (c, names[stack[-1]]))
            channels[stack[-1]] = chans
        else:
            _fail(path, "unexpected '%s' in HIERARCHY" % t)
    if depth != 0 or pending is not None:
        _fail(path, "unbalanced braces in HIERARCHY")
    if not names:
        _fail(path, "empty hierarchy: no joints")

    lines = [ln.split() for ln in motion_text.replace("\r", "\n").split("\n")]
    lines = [ln for ln in lines if ln]
    if len(lines) < 2 or lines[0][0].lower() != "frames:" or len(lines[0]) != 2:
        _fail(path, "truncated or malformed MOTION header (expected 'Frames: n')")
    if [w.lower() for w in lines[1][:2]] != ["frame", "time:"] or len(lines[1]) != 3:
        _fail(path, "malformed MOTION header (expected 'Frame Time: t')")
    try:
        frames = int(lines[0][1])
        frame_time = float(lines[1][2])
    except ValueError:
        _fail(path, "MOTION header values are not numbers")
    if frames <= 0:
        _fail(path, "no frames (Frames: %d)" % frames)
    if not 0.0 < frame_time < float("inf"):
        _fail(path, "Frame Time must be a positive finite number, got %g" % frame_time)
    n_ch = sum(len(c) for c in channels)
    data = lines[2:]
    if len(data) < frames:
        _fail(path, "truncated: 'Frames: %d' but %d frame lines" % (frames, len(data)))
    if len(data) > frames:
        _fail(path, "'Frames: %d' but %d frame lines" % (frames, len(data)))
    for k, ln in enumerate(data):
        if len(ln) != n_ch:
            _fail(path, "truncated: frame %d has %d of %d values" % (k, len(ln), n_ch))
    try:
        motion = np.array(data, dtype=np.float64)
    except ValueError:
        _fail(path, "non-numeric value in MOTION data")
    # float() takes "nan" and "inf" (and 1e999 overflows to inf): a pose from those is no pose.
    if not np.isfinite(motion).all():
        k, c = np.argwhere(~np.isfinite(motion))[0]
        owner = np.repeat(np.arange(len(names)), [len(ch) for ch in channels])[c]
        _fail(path, "frame %d: channel %s of joint '%s' is %s, not a finite number"
              % (k, channels[owner][c - sum(len(ch) for ch in channels[:owner])], names[owner], data[k][c]))
    for j, v in [(j, v) for j, v in enumerate(offsets)] + [(j, v) for j, v in end_sites.items()]:
        if not np.isfinite(v).all():
            _fail(path, "OFFSET of joint '%s' is not finite (%s)" % (names[j], " ".join(map(str, v))))
    return BVH(path=path, names=names, parents=parents, offsets=np.array(offsets, dtype=np.float64),
               channels=channels, end_sites=end_sites, frame_time=frame_time, motion=motion)


def _axis_rotations(axis, deg):
    """(F, 3, 3) rotations about one axis by per-frame angles in degrees."""
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    out = np.zeros(a.shape + (3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    k = axis
    out[..., k, k] = 1.0
    out[..., i, i] = c
    out[..., j, j] = c
    out[..., i, j] = -s
    out[..., j, i] = s
    return out


def _forward(bvh, frames=None):
    """World positions (F, N, 3) and world rotations (F, N, 3, 3) of every joint in BVH space."""
    motion = bvh.motion if frames is None else bvh.motion[np.asarray(frames)]
    n_frames = motion.shape[0]
    n = len(bvh.names)
    rot = np.zeros((n_frames, n, 3, 3))
    pos = np.zeros((n_frames, n, 3))
    col = 0
    for j in range(n):
        r = np.broadcast_to(np.eye(3), (n_frames, 3, 3))
        t = np.broadcast_to(bvh.offsets[j], (n_frames, 3)).copy()
        for c in bvh.channels[j]:
            axis = _AXES[c[0].lower()]
            if c[1:].lower() == "position":
                t[:, axis] = motion[:, col]
            else:
                r = r @ _axis_rotations(axis, motion[:, col])
            col += 1
        p = bvh.parents[j]
        if p < 0:
            rot[:, j], pos[:, j] = r, t
        else:
            rot[:, j] = rot[:, p] @ r
            pos[:, j] = pos[:, p] + np.einsum("fij,fj->fi", rot[:, p], t)
    return pos, rot


def forward_kinematics(bvh, frames=None):
    """World positions (F, N, 3) of every joint in BVH space, for frame indices `frames` (default: all)."""
    return _forward(bvh, frames)[0]


def rest_bones(bvh):
    """Rest heads and tails (N, 3) in BVH space of the bones Blender's importer makes, by its rules:
    a bone's tail is its End Site, else its only child's head, else the mean of its children's heads
    (a childless joint: its head); a tail within 0.001 of the head (in the importer's local terms)
    is moved 0.1 up; a still zero-length bone gets its parent's length (or the mean bone length) up."""
    n = len(bvh.names)
    heads = np.zeros((n, 3))
    for j in range(n):
        p = bvh.parents[j]
        heads[j] = bvh.offsets[j] + (heads[p] if p >= 0 else 0.0)
    children = [[c for c in range(n) if bvh.parents[c] == j] for j in range(n)]
    tails, tails_local = heads.copy(), bvh.offsets.copy()
    for j in range(n):
        if j in bvh.end_sites:
            end = np.asarray(bvh.end_sites[j], dtype=np.float64)
            tails[j], tails_local[j] = heads[j] + end, bvh.offsets[j] + end
        elif len(children[j]) == 1:
            c = children[j][0]
            tails[j], tails_local[j] = heads[c], bvh.offsets[j] + bvh.offsets[c]
        elif children[j]:
            tails[j] = heads[children[j]].mean(axis=0)
            tails_local[j] = bvh.offsets[children[j]].mean(axis=0)
        if np.linalg.norm(tails_local[j] - bvh.offsets[j]) <= 0.001:
            tails[j, 1] += 0.1
            tails_local[j, 1] += 0.1
    lengths = np.linalg.norm(tails_local - bvh.offsets, axis=1)
    mean_length = lengths[lengths > 0].mean() if np.any(lengths > 0) else 0.1
    for j in range(n):
        if np.linalg.norm(heads[j] - tails[j]) < 0.001:
            p = bvh.parents[j]
            ofs = bvh.offsets[p] - tails_local[p] if p >= 0 else np.zeros(3)
            if p >= 0 and np.linalg.norm(ofs) > 0:
                tails[j] = tails[j] - ofs
            else:
                tails[j, 1] += mean_length
    return heads, tails


def pose_bones(bvh, frames=None):
    """Posed bone heads and tails (F, N, 3) in Blender's world (bvh_to_blender), as Blender's
    imported armature shows them at action frame 1 + k for BVH frame k: the head at the joint,
    the tail turned with the joint's world rotation."""
    pos, rot = _forward(bvh, frames)
    rest_heads, rest_tails = rest_bones(bvh)
    tails = pos + np.einsum("fnij,nj->fni", rot, rest_tails - rest_heads)
    return bvh_to_blender(pos), bvh_to_blender(tails)


def bvh_to_blender(points, scale=1.0):
    """BVH space (Y up, -Z forward) -> Blender world as the stock importer makes it (Z up): (x, -z, y)."""
    p = np.asarray(points, dtype=np.float64)
    return scale * np.stack([p[..., 0], -p[..., 2], p[..., 1]], axis=-1)


TPOSE_PROBE = 30  # leading frames examined for T-pose reference frames (the add-on's sampling reads as many)


def sample_bvh(bvh, frame_range=None, fps=None, skip_tpose=True):
    """Canonical joints of a BVH motion without Blender, as the add-on's `sampling.sample_joints` makes
    them from the imported armature: action frame 1 + k is BVH frame k; frame_range (first, last)
    action frames (default all); output frames at `fps` (default the file's), interpolated bone by bone
    between whole frames; skip_tpose True / False / a count as there.

    Returns (joints (K, J, 3) Blender world, RigMapping, source_frames (K,) action frames, skipped)."""
    from .canonical import map_rig
    from .resample import interpolate_bones, leading_reference_frames, needed_frames, source_positions
    if isinstance(bvh, str):
        bvh = read_bvh(bvh)
    heads, tails = rest_bones(bvh)
    mapping = map_rig(bvh.names, bvh.parents, bvh_to_blender(heads), bvh_to_blender(tails),
                      rig_name="BVH '%s'" % bvh.path)
    first, last = 1.0, float(bvh.frame_count)
    if frame_range is not None:
        lo, hi = (float(f) for f in frame_range)
        if hi < lo:
            _fail(bvh.path, "frame range (%g, %g): last frame is before the first" % (lo, hi))
        if lo < first - 1e-6 or hi > last + 1e-6:
            _fail(bvh.path, "frame range (%g, %g) is outside the file's frames 1 to %d" % (lo, hi, bvh.frame_count))
        first, last = lo, hi
    out_fps = bvh.fps if fps is None else float(fps)
    if skip_tpose is True:
        start = int(np.ceil(first))
        probe = np.arange(start, min(int(np.floor(last)), start + TPOSE_PROBE) + 1)
        skipped = leading_reference_frames(pose_bones(bvh, probe - 1)[0])
    else:
        skipped = int(skip_tpose or 0)
    if first + skipped > last:
        _fail(bvh.path, "skip_tpose: skipping %d frames leaves nothing of range (%g, %g)" % (skipped, first, last))
    positions = source_positions(first + skipped, last, bvh.fps, out_fps)
    frames = needed_frames(positions)
    h, t = pose_bones(bvh, frames - 1)
    h, t = interpolate_bones(frames, h, t, bvh.parents, positions)
    return mapping.joint_positions(bvh.names, h, t), mapping, positions, skipped
