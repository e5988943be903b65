"""The 2D skeletal animation file (NPZ) the rest of the pipeline reads; see docs/skeleton-format.md."""
import os
import zipfile
import zlib
from dataclasses import dataclass, field

import numpy as np

from .atomic_file import write_atomic

FORMAT = "toonsynth.skeleton2d"
VERSION = 2  # 2 added the optional world_joints and retarget_* fields; version 1 files still load


class SkeletonFileError(ValueError):
    pass


@dataclass
class Skeleton2D:
    """joints (F, J, 2) float64 output pixels (x right, y down); names (J); parents (J, -1 root); fps."""
    joints: np.ndarray
    names: list
    parents: list
    fps: float
    width: int
    height: int
    source_file: str = ""
    frame_range: tuple = (0.0, 0.0)        # first and last source (action) frame covered
    source_frames: np.ndarray = None       # (F,) source frame of each output frame
    source_fps: float = 0.0
    projection: np.ndarray = field(default_factory=lambda: np.full((3, 4), np.nan))  # world -> pixels
    in_place: bool = False                 # the pelvis' horizontal travel was removed before projecting
    world_joints: np.ndarray = None        # (F, J, 3) retargeted world joints (Z up), travel kept; None if unknown
    retarget_scale: float = 1.0            # the root trajectory's scale onto the source (source/target legs)
    retarget_heading: float = 0.0          # degrees turned about the vertical onto the source's facing
    retarget_offset: np.ndarray = field(default_factory=lambda: np.zeros(3))  # start pelvis moved by (world)

    def __post_init__(self):
        try:
            self.joints = np.asarray(self.joints, dtype=np.float64)
        except (TypeError, ValueError):
            raise SkeletonFileError("joints: must be numbers") from None
        self.names = [str(n) for n in self.names]
        try:
            self.parents = [int(p) for p in self.parents]
        except (TypeError, ValueError):
            raise SkeletonFileError("parents: must be integer joint indices") from None
        if self.joints.ndim != 3 or self.joints.shape[2] != 2:
            raise SkeletonFileError("joints: shape %s, expected (F, J, 2)" % (self.joints.shape,))
        f, j = self.joints.shape[:2]
        if len(self.names) != j or len(self.parents) != j:
            raise SkeletonFileError("names/parents: %d/%d entries for %d joints"
                                    % (len(self.names), len(self.parents), j))
        if any(not (-1 <= p < k) for k, p in enumerate(self.parents)):
            raise SkeletonFileError("parents: each parent must come before its joint (or be -1)")
        if not np.all(np.isfinite(self.joints)):
            k, jj = np.argwhere(~np.isfinite(self.joints).all(axis=2))[0]
            raise SkeletonFileError("joints: frame %d, joint '%s' is not finite (%s)"
                                    % (k, self.names[jj], self.joints[k, jj].tolist()))
        if not self.fps > 0 or int(self.width) < 1 or int(self.height) < 1:
            raise SkeletonFileError("fps/width/height: must be positive")
        self.width, self.height, self.fps = int(self.width), int(self.height), float(self.fps)
        self.source_frames = (np.arange(f, dtype=np.float64) if self.source_frames is None
                              else np.asarray(self.source_frames, dtype=np.float64).reshape(f))
        self.frame_range = tuple(float(x) for x in self.frame_range)
        self.projection = np.asarray(self.projection, dtype=np.float64).reshape(3, 4)
        if self.world_joints is not None:
            self.world_joints = np.asarray(self.world_joints, dtype=np.float64)
            if self.world_joints.shape != (f, j, 3) or not np.all(np.isfinite(self.world_joints)):
                raise SkeletonFileError("world_joints: shape %s, expected finite (%d, %d, 3)"
                                        % (self.world_joints.shape, f, j))
        self.retarget_scale, self.retarget_heading = float(self.retarget_scale), float(self.retarget_heading)
        self.retarget_offset = np.asarray(self.retarget_offset, dtype=np.float64).reshape(3)


def save_skeleton(path, skel):
    """Write atomically (temporary file, then rename): a reader never sees half a file."""
    path = os.fspath(path)
    arrays = dict(format=np.array(FORMAT), version=np.array(VERSION), joints=skel.joints,
                        names=np.array(skel.names, dtype=str), parents=np.array(skel.parents, dtype=np.int32),
                        fps=np.array(skel.fps), width=np.array(skel.width), height=np.array(skel.height),
                        source_file=np.array(skel.source_file), frame_range=np.array(skel.frame_range),
                        source_frames=skel.source_frames, source_fps=np.array(float(skel.source_fps)),
                        projection=skel.projection, in_place=np.array(bool(skel.in_place)),
                        retarget_scale=np.array(skel.retarget_scale), retarget_heading=np.array(skel.retarget_heading),
                        retarget_offset=skel.retarget_offset,
                        **({} if skel.world_joints is None else {"world_joints": skel.world_joints}))

    def write(tmp):
        with open(tmp, "wb") as f:  # a file object: np.savez adds no suffix
            np.savez_compressed(f, **arrays)
    return write_atomic(path, write, verify=load_skeleton)


def load_skeleton(path):
    path = os.fspath(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            d = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error) as exc:  # truncated or not an NPZ
        raise SkeletonFileError("skeleton file '%s': cannot be read (%s)" % (
            path, str(exc).splitlines()[0] if str(exc) else "truncated or not an NPZ file")) from None
    missing = [k for k in ("format", "version", "joints", "names", "parents", "fps", "width", "height", "source_file",
                           "frame_range", "source_frames", "source_fps", "projection", "in_place") if k not in d]
    if str(d.get("format", "")) != FORMAT:
        raise SkeletonFileError("skeleton file '%s': not a %s file" % (path, FORMAT))
    if "version" not in d or d["version"].shape != () or d["version"].dtype.kind not in "iu":
        raise SkeletonFileError("skeleton file '%s': 'version' must be an integer" % path)
    if int(d["version"]) > VERSION:
        raise SkeletonFileError("skeleton file '%s': version %d is newer than this reader (%d)"
                                % (path, int(d["version"]), VERSION))
    if missing:
        raise SkeletonFileError("skeleton file '%s': missing %s" % (path, ", ".join(missing)))
    try:
        return Skeleton2D(joints=d["joints"], names=list(d["names"]), parents=list(d["parents"]),
                          fps=float(d["fps"]), width=int(d["width"]), height=int(d["height"]),
                          source_file=str(d["source_file"]), frame_range=tuple(d["frame_range"]),
                          source_frames=d["source_frames"], source_fps=float(d["source_fps"]),
                          projection=d["projection"], in_place=bool(d["in_place"]),
                          world_joints=d.get("world_joints"), retarget_scale=float(d.get("retarget_scale", 1.0)),
                          retarget_heading=float(d.get("retarget_heading", 0.0)),
                          retarget_offset=d.get("retarget_offset", np.zeros(3)))
    except SkeletonFileError as exc:
        raise SkeletonFileError("skeleton file '%s': %s" % (path, exc)) from None
    except (TypeError, ValueError) as exc:  # a field of the wrong kind: text where numbers belong, ...
        raise SkeletonFileError("skeleton file '%s': a field has the wrong type or shape (%s)" % (path, exc)) from None
