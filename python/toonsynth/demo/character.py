"""The demo character: layer shapes (signed distance functions in template space), palette, depth
order, followed joints and sub-labels. Shapes are built around the template-pose joints, so every
layer is a body part in the neutral pose; posing warps them (see posing.py)."""
from dataclasses import dataclass, field

import numpy as np

from .rig import GROUND, J

# Pigment transmittances (the colour of a wash at density 1 over white paper).
SKIN = (0.97, 0.76, 0.60)
SHIRT = (0.30, 0.52, 0.80)
STRIPE = (0.99, 0.84, 0.30)
PANTS = (0.42, 0.33, 0.58)
SHOES = (0.62, 0.25, 0.18)
HAT = (0.88, 0.26, 0.22)
EYE = (0.14, 0.11, 0.16)
MOUTH = (0.72, 0.22, 0.24)
FAR_SHADE = (0.72, 0.74, 0.86)  # the far limbs are painted in a darker, cooler shade, as in side-view animation
SLEEVE = (0.38, 0.60, 0.86)      # a little lighter than the shirt, so a sleeve reads over the torso


@dataclass(frozen=True)
class LayerSpec:
    name: str
    follows: tuple                # canonical joints: chain root, [middle], tip
    color: tuple
    granulation: float
    sublabels: tuple = ()         # names; label k = sublabels[k-1]
    sub_colors: tuple = ()
    volume: bool = False          # keeps its area when squashed (widens when shortened)
    bend_gain: float = 0.0        # rubber-hose drag: bend per unit angular speed (stylized frames)
    hangs_from: tuple = None      # (parent layer, joint where they join): a junction of the puppet
    shape: object = field(default=None, compare=False)  # fn(points N x 2, pose J x 2) -> sdf (units of S)


def _round_cone(p, a, b, ra, rb):
    ab = b - a
    t = np.clip(((p - a) @ ab) / max(float(ab @ ab), 1e-12), 0.0, 1.0)
    closest = a + t[:, None] * ab
    return np.linalg.norm(p - closest, axis=1) - (ra + t * (rb - ra))


def _circle(p, c, r):
    return np.linalg.norm(p - c, axis=1) - r


def _unit(v):
    return v / np.linalg.norm(v)


def _torso(p, q):
    pelvis, spine, neck = q[J["pelvis"]], q[J["spine"]], q[J["neck"]]
    return np.minimum.reduce([
        _round_cone(p, pelvis + [0.004, 0.018], spine, 0.072, 0.066),
        _round_cone(p, spine, neck + [0.0, 0.014], 0.066, 0.046),
        _circle(p, spine + [0.016, -0.012], 0.066),          # chest
    ])


def _stripe(p, q):
    pelvis, neck = q[J["pelvis"]], q[J["neck"]]
    axis = _unit(neck - pelvis)
    t = (p - pelvis) @ axis / np.linalg.norm(neck - pelvis)
    return np.maximum(np.maximum(0.50 - t, t - 0.64) * 0.2, _torso(p, q))


def _head(p, q):
    neck, head = q[J["neck"]], q[J["head"]]
    return np.minimum.reduce([
        _circle(p, head, 0.085),
        _circle(p, head + [0.084, 0.014], 0.021),             # nose
        _round_cone(p, neck + [0.0, 0.01], head, 0.026, 0.03),  # neck
    ])


def _eye(p, q):
    return _circle(p, q[J["head"]] + [0.05, 0.0], 0.0135)


def _mouth(p, q):
    head = q[J["head"]]
    return _round_cone(p, head + [0.042, 0.036], head + [0.07, 0.044], 0.0045, 0.0055)  # a smile


def _hat(p, q):
    head = q[J["head"]]
    dome = np.maximum(_circle(p, head + [-0.006, -0.028], 0.09), p[:, 1] - (head[1] - 0.038))
    brim = _round_cone(p, head + [-0.097, -0.04], head + [0.084, -0.04], 0.017, 0.017)
    pompom = _circle(p, head + [-0.026, -0.13], 0.03)
    return np.minimum.reduce([dome, brim, pompom])


def _limb(root, tip, r_root, r_tip):
    def shape(p, q):
        return _round_cone(p, q[J[root]], q[J[tip]], r_root, r_tip)
    return shape


def _forearm(side):
    def shape(p, q):
        elbow, wrist = q[J[side + "_elbow"]], q[J[side + "_wrist"]]
        hand = wrist + 0.02 * _unit(wrist - elbow)
        return np.minimum(_round_cone(p, elbow, wrist, 0.027, 0.021), _circle(p, hand, 0.027))
    return shape


