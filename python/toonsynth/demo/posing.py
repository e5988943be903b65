"""Posing layers onto a 2D skeleton and compositing them in depth order.

Each layer follows a chain of joints (root, optional middle, tip). Its warp maps the template bone
frame onto the posed one: along the bone it stretches with the bone length, across it keeps its
width (or widens when shortened, for `volume` layers: squash and stretch), and it bends so that the
middle joint gets the pose's offset across the bone (plus an optional extra bend and bulge for
stylized frames).
The warp is written in closed form both ways, so cv2.remap gets an exact inverse map. Joints are
mapped exactly, which keeps neighbouring layers joined.
"""
import cv2
import numpy as np

from .rig import J


class BoneWarp:
    """Template -> posed map of one layer. Joints are J x 2 arrays in pixels."""

    def __init__(self, follows, template_joints, posed_joints, volume=False, bend=0.0, bulge=0.0):
        ids = [J[n] for n in follows]
        self.t = self._frame(template_joints[ids])
        self.p = self._frame(posed_joints[ids])
        ratio = self.p[3] / self.t[3]
        self.cross = ratio ** -0.5 if volume else 1.0
        self.beta_p = self.p[4] + bend
        self.bulge = bulge

    @staticmethod
    def _frame(chain):
        root, tip = chain[0], chain[-1]
        length = max(float(np.linalg.norm(tip - root)), 1e-9)
        e = (tip - root) / length
        n = np.array([-e[1], e[0]])
        u_mid, beta = 0.5, 0.0
        if len(chain) == 3:
            u_mid = float(np.clip((chain[1] - root) @ e / length, 0.1, 0.9))
            beta = float((chain[1] - root) @ n / length)
        return root, e, n, length, beta, u_mid

    def _bump(self, u):
        u_mid = self.t[5]
        uc = np.clip(u, 0.0, 1.0)
        return uc * (1.0 - uc) / (u_mid * (1.0 - u_mid))

    def _across(self, u):
        return self.cross * (1.0 + self.bulge * np.sin(np.pi * np.clip(u, 0.0, 1.0)))

    @staticmethod
    def _local(frame, x, y):
        """(u along the bone in bone lengths, v across it in px) of points in a bone frame."""
        root, e, n, length = frame[:4]
        dx, dy = x - root[0], y - root[1]
        return (dx * e[0] + dy * e[1]) / length, dx * n[0] + dy * n[1]

    @staticmethod
    def _point(frame, u, v):
        """The points at (u, v) of a bone frame."""
        root, e, n, length = frame[:4]
        return (root[0] + u * length * e[0] + v * n[0],
                root[1] + u * length * e[1] + v * n[1])

    def inverse(self, x, y):
        """Template coordinates of posed points (arrays of any shape)."""
        len_t, beta_t, len_p = self.t[3], self.t[4], self.p[3]
        u, v_p = self._local(self.p, x, y)
        f = self._bump(u)
        v = (v_p - self.beta_p * len_p * f) / self._across(u) + beta_t * len_t * f
        return self._point(self.t, u, v)

    def forward(self, x, y):
        """Posed coordinates of template points."""
        len_t, beta_t, len_p = self.t[3], self.t[4], self.p[3]
        u, v = self._local(self.t, x, y)
        f = self._bump(u)
        v_p = (v - beta_t * len_t * f) * self._across(u) + self.beta_p * len_p * f
        return self._point(self.p, u, v_p)


def posed_bbox(warp, coverage, x0, y0, size, margin):
    """Integer (x0, y0, x1, y1) in the size x size frame covering the posed shape of a template
    coverage crop placed at (x0, y0), plus margin pixels (forward-maps a 4-pixel sampling of it)."""
    step = 4
    ys, xs = np.nonzero(coverage[::step, ::step] > 0)
    if len(xs) == 0:
        return (0, 0, 0, 0)
    px, py = warp.forward(x0 + xs * step + step / 2.0, y0 + ys * step + step / 2.0)
    margin = margin + step
    return (int(max(np.floor(px.min() - margin), 0)), int(max(np.floor(py.min() - margin), 0)),
            int(min(np.ceil(px.max() + margin), size)), int(min(np.ceil(py.max() + margin), size)))


def warp_crop(image, x0, y0, warp, bbox, interpolation, displacement=None):
    """Samples a template crop (image placed at x0, y0) through the inverse warp over a frame bbox.
    displacement: optional (dx, dy) arrays over the bbox, added in the frame (an artist's wobble)."""
    bx0, by0, bx1, by1 = bbox
    gx, gy = np.meshgrid(np.arange(bx0, bx1) + 0.5, np.arange(by0, by1) + 0.5)
    if displacement is not None:
        gx, gy = gx + displacement[0], gy + displacement[1]
    tx, ty = warp.inverse(gx, gy)
    # remap samples pixel centres at integer coordinates: shift from corner-origin coordinates.
    map_x = (tx - x0 - 0.5).astype(np.float32)
    map_y = (ty - y0 - 0.5).astype(np.float32)
    return cv2.remap(image, map_x, map_y, interpolation, borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def composite(layers, size):
    """Straight-alpha 'over' of RGBA crops [(rgba float32 h x w x 4, x0, y0)], back to front.
    Returns a size x size x 4 float32 image with straight alpha."""
    out = np.zeros((size, size, 4), np.float32)
    if not layers:
        return out
    # Work on the union of the crops only: the character covers a small part of the frame.
    ux0 = min(x0 for _, x0, _ in layers)
    uy0 = min(y0 for _, _, y0 in layers)
    ux1 = max(x0 + rgba.shape[1] for rgba, x0, _ in layers)
    uy1 = max(y0 + rgba.shape[0] for rgba, _, y0 in layers)
    premult = np.zeros((uy1 - uy0, ux1 - ux0, 3), np.float32)
    alpha = np.zeros((uy1 - uy0, ux1 - ux0), np.float32)
    for rgba, x0, y0 in layers:
        h, w = rgba.shape[:2]
        a = rgba[..., 3]
        sl = (slice(y0 - uy0, y0 - uy0 + h), slice(x0 - ux0, x0 - ux0 + w))
        premult[sl] = rgba[..., :3] * a[..., None] + premult[sl] * (1.0 - a[..., None])
        alpha[sl] = a + alpha[sl] * (1.0 - a)
    out[uy0:uy1, ux0:ux1, :3] = premult / np.maximum(alpha, 1e-6)[..., None]
    out[uy0:uy1, ux0:ux1, 3] = alpha
    return out


def over_paper(rgba, paper_rgb):
    a = rgba[..., 3:4]
    return rgba[..., :3] * a + paper_rgb * (1.0 - a)


def render_skeleton_only(puppet, joints, size):
    """The plain skeleton-driven render: every painted template layer posed rigidly (bones stretch
    along their length, no stylization) onto joints (J x 2 px) and composited. Returns RGBA float32."""
    crops = []
    for layer in puppet.layers:
        warp = BoneWarp(layer.spec.follows, puppet.joints, joints)
        bbox = posed_bbox(warp, layer.rgba[..., 3], layer.x0, layer.y0, size, 2)
        if bbox[2] <= bbox[0] or bbox[3] <= bbox[1]:
            continue
        crops.append((warp_crop(layer.rgba, layer.x0, layer.y0, warp, bbox, cv2.INTER_LINEAR), bbox[0], bbox[1]))
    return composite(crops, size)
