"""World-space joint positions of an armature's action, read in bulk and resampled to the output fps.

Per whole source frame, the pose in armature space, then `matrix_world` applied in numpy: read from the
action's curves when the action alone poses the armature (nothing in the scene changes), else
`scene.frame_set` and one `pose.bones.foreach_get` each for heads and tails. Output frames between source frames are
interpolated bone by bone from the neighbouring source frames (each bone turns, its length is kept:
resample.interpolate_bones), so the result does not depend on how Blender interpolates Euler curves
and is the same as the bpy-free BVH path (bvh_fk.sample_bvh). The source frame rate comes from the imported file (see
bvh_import), not from the scene.
"""
import re
from dataclasses import dataclass

import numpy as np

from .bvh_import import SOURCE_FPS
from . import timer_steps
from ..canonical import map_rig
from ..bvh_fk import TPOSE_PROBE
from ..resample import interpolate_bones, leading_reference_frames, needed_frames, source_positions

class SamplingError(ValueError):
    """Bad sampling input; the message is one line naming the armature, action or range."""


@dataclass
class SampledMotion:
    bone_names: list
    heads: np.ndarray          # (K, N, 3) world-space pose bone heads
    tails: np.ndarray          # (K, N, 3) world-space pose bone tails
    source_frames: np.ndarray  # (K,) action frame of each output frame (float)
    fps: float                 # output frame rate
    source_fps: float
    skipped: int               # leading reference frames skipped


def source_fps(armature, action, scene=None):
    """The motion's own frame rate: stored by the BVH import, else the scene's."""
    for idb in (action, armature):
        if idb is not None and SOURCE_FPS in idb:
            return float(idb[SOURCE_FPS])
    scene = scene or _scene()
    return scene.render.fps / scene.render.fps_base


def _scene():
    import bpy
    return bpy.context.scene


def _action_of(armature, action):
    if armature is None or armature.type != "ARMATURE":
        raise SamplingError("armature: %r is not an armature object" % getattr(armature, "name", armature))
    if action is None:
        action = armature.animation_data.action if armature.animation_data else None
    if action is None:
        raise SamplingError("armature '%s' has no action to sample" % armature.name)
    return action


def _check_range(action, frame_range):
    a0, a1 = (float(f) for f in action.frame_range)
    if frame_range is None:
        return a0, a1
    first, last = (float(f) for f in frame_range)
    if last < first:
        raise SamplingError("frame range (%g, %g): last frame is before the first" % (first, last))
    if first < a0 - 1e-6 or last > a1 + 1e-6:
        raise SamplingError("frame range (%g, %g) is outside action '%s' (frames %g to %g)"
                            % (first, last, action.name, a0, a1))
    return first, last


_CHANNELS = {"location": 3, "rotation_quaternion": 4, "rotation_euler": 3, "rotation_axis_angle": 4, "scale": 3}
_BONE_PATH = re.compile(r'pose\.bones\["((?:[^"\\]|\\.)*)"\]\.(\w+)$')


def _action_channels(armature, action):
    """{(bone name, channel): [fcurve or None per index]} when the action alone poses the armature, so
    that its frames can be read without evaluating the scene; else None: constraints, drivers, NLA, a
    parent object, the rest position, a muted curve or any curve other than a pose bone's location,
    rotation or scale leave it to Blender's own evaluation (_PoseReader)."""
    ad = armature.animation_data
    if (armature.parent is not None or len(armature.constraints) or armature.data.pose_position != "POSE"
            or (ad is not None and (len(ad.drivers) or len(ad.nla_tracks)))
            or (armature.data.animation_data is not None and len(armature.data.animation_data.drivers))
            or any(len(pb.constraints) for pb in armature.pose.bones)):
        return None
    channels = {}
    bones = armature.pose.bones
    for fc in action.fcurves:
        m = _BONE_PATH.match(fc.data_path)
        if fc.mute or not fc.is_valid or m is None or m.group(2) not in _CHANNELS:
            return None
        name = m.group(1).replace('\\"', '"').replace("\\\\", "\\")
        if name not in bones or not 0 <= fc.array_index < _CHANNELS[m.group(2)]:
            return None
        channels.setdefault((name, m.group(2)), [None] * _CHANNELS[m.group(2)])[fc.array_index] = fc
    return channels