def _shoe(side):
    def shape(p, q):
        ankle, toe = q[J[side + "_ankle"]], q[J[side + "_toe"]]
        along = _unit(toe - ankle)
        heel = ankle - 0.022 * along + [0.0, 0.008]
        tip = toe + 0.008 * along - [0.0, 0.004]
        return np.maximum(_round_cone(p, heel, tip, 0.028, 0.025), p[:, 1] - GROUND)  # flat sole
    return shape


def _shade(color, far):
    return tuple(c * k for c, k in zip(color, FAR_SHADE)) if far else color


def _side_layers(side, far):
    s = side + "_"

    def limb(part, root, tip, color, granulation, bend_gain, hangs_from, shape):
        return LayerSpec(s + part, (s + root, s + tip), _shade(color, far), granulation, bend_gain=bend_gain,
                         hangs_from=hangs_from, shape=shape)
    return {
        "upper_arm": limb("upper_arm", "shoulder", "elbow", SLEEVE, 0.35, 0.5, ("torso", s + "shoulder"),
                          _limb(s + "shoulder", s + "elbow", 0.037, 0.031)),
        "forearm": limb("forearm", "elbow", "wrist", SKIN, 0.12, 0.6, (s + "upper_arm", s + "elbow"), _forearm(side)),
        "thigh": limb("thigh", "hip", "knee", PANTS, 0.3, 0.25, ("torso", s + "hip"),
                      _limb(s + "hip", s + "knee", 0.052, 0.039)),
        "shin": limb("shin", "knee", "ankle", PANTS, 0.3, 0.25, (s + "thigh", s + "knee"),
                     _limb(s + "knee", s + "ankle", 0.037, 0.029)),
        "foot": limb("foot", "ankle", "toe", SHOES, 0.2, 0.0, (s + "shin", s + "ankle"), _shoe(side)),
    }


def layer_specs():
    """The layers, back to front (list index = depth, 0 farthest)."""
    far, near = _side_layers("l", True), _side_layers("r", False)  # facing +x shows the right side
    torso = LayerSpec("torso", ("pelvis", "spine", "neck"), SHIRT, 0.25, ("stripe",), (STRIPE,),
                      volume=True, shape=_torso)
    head = LayerSpec("head", ("neck", "head"), SKIN, 0.12, ("eye", "mouth"), (EYE, MOUTH),
                     volume=True, hangs_from=("torso", "neck"), shape=_head)
    hat = LayerSpec("hat", ("neck", "head"), HAT, 0.25, volume=True, hangs_from=("head", "head"), shape=_hat)
    return [far["forearm"], far["upper_arm"], far["foot"], far["shin"], far["thigh"],
            torso, head, hat,
            near["foot"], near["shin"], near["thigh"], near["forearm"], near["upper_arm"]]


SUBLABEL_SHAPES = {"stripe": _stripe, "eye": _eye, "mouth": _mouth}


def rasterize(shape_fn, pose, size, bbox=None):
    """Coverage of a shape on the size x size template grid (pixel centres), as (coverage, x0, y0)
    cropped to where it is non-zero, or over `bbox` = (x0, y0, x1, y1) when given."""
    if bbox is None:
        # Find the extent on a coarse grid first: the full-resolution evaluation is only done there.
        step = max(size // 64, 1)
        c = (np.arange(0, size, step) + 0.5) / size
        gx, gy = np.meshgrid(c, c)
        sd = shape_fn(np.stack([gx.ravel(), gy.ravel()], 1), pose).reshape(gx.shape)
        ys, xs = np.nonzero(sd < 2.0 * step / size)
        pad = step + int(np.ceil(6 * size / 512))  # the painted edge wobbles a few pixels outward
        bbox = (max(xs.min() * step - pad, 0), max(ys.min() * step - pad, 0),
                min((xs.max() + 1) * step + pad, size), min((ys.max() + 1) * step + pad, size))
    x0, y0, x1, y1 = bbox
    gx, gy = np.meshgrid((np.arange(x0, x1) + 0.5) / size, (np.arange(y0, y1) + 0.5) / size)
    sd = shape_fn(np.stack([gx.ravel(), gy.ravel()], 1), pose).reshape(gx.shape)
    return np.clip(0.5 - sd * size, 0.0, 1.0).astype(np.float32), x0, y0
