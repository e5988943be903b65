"""Motion style transfer (paper 3.2, Fig. 6-7): window search, vote, pose differences P_p, planted feet.

Thin wrappers over the native stage with the canonical joint set (``canonical.py``) as the default
skeleton. Animations are ``F x J x 2`` float64 arrays in output pixels (x right, y down). See
docs/motion.md.
"""
import numpy as np

from . import _native
from .canonical import CANONICAL_JOINTS, CANONICAL_PARENTS

# The native structs' defaults (motion.hpp), read once: N [paper] and the planted-foot thresholds.
_SEARCH, _FEET, _TRANSFER = _native.SearchOptions(), _native.FootContactOptions(), _native.StyleTransferOptions()
WINDOW_RADIUS = _SEARCH.window_radius

_LEG_NAMES = (("l_hip", "l_knee", "l_ankle", "l_toe"), ("r_hip", "r_knee", "r_ankle", "r_toe"))
# Sub-skeleton matching: the halves share pelvis and spine, where their differences are blended.
_UPPER_NAMES = ("pelvis", "spine", "neck", "head", "l_shoulder", "l_elbow", "l_wrist",
                "r_shoulder", "r_elbow", "r_wrist")
_LOWER_NAMES = ("pelvis", "spine") + _LEG_NAMES[0] + _LEG_NAMES[1]

CANONICAL_LEGS = np.array([[CANONICAL_JOINTS.index(n) for n in leg] for leg in _LEG_NAMES], np.int32)
CANONICAL_UPPER_JOINTS = [CANONICAL_JOINTS.index(n) for n in _UPPER_NAMES]
CANONICAL_LOWER_JOINTS = [CANONICAL_JOINTS.index(n) for n in _LOWER_NAMES]


def _skeleton(parents, names):
    """(parents, names): the canonical skeleton unless parents are given."""
    if parents is None:
        return list(CANONICAL_PARENTS), list(CANONICAL_JOINTS) if names is None else names
    return list(parents), names


def _indices_by_name(names, wanted, what):
    """Joint indices of `wanted` names in `names`."""
    if names is None:
        raise ValueError(f"{what}: the skeleton has no joint names to find them by; pass {what} explicitly")
    names = list(names)
    missing = [n for n in wanted if n not in names]
    if missing:
        raise ValueError(f"{what}: the skeleton has no joints named {', '.join(missing)}; pass {what} explicitly")
    return [names.index(n) for n in wanted]


def search(source, target, *, parents=None, names=None, target_parents=None, target_names=None,
           window_radius=WINDOW_RADIUS, cyclic_source=_SEARCH.cyclic_source, joint_weights=None, window_weights=None,
           progress=None, cancel=None):
    """Best source frame for every target frame: ``(best_source (T,) int32, distance (T,) px^2)``.

    The target skeleton defaults to the source's. ``joint_weights`` (J,) and ``window_weights``
    (2N+1,) default to ones [paper].
    """
    parents, names = _skeleton(parents, names)
    target_parents = parents if target_parents is None else list(target_parents)
    target_names = names if target_names is None and target_parents == parents else target_names
    return _native.motion_search(source, parents, target, target_parents, source_names=names,
                                 target_names=target_names, window_radius=window_radius,
                                 cyclic_source=cyclic_source, joint_weights=joint_weights,
                                 window_weights=window_weights, progress=progress, cancel=cancel)


def vote(best_source, source_frames, *, window_radius=WINDOW_RADIUS, cyclic_source=_SEARCH.cyclic_source, taper=False):
    """Weighted source frames per target frame: ``(source (T, 2N+1) int32, weight (T, 2N+1))``.

    Rows are sorted by weight (descending), padded with source -1 and weight 0; weights sum to 1.
    """
    return _native.motion_vote(np.asarray(best_source), int(source_frames), window_radius=window_radius,
                               cyclic_source=cyclic_source, taper=taper)


def pose_differences(stylized, original, *, parents=None):
    """P_p = S_p - S_o per frame: dict of d_root (F,2), d_length, length_ratio, d_angle (F,J)."""
    return _native.pose_differences(stylized, original, _skeleton(parents, None)[0])


def detect_foot_contacts(frames, *, parents=None, names=None, legs=None, max_speed=_FEET.max_speed,
                         max_height=_FEET.max_height, min_frames=_FEET.min_frames, ground_radius=_FEET.ground_radius):
    """Planted-foot phases ``(P, 3)`` int32 rows ``(leg, first, last)``; ``legs`` (L, 4) hip, knee, ankle, toe.
    Heights are taken above the local ground: the lowest foot point within ``ground_radius`` leg lengths
    horizontally."""
    parents, names = _skeleton(parents, names)
    legs = _legs(legs, names)
    return _native.detect_foot_contacts(frames, parents, legs, max_speed=max_speed, max_height=max_height,
                                        min_frames=min_frames, ground_radius=ground_radius)


def foot_drift(frames, contacts, *, legs=None, names=CANONICAL_JOINTS):
    """Per contact phase: the largest distance (px) of ankle or toe from its position at the phase start."""
    return _native.foot_drift(frames, contacts, _legs(legs, names))


def _legs(legs, names):
    if legs is not None:
        return np.asarray(legs)
    return np.array([_indices_by_name(names, leg, "legs") for leg in _LEG_NAMES], np.int32)


