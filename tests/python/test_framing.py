"""The framing checks warn of a target that leaves the frame or comes in at another scale (after
retargeting this takes a hand-made skeleton file or a scene camera; the numbers are known here)."""
import numpy as np

from toonsynth.framing import framing_warnings
from toonsynth.skeleton_file import Skeleton2D


def _figure(height, x0=50.0, y0=150.0, frames=4, size=200):
    """A two-joint stick figure `height` px tall standing at (x0, y0)."""
    j = np.zeros((frames, 2, 2))
    j[:, 0] = (x0, y0)
    j[:, 1] = (x0, y0 - height)
    return Skeleton2D(joints=j, names=["pelvis", "head"], parents=[-1, 0], fps=24.0, width=size, height=size)


def test_a_target_at_the_sources_scale_inside_the_frame_gives_no_warning():
    assert framing_warnings(_figure(40.0), {"walk": _figure(42.0, x0=120.0)}) == []


def test_a_target_at_another_scale_is_named_with_its_ratio():
    w = framing_warnings(_figure(40.0), {"big": _figure(100.0, y0=190.0), "fine": _figure(50.0)})
    assert w == ["Target 'big' is 2.5× the source's height on screen: check its scale "
                 "(the painted parts would be stretched to fit)"]


def test_a_target_out_of_the_frame_counts_its_frames():
    away = _figure(40.0)
    away.joints[2:, :, 0] += 500.0  # the last two of four frames walk out of the image
    w = framing_warnings(_figure(40.0), {"away": away})
    assert w == ["Target 'away' leaves the frame in 2 of 4 frames: move it or the camera, or use Automatic "
                 "Side View"]
