import numpy as np
import pytest

from toonsynth import _native, motion_style
from toonsynth.canonical import CANONICAL_JOINTS, CANONICAL_PARENTS


def wiggle(frames, seed):
    """A canonical skeleton standing upright, every bone wiggling smoothly and uniquely over time."""
    rng = np.random.default_rng(seed)
    J = len(CANONICAL_PARENTS)
    t = np.arange(frames)[:, None]
    freq, phase = rng.uniform(0.05, 0.3, J), rng.uniform(0, 6.3, J)
    angle = 0.4 * np.sin(freq * t + phase) + 0.002 * t * rng.uniform(-1, 1, J)
    angle[:, 1:] += np.pi / 2 * np.array([1 if p == 0 else 0 for p in CANONICAL_PARENTS[1:]])
    length = np.tile(rng.uniform(20, 60, J), (frames, 1))
    length[:, 0] = 0
    root = np.stack([200 + 3 * t[:, 0], 300 + 5 * np.sin(0.2 * t[:, 0])], axis=1)
    return _native.forward_kinematics(root, length, angle, CANONICAL_PARENTS)


def test_pose_representation_round_trips_and_wraps():
    x = wiggle(30, 1)
    root, length, angle = _native.pose_representation(x, CANONICAL_PARENTS)
    assert root.shape == (30, 2) and length.shape == angle.shape == (30, 18)
    assert np.all(angle > -np.pi) and np.all(angle <= np.pi)
    np.testing.assert_allclose(_native.forward_kinematics(root, length, angle, CANONICAL_PARENTS), x, atol=1e-9)


def test_identity_transfer_reproduces_the_stylized_source():
    source = wiggle(60, 2)
    stylized = wiggle(60, 3)
    r = motion_style.transfer_style(source, stylized, source, foot_contacts=False)
    np.testing.assert_array_equal(r["best_source"], np.arange(60))
    assert r["vote_source"].shape == (60, 9) and r["vote_source"].dtype == np.int32
    np.testing.assert_array_equal(r["vote_source"][:, 0], np.arange(60))
    np.testing.assert_array_equal(r["vote_weight"][:, 0], 1.0)
    assert np.all(r["vote_source"][:, 1:] == -1)
    np.testing.assert_allclose(r["stylized"], stylized, atol=1e-9)


def test_search_and_vote_wrappers_agree_with_transfer():
    source, target = wiggle(50, 4), wiggle(40, 5)
    best, dist = motion_style.search(source, target)
    src, w = motion_style.vote(best, len(source))
    np.testing.assert_allclose(w.sum(axis=1), 1.0)
    r = motion_style.transfer_style(source, wiggle(50, 6), target, foot_contacts=False)
    np.testing.assert_array_equal(r["best_source"], best)
    np.testing.assert_array_equal(r["vote_source"], src)
    diffs = motion_style.pose_differences(wiggle(50, 6), source)
    blended = _native.blend_voted_differences(diffs, src, w)
    np.testing.assert_allclose(_native.apply_pose_differences(target, CANONICAL_PARENTS, blended), r["stylized"],
                               atol=1e-9)


def test_split_body_and_foot_contacts_run_with_canonical_defaults():
    source, target = wiggle(50, 7), wiggle(40, 8)
    r = motion_style.transfer_style(source, wiggle(50, 9), target, split_body=True)
    assert r["best_source_lower"].shape == (40,)
    assert r["contacts"].ndim == 2 and r["contacts"].shape[1] == 3
    assert motion_style.CANONICAL_LEGS.tolist() == [[10, 11, 12, 13], [14, 15, 16, 17]]
    drift = motion_style.foot_drift(r["stylized"], r["contacts"])
    assert drift.shape == (len(r["contacts"]),)


def test_bad_input_raises_value_error_naming_the_argument():
    source = wiggle(20, 10)
    with pytest.raises(ValueError, match="17 joints"):
        motion_style.search(source, source[:, :17], target_parents=CANONICAL_PARENTS[:17])
    rewired = list(CANONICAL_PARENTS)
    rewired[13] = 11
    with pytest.raises(ValueError, match="topology"):
        motion_style.search(source, source, target_parents=rewired)
    bad = source.copy()
    bad[4, 12, 1] = np.nan
    with pytest.raises(ValueError, match="target: frame 4 joint 12 \\(l_ankle\\) is not finite"):
        motion_style.search(source, bad)
    with pytest.raises(ValueError, match="window_radius"):
        motion_style.search(source, source, window_radius=10)
    with pytest.raises(ValueError, match="source"):
        motion_style.search(source[:, :, :1], source)
    with pytest.raises(ValueError, match="best_source"):
        motion_style.vote(np.array([0, 99]), 20)
    with pytest.raises(ValueError, match="best_source"):
        motion_style.vote(np.array([0.5, 1.0]), 20)
    with pytest.raises(ValueError, match="length_mode"):
        motion_style.transfer_style(source, source, source, length_mode="scale")
    with pytest.raises(ValueError, match="legs"):
        motion_style.transfer_style(source, source, source, legs=[[10, 12, 11, 13]])
    with pytest.raises(ValueError, match="parents"):
        motion_style.search(source, source, parents=[0] * 18)
    with pytest.raises(ValueError, match="legs: the skeleton has no joint names"):
        motion_style.transfer_style(source, source, source, parents=CANONICAL_PARENTS)


def test_cancel_flag_stops_the_search():
    source = wiggle(40, 11)
    flag = _native.CancelFlag()
    flag.set()
    with pytest.raises(_native.Cancelled):
        motion_style.search(source, source, cancel=flag)


def test_progress_is_reported_up_to_one():
    source = wiggle(40, 12)
    seen = []
    motion_style.search(source, wiggle(300, 13), progress=seen.append)
    assert seen and seen[-1] == 1.0 and all(0 <= f <= 1 for f in seen)
    assert seen == sorted(seen)
