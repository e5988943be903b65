"""World points -> output pixels (x right, y down, origin at the top-left corner of the image), bpy-free.

A projection is a 3x4 homogeneous matrix: [x w, y w, w] = P [p, 1]. `auto_side_projection` is the
automatic orthographic side view that frames every given motion at once, so a source and its targets
share one camera; the add-on adds projection through a scene camera (addon/blender/projection.py).
"""
import numpy as np

from .canonical import CANONICAL_JOINTS


class ProjectionError(ValueError):
    pass


class Projection:
    def __init__(self, matrix, width, height, kind):
        self.matrix = np.asarray(matrix, dtype=np.float64).reshape(3, 4)
        self.width, self.height, self.kind = int(width), int(height), kind

    def project(self, points):
        """(..., 3) world points -> (..., 2) pixels."""
        p = np.asarray(points, dtype=np.float64)
        h = p @ self.matrix[:, :3].T + self.matrix[:, 3]
        w = h[..., 2:3]
        if np.any(w <= 0):
            raise ProjectionError("%s camera: some points are behind the camera" % self.kind)
        return h[..., :2] / w


def check_resolution(width, height):
    if int(width) < 1 or int(height) < 1:
        raise ProjectionError("resolution: %rx%r must be positive" % (width, height))


def remove_travel(joints):
    """Canonical joints (K, J, 3) with the pelvis' horizontal (world XY) travel since frame 0 removed."""
    joints = np.asarray(joints, dtype=np.float64)
    travel = joints[:, :1, :].copy() - joints[:1, :1, :]
    travel[..., 2] = 0.0
    return joints - travel


def side_view_axis(joint_sets):
    """Unit horizontal axis from the body's right to its left, averaged over all frames of all motions."""
    li, ri = CANONICAL_JOINTS.index("l_hip"), CANONICAL_JOINTS.index("r_hip")
    # Summed per motion first: the motions may have different frame counts.
    lat = sum((np.asarray(j)[:, li] - np.asarray(j)[:, ri]).sum(axis=0) for j in joint_sets)
    lat[2] = 0.0
    n = np.linalg.norm(lat)
    return lat / n if n > 1e-12 else np.array([1.0, 0.0, 0.0])


def auto_side_projection(joint_sets, width, height, margin=0.1, side="right"):
    """Orthographic side view (world Z up) framing all points of all `joint_sets` ((K, J, 3) canonical
    joints each) with `margin` (fraction of the image on each side). side: the body side the camera
    looks at; 'right' makes a forward-moving character move to the right of the image."""
    check_resolution(width, height)
    if not 0.0 <= margin < 0.5:
        raise ProjectionError("margin: %r must be in [0, 0.5)" % margin)
    if side not in ("right", "left"):
        raise ProjectionError("side: %r is not 'right' or 'left'" % side)
    sets = [np.asarray(j, dtype=np.float64) for j in joint_sets]
    if not sets or any(j.ndim != 3 or j.shape[1:] != (len(CANONICAL_JOINTS), 3) or j.shape[0] == 0 for j in sets):
        raise ProjectionError("joint_sets: need one or more (K, %d, 3) arrays" % len(CANONICAL_JOINTS))
    view = side_view_axis(sets) * (1.0 if side == "right" else -1.0)
    up = np.array([0.0, 0.0, 1.0])
    right = np.cross(view, up)
    pts = np.concatenate([j.reshape(-1, 3) for j in sets])
    u, v = pts @ right, pts @ up
    du, dv = max(np.ptp(u), 1e-9), max(np.ptp(v), 1e-9)
    s = min(width * (1 - 2 * margin) / du, height * (1 - 2 * margin) / dv)
    uc, vc = 0.5 * (u.min() + u.max()), 0.5 * (v.min() + v.max())
    matrix = np.zeros((3, 4))
    matrix[0, :3], matrix[0, 3] = s * right, width / 2.0 - s * uc
    matrix[1, :3], matrix[1, 3] = -s * up, height / 2.0 + s * vc
    matrix[2, 3] = 1.0
    return Projection(matrix, width, height, "auto side")
