"""Checks of projected motions before anything is rendered: a target that leaves the frame, or comes
in at another scale than the source (another unit or rig size: the exemplar's painted limbs would be
stretched onto it), renders frames that are empty or wrong without failing. These are warnings: the
run goes on, the artist decides."""
import numpy as np

# A target is "at another scale" when its figure is this much taller or shorter than the source's.
SCALE_TOLERANCE = 1.5


def figure_height(joints):
    """Median over frames of the skeleton's vertical extent in pixels (joints (F, J, 2))."""
    j = np.asarray(joints, np.float64)
    extent = np.nanmax(j[..., 1], axis=1) - np.nanmin(j[..., 1], axis=1)
    return float(np.nanmedian(extent))


def frames_outside(joints, width, height):
    """Number of frames with a joint outside the image."""
    j = np.asarray(joints, np.float64)
    out = (j[..., 0] < 0) | (j[..., 0] >= width) | (j[..., 1] < 0) | (j[..., 1] >= height)
    return int(out.any(axis=1).sum())


def framing_warnings(source, targets):
    """One line per problem. source: Skeleton2D; targets: {name: Skeleton2D}."""
    warnings = []
    ref = figure_height(source.joints)
    for name, skel in [("source", source)] + sorted(targets.items()):
        n = len(skel.joints)
        outside = frames_outside(skel.joints, skel.width, skel.height)
        if outside:
            who = "Source" if skel is source else "Target '%s'" % name
            warnings.append("%s leaves the frame in %d of %d frames: move it or the camera, or use Automatic "
                            "Side View" % (who, outside, n))
        if skel is not source and ref > 0:
            ratio = figure_height(skel.joints) / ref
            if ratio > SCALE_TOLERANCE or ratio < 1.0 / SCALE_TOLERANCE:
                warnings.append("Target '%s' is %.1f× the source's height on screen: check its scale "
                                "(the painted parts would be stretched to fit)" % (name, ratio))
    return warnings