class _ActionPoseReader:
    """Reads pose bone heads/tails of whole frames from the action's curves, posing the bones as Blender
    does (location, rotation in the bone's mode, scale; the parent's pose and the bone's inherit options by
    Blender's own Bone.convert_local_to_pose). Nothing in the scene changes: from the panel, each frame
    change made Blender redraw and re-accumulate the 3D Viewport (8 passes, each most of a second of the
    interface under software GL) while the job ran."""

    def __init__(self, armature, channels):
        self.arm, self.channels = armature, channels
        self.n = len(armature.pose.bones)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        pass

    def _value(self, pb, channel, frame):
        current = getattr(pb, channel)
        curves = self.channels.get((pb.name, channel))
        if curves is None:
            return tuple(current)
        return tuple(current[i] if fc is None else fc.evaluate(frame) for i, fc in enumerate(curves))

    def _basis(self, pb, frame):
        from mathutils import Euler, Matrix, Quaternion, Vector
        loc, scale = Vector(self._value(pb, "location", frame)), Vector(self._value(pb, "scale", frame))
        mode = pb.rotation_mode
        if mode == "QUATERNION":
            rot = Quaternion(self._value(pb, "rotation_quaternion", frame)).normalized()
        elif mode == "AXIS_ANGLE":
            angle, *axis = self._value(pb, "rotation_axis_angle", frame)
            rot = Quaternion(axis, angle) if Vector(axis).length > 0 else Quaternion()
        else:
            rot = Euler(self._value(pb, "rotation_euler", frame), mode)
        return Matrix.LocRotScale(loc, rot, scale)

    def read_steps(self, frames):
        """Generator: yields after each frame; returns (heads, tails) in world space."""
        pbs = list(self.arm.pose.bones)
        index = {pb.name: i for i, pb in enumerate(pbs)}
        heads = np.empty((len(frames), self.n, 3), dtype=np.float64)
        tails = np.empty_like(heads)
        for i, f in enumerate(frames):
            pose = [None] * self.n
            for j in _parents_first(pbs):
                pb = pbs[j]
                bone, parent = pb.bone, pb.parent
                if parent is None:
                    m = bone.convert_local_to_pose(self._basis(pb, f), bone.matrix_local)
                else:
                    m = bone.convert_local_to_pose(self._basis(pb, f), bone.matrix_local,
                                                   parent_matrix=pose[index[parent.name]],
                                                   parent_matrix_local=parent.bone.matrix_local)
                pose[j] = m
                heads[i, j] = m.translation
                tails[i, j] = m.translation + m.col[1].xyz * bone.length
            yield
        w = np.array(self.arm.matrix_world, dtype=np.float64)
        to_world = lambda p: p @ w[:3, :3].T + w[:3, 3]
        return to_world(heads), to_world(tails)


def _parents_first(pose_bones):
    order, done = [], set()
    pending = list(range(len(pose_bones)))
    index = {pb.name: i for i, pb in enumerate(pose_bones)}
    while pending:
        later = []
        for j in pending:
            parent = pose_bones[j].parent
            if parent is None or index[parent.name] in done:
                order.append(j)
                done.add(j)
            else:
                later.append(j)
        pending = later
    return order


def _pose_reader(armature, action, scene):
    channels = _action_channels(armature, action)
    return _PoseReader(armature, action, scene) if channels is None else _ActionPoseReader(armature, channels)


class _PoseReader:
    """Reads pose bone heads/tails of whole frames in world space, with the action assigned temporarily."""

    def __init__(self, armature, action, scene):
        self.arm, self.action, self.scene = armature, action, scene
        self.n = len(armature.pose.bones)

    def __enter__(self):
        arm = self.arm
        if arm.animation_data is None:
            arm.animation_data_create()
        self.prev_action = arm.animation_data.action
        self.prev_frame = (self.scene.frame_current, self.scene.frame_subframe)
        arm.animation_data.action = self.action
        return self

    def __exit__(self, *exc):
        self.arm.animation_data.action = self.prev_action
        self.scene.frame_set(self.prev_frame[0], subframe=self.prev_frame[1])

    def read_steps(self, frames):
        """Generator: yields after each frame evaluated; returns (heads, tails) in world space."""
        heads = np.empty((len(frames), self.n * 3), dtype=np.float64)
        tails = np.empty_like(heads)
        buf = np.empty(self.n * 3, dtype=np.float32)
        for i, f in enumerate(frames):
            self.scene.frame_set(int(f))
            self.arm.pose.bones.foreach_get("head", buf)
            heads[i] = buf
            self.arm.pose.bones.foreach_get("tail", buf)
            tails[i] = buf
            yield
        m = np.array(self.arm.matrix_world, dtype=np.float64)
        to_world = lambda p: p.reshape(len(frames), self.n, 3) @ m[:3, :3].T + m[:3, 3]
        return to_world(heads), to_world(tails)