def transfer_style(source, source_stylized, target, *, parents=None, names=None, target_parents=None,
                   target_names=None, window_radius=WINDOW_RADIUS, cyclic_source=_SEARCH.cyclic_source,
                   joint_weights=None, window_weights=None, taper=False, length_mode="difference", root_scale=1.0,
                   min_length=1e-6, foot_contacts=_TRANSFER.foot_contacts, legs=None, max_speed=_FEET.max_speed,
                   max_height=_FEET.max_height, min_frames=_FEET.min_frames, ground_radius=_FEET.ground_radius,
                   max_stretch=_FEET.max_stretch, split_body=_TRANSFER.split_body, upper_joints=None, lower_joints=None,
                   progress=None, cancel=None):
    """Stylize the target motion T_o with the source pair S_o (``source``), S_p (``source_stylized``).

    Search + vote, blend of the voted P_p (angles circularly), applied to the target (Fig. 7); then,
    with ``foot_contacts`` (default on), feet planted in the target stay planted in the result.
    ``length_mode='ratio'`` (with ``root_scale``) is for a target rig of another scale.
    ``split_body`` matches upper and lower body separately (joint sets default to the canonical
    halves, sharing pelvis and spine). Returns the native dict: stylized (T,J,2), best_source,
    distance, vote_source, vote_weight, contacts (P,3), and *_lower entries with split_body.
    """
    parents, names = _skeleton(parents, names)
    target_parents = parents if target_parents is None else list(target_parents)
    target_names = names if target_names is None and target_parents == parents else target_names
    legs = _legs(legs, target_names) if foot_contacts else np.zeros((0, 4), np.int32)
    if split_body:
        upper_joints = _indices_by_name(names, _UPPER_NAMES, "upper_joints") if upper_joints is None else upper_joints
        lower_joints = _indices_by_name(names, _LOWER_NAMES, "lower_joints") if lower_joints is None else lower_joints
    return _native.transfer_motion_style(
        source, source_stylized, parents, target, target_parents, source_names=names, target_names=target_names,
        window_radius=window_radius, cyclic_source=cyclic_source, joint_weights=joint_weights,
        window_weights=window_weights, taper=taper, length_mode=length_mode, root_scale=root_scale,
        min_length=min_length, foot_contacts=foot_contacts, legs=legs, max_speed=max_speed,
        max_height=max_height, min_frames=min_frames, ground_radius=ground_radius, max_stretch=max_stretch,
        split_body=split_body,
        upper_joints=list(upper_joints or []), lower_joints=list(lower_joints or []), progress=progress,
        cancel=cancel)


def plant_feet(target, stylized, *, ground_travel=None, parents=None, names=None, legs=None,
               max_speed=_FEET.max_speed, max_height=_FEET.max_height, min_frames=_FEET.min_frames,
               ground_radius=_FEET.ground_radius, max_stretch=_FEET.max_stretch, blend_frames=_FEET.blend_frames,
               reach_tolerance=0.02, reach_passes=40):
    """Feet planted in the target stay planted in the stylized result, in the ground frame:
    ``(stylized (T, J, 2), contacts (P, 3))``.

    ground_travel (T, 2) px: how far the ground has moved under the figure by each frame (an in-place
    motion: the pelvis travel that was removed). Contacts are found on the target (height above the
    local ground, speed, per foot) and pinned on the stylized motion with that travel added back, so on
    a treadmill a planted foot moves with the ground, exactly at its speed (in screen space a fast
    in-place walk has no slow feet to find). The native solve reaches each pin by two-bone IK, the leg
    lengthened by up to `max_stretch` (a fraction of thigh + shin); the foot leaves and lands moving as
    the target's own foot does and makes up the pins' gap mid-swing in proportion to its speed
    (docs/motion.md). Where the leg still cannot reach, the pelvis, and the body with it, moves by the
    shortfall (mean over the planted feet of that frame, eased in and out over `blend_frames` frames)
    and the IK runs again, until no leg misses by more than `reach_tolerance` px."""
    parents, names = _skeleton(parents, names)
    legs = _legs(legs, names)
    target = np.asarray(target, np.float64)
    stylized = np.asarray(stylized, np.float64)
    travel = np.zeros((len(target), 1, 2)) if ground_travel is None else np.asarray(ground_travel, np.float64)[:, None, :]
    grounded_target = target + travel
    contacts = _native.detect_foot_contacts(grounded_target, parents, legs, max_speed=max_speed,
                                            max_height=max_height, min_frames=min_frames, ground_radius=ground_radius)
    grounded = stylized + travel
    if len(contacts) == 0:
        return stylized.copy(), contacts
    planted = grounded
    ankles = legs[:, 2]
    for _ in range(reach_passes):
        planted, goal, pinned = _native.keep_feet_planted(grounded, grounded_target, parents, contacts, legs,
                                                          max_stretch=max_stretch)
        # What the legs still miss where they are posed (planted or easing), mean over the legs.
        miss = np.where(pinned[:, :, None], goal - planted[:, ankles], 0.0)
        count = pinned.sum(axis=1)
        short = miss.sum(axis=1) / np.maximum(count, 1)[:, None]
        held = np.flatnonzero(count)
        for f in range(len(short)):  # eased in and out: no jump of the body where the legs let go
            if count[f] == 0 and len(held):
                near = held[np.argmin(np.abs(held - f))]
                short[f] = max(0.0, 1 - abs(f - near) / (blend_frames + 1.0)) * short[near]
        if np.abs(short).max() <= reach_tolerance:
            break
        grounded = grounded + short[:, None, :]  # move the pelvis (and the body above the legs) to reach
    return planted - travel, contacts
