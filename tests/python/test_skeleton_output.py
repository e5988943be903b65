"""Resampling, T-pose detection, the NPZ skeleton file and the drawing guides (all bpy-free)."""
import numpy as np
import pytest

from toonsynth import _native
from toonsynth.bvh_fk import forward_kinematics, read_bvh
from testdata.bvh_writer import write_bvh
from toonsynth.canonical import CANONICAL_JOINTS, CANONICAL_PARENTS
from toonsynth.drawing_guides import COLORS, render_guide, write_guides
from toonsynth.resample import interpolate, leading_reference_frames, needed_frames, source_positions
from toonsynth.skeleton_file import Skeleton2D, SkeletonFileError, load_skeleton, save_skeleton


def test_source_positions():
    np.testing.assert_allclose(source_positions(1, 344, 120, 24), 1 + 5 * np.arange(69))
    np.testing.assert_allclose(source_positions(1, 195, 30, 24)[:5], [1, 2.25, 3.5, 4.75, 6])
    assert len(source_positions(3, 3, 120, 24)) == 1
    with pytest.raises(ValueError, match="before"):
        source_positions(5, 4, 120, 24)


def test_interpolation_is_exact_on_linear_data():
    pos = source_positions(1, 40, 30, 24)
    frames = needed_frames(pos)
    assert frames[0] == 1 and frames[-1] == 40
    np.testing.assert_array_equal(needed_frames(source_positions(1, 41, 120, 24)), [1, 6, 11, 16, 21, 26, 31, 36, 41])
    values = np.stack([frames * 2.0 + 1, -frames * 1.0], axis=1)[:, None, :]  # (n, 1, 2)
    out = interpolate(frames, values, pos)
    np.testing.assert_allclose(out[:, 0], np.stack([pos * 2 + 1, -pos], axis=1))
    with pytest.raises(ValueError, match="not sampled"):
        interpolate(frames[::2], values[::2], pos)


def test_tpose_detection(tmp_path):
    def leading(**kw):
        b = read_bvh(write_bvh(str(tmp_path / "m.bvh"), "walk", frames=60, **kw))
        return leading_reference_frames(forward_kinematics(b, range(30)))
    assert leading(tpose_first=True) == 1
    assert leading(tpose_first=False) == 0
    b = read_bvh(write_bvh(str(tmp_path / "z.bvh"), "run", frames=60, tpose_first=True))
    b.motion = np.vstack([b.motion[:1], np.zeros_like(b.motion[:1]), b.motion[1:]])  # cmu_07_12's zero frame
    assert leading_reference_frames(forward_kinematics(b, range(30))) == 2


def _skeleton(frames=3, w=320, h=240):
    rng = np.random.default_rng(0)
    joints = rng.uniform([20, 20], [w - 20, h - 20], size=(frames, len(CANONICAL_JOINTS), 2))
    return Skeleton2D(joints=joints, names=CANONICAL_JOINTS, parents=CANONICAL_PARENTS, fps=24, width=w, height=h,
                      source_file="x.bvh", frame_range=(2, 12), source_frames=2 + 5 * np.arange(frames), source_fps=120,
                      projection=np.arange(12.0).reshape(3, 4))


def test_skeleton_file_round_trip(tmp_path):
    skel = _skeleton()
    path = save_skeleton(str(tmp_path / "s.npz"), skel)
    back = load_skeleton(path)
    np.testing.assert_array_equal(back.joints, skel.joints)
    assert back.names == CANONICAL_JOINTS and back.parents == CANONICAL_PARENTS
    assert (back.fps, back.width, back.height, back.source_fps) == (24.0, 320, 240, 120.0)
    assert back.source_file == "x.bvh" and back.frame_range == (2.0, 12.0)
    np.testing.assert_array_equal(back.source_frames, [2, 7, 12])
    np.testing.assert_array_equal(back.projection, skel.projection)
    assert back.joints.dtype == np.float64
    assert list(tmp_path.iterdir()) == [tmp_path / "s.npz"]  # no temporary left behind


def test_skeleton_file_errors(tmp_path):
    with pytest.raises(SkeletonFileError, match="joints: shape"):
        Skeleton2D(joints=np.zeros((3, 18)), names=CANONICAL_JOINTS, parents=CANONICAL_PARENTS, fps=24,
                   width=10, height=10)
    with pytest.raises(SkeletonFileError, match="parents"):
        Skeleton2D(joints=np.zeros((1, 2, 2)), names=["a", "b"], parents=[1, -1], fps=24, width=10, height=10)
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(SkeletonFileError, match="junk.npz.*cannot be read"):
        load_skeleton(str(tmp_path / "junk.npz"))
    np.savez(str(tmp_path / "other.npz"), a=np.zeros(2))
    with pytest.raises(SkeletonFileError, match="other.npz.*not a toonsynth.skeleton2d"):
        load_skeleton(str(tmp_path / "other.npz"))


def test_guide_draws_bones_in_side_colors():
    joints = np.zeros((18, 2))
    joints[:] = [100, 100]
    joints[CANONICAL_JOINTS.index("l_elbow")] = [200, 100]  # a horizontal left upper arm
    joints[CANONICAL_JOINTS.index("l_wrist")] = [200, 100]
    joints[CANONICAL_JOINTS.index("r_elbow")] = [100, 200]  # a vertical right upper arm
    joints[CANONICAL_JOINTS.index("r_wrist")] = [100, 200]
    img = render_guide(joints, CANONICAL_JOINTS, CANONICAL_PARENTS, 256, 256, "FRAME 7")
    assert img.shape == (256, 256, 3) and img.dtype == np.uint8
    blue = np.round(255 * np.array(COLORS["left"]))
    red = np.round(255 * np.array(COLORS["right"]))
    np.testing.assert_allclose(img[100, 150], blue, atol=1)  # pixel centre (150.5, 100.5) lies on the bone
    np.testing.assert_allclose(img[150, 100], red, atol=1)
    assert (img[150, 150] == 255).all() and (img[240, 240] == 255).all()  # background stays white
    assert (img[:20, :80] < 60).any()  # the frame label


def test_write_guides(tmp_path):
    paths = write_guides(_skeleton(frames=3), str(tmp_path / "g"))
    assert [p.rsplit("/", 1)[1] for p in paths] == ["guide_0001.png", "guide_0002.png", "guide_0003.png"]
    assert _native.read_image(paths[2]).shape == (240, 320, 3)


def test_guides_do_not_depend_on_threads(tmp_path):
    skel = _skeleton(frames=4)
    one = write_guides(skel, str(tmp_path / "a"), threads=1)
    many = write_guides(skel, str(tmp_path / "b"), threads=3)
    for p, q in zip(one, many):
        assert open(p, "rb").read() == open(q, "rb").read()