def sample_bones(armature, action=None, frame_range=None, fps=None, skip_tpose=True, scene=None):
    """Sample every pose bone of `armature` playing `action` (default: its current one).

    frame_range: (first, last) action frames, inclusive (default: the action's range).
    fps: output frame rate (default: the source's). skip_tpose: True = skip detected leading
    reference frames (T-pose, all-zero frames), False = none, an int = exactly that many.
    A motion sampled just before by presample() with the same arguments is that result.
    """
    scene = scene or _scene()
    done = _PRESAMPLED.get(_key(armature, action, frame_range, fps, skip_tpose, scene))
    if done is not None:
        return done
    return timer_steps.drain(_sample_bones_steps(armature, action, frame_range, fps, skip_tpose, scene))


# The panel samples the armatures from its modal timer in steps, a few frames per tick (Blender data is
# read only on the UI thread, and a whole run's sampling at once stalled the interface for up to 1.6 s);
# the synchronous preparation after it then takes the results from here (the operator clears them).
_PRESAMPLED = {}


def _key(armature, action, frame_range, fps, skip_tpose, scene):
    action = action if action is not None else (armature.animation_data.action if armature.animation_data else None)
    return (armature.name, getattr(action, "name", None), None if frame_range is None else tuple(frame_range),
            None if fps is None else float(fps), skip_tpose, scene.name)


def presample(requests, scene=None):
    """Generator: samples each (armature, action, frame_range, fps, skip_tpose) of `requests` for the
    next sample_bones calls, yielding after each evaluated frame. Closing it restores the scene."""
    scene = scene or _scene()
    for armature, action, frame_range, fps, skip_tpose in requests:
        key = _key(armature, action, frame_range, fps, skip_tpose, scene)
        if key not in _PRESAMPLED:
            _PRESAMPLED[key] = yield from _sample_bones_steps(armature, action, frame_range, fps, skip_tpose, scene)


def clear_presampled():
    _PRESAMPLED.clear()


def _sample_bones_steps(armature, action, frame_range, fps, skip_tpose, scene):
    action = _action_of(armature, action)
    first, last = _check_range(action, frame_range)
    src_fps = source_fps(armature, action, scene)
    out_fps = src_fps if fps is None else float(fps)
    if not out_fps > 0:
        raise SamplingError("fps: must be positive, got %r" % fps)
    names = [b.name for b in armature.pose.bones]
    with _pose_reader(armature, action, scene) as reader:
        if skip_tpose is True:
            probe = np.arange(int(np.ceil(first)), min(int(np.floor(last)), int(np.ceil(first)) + TPOSE_PROBE) + 1)
            skipped = leading_reference_frames((yield from reader.read_steps(probe))[0])
        else:
            skipped = int(skip_tpose or 0)
        if first + skipped > last:
            raise SamplingError("skip_tpose: skipping %d frames leaves nothing of range (%g, %g)"
                                % (skipped, first, last))
        positions = source_positions(first + skipped, last, src_fps, out_fps)
        frames = needed_frames(positions)
        heads, tails = yield from reader.read_steps(frames)
    index = {n: i for i, n in enumerate(names)}
    parents = [index[b.parent.name] if b.parent else -1 for b in armature.pose.bones]
    heads, tails = interpolate_bones(frames, heads, tails, parents, positions)
    return SampledMotion(bone_names=names, heads=heads, tails=tails, source_frames=positions,
                         fps=out_fps, source_fps=src_fps, skipped=skipped)


def rig_mapping(armature):
    """Canonical joint mapping of an armature, from its rest bones in world space."""
    bones = armature.data.bones
    m = np.array(armature.matrix_world, dtype=np.float64)
    heads = np.array([b.head_local for b in bones]).reshape(-1, 3) @ m[:3, :3].T + m[:3, 3]
    tails = np.array([b.tail_local for b in bones]).reshape(-1, 3) @ m[:3, :3].T + m[:3, 3]
    return map_rig([b.name for b in bones], [b.parent.name if b.parent else None for b in bones],
                   heads, tails, rig_name="armature '%s'" % armature.name)


def sample_joints(armature, action=None, frame_range=None, fps=None, skip_tpose=True, scene=None):
    """Canonical joint positions (K, J, 3) in world space, the rig mapping and the sampled motion."""
    _action_of(armature, action)
    mapping = rig_mapping(armature)  # fails before any frame is evaluated
    motion = sample_bones(armature, action, frame_range, fps, skip_tpose, scene)
    return mapping.joint_positions(motion.bone_names, motion.heads, motion.tails), mapping, motion
