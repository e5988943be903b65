"""Create a template puppet from one exemplar frame's layers and the source skeleton at that frame.

The user names only which joints each layer follows (defaults by body-part name below); attachments
are the projected joint positions, junctions are placed where two layers that follow a shared joint
meet near it. The exemplar frame's canvas becomes the template canvas.
"""
import re

import cv2
import numpy as np

from .canonical import CANONICAL_JOINTS, CANONICAL_PARENTS

# Body part (matched in the layer name) -> joints it follows; "{s}" is the side prefix l_/r_.
# Order matters: the first pattern that matches wins ("upper_arm" before "arm").
DEFAULT_FOLLOWS = [
    (r"upper_?arm", ["{s}shoulder", "{s}elbow"]),
    (r"fore_?arm|lower_?arm|arm", ["{s}elbow", "{s}wrist"]),
    (r"hand", ["{s}wrist"]),
    (r"thigh|upper_?leg|leg_?top", ["{s}hip", "{s}knee"]),
    (r"shin|lower_?leg|leg_?bottom|calf|leg", ["{s}knee", "{s}ankle"]),
    (r"foot|boot|shoe", ["{s}ankle", "{s}toe"]),
    (r"head|hat|hair|face", ["neck", "head"]),
    (r"torso|body|chest|trunk|skirt|pelvis", ["pelvis", "spine", "neck"]),
]


class PuppetError(ValueError):
    """Bad puppet input; the message names the layer, joint or file."""


def joint_index(name, joints=CANONICAL_JOINTS):
    try:
        return joints.index(name)
    except ValueError:
        raise PuppetError(f"joint '{name}': the rig has no such joint (joints: {', '.join(joints)})") from None


def _side(name):
    n = name.lower()
    if re.search(r"(^|[_\-. ])(l|left)([_\-. ]|$)", n) or n.startswith("left"):
        return "l_"
    if re.search(r"(^|[_\-. ])(r|right)([_\-. ]|$)", n) or n.startswith("right"):
        return "r_"
    return None


def default_follows(layer_name):
    """The joints a layer named like a usual body part follows, or None when the name says nothing."""
    n = layer_name.lower()
    for pattern, joints in DEFAULT_FOLLOWS:
        if re.search(pattern, n):
            needs_side = any("{s}" in j for j in joints)
            side = _side(layer_name)
            if needs_side and side is None:
                return None
            return [j.format(s=side or "") for j in joints]
    return None


def _alpha_mask(rgba):
    return rgba[..., 3] > 0


def _covers(mask, p):
    x, y = int(np.floor(p[0])), int(np.floor(p[1]))
    return 0 <= y < mask.shape[0] and 0 <= x < mask.shape[1] and bool(mask[y, x])


def find_junctions(layers, follows, joints, radius=None, grow_px=3, parents=CANONICAL_PARENTS, progress=None):
    """Junctions between layers that meet near a joint they share: a joint both follow, or the root
    joint (first named) of a child layer lying within radius/2 of its parent layer, one that follows
    an ancestor of that joint (the upper arm's shoulder at the torso's edge).

    layers: list of (name, rgba); follows: name -> joint names; joints: (J, 2) at the exemplar frame.
    Returns [(layer_a, layer_b, (x, y), (x, y))]: the point is the joint itself when it lies where
    both (slightly grown) masks meet, else the meeting pixel nearest to it within `radius` px
    (default 2.5 % of the canvas size: parts scale with the canvas).
    progress(fraction, text), when given, is called after each layer's masks and each layer's pairs.
    """
    if radius is None:
        radius = 0.025 * max(layers[0][1].shape[:2])
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * grow_px + 1, 2 * grow_px + 1))
    steps = 2 * len(layers)
    grown, dist = [], []
    for i, (name, rgba) in enumerate(layers):
        mask = _alpha_mask(rgba)
        grown.append(cv2.dilate(mask.astype(np.uint8), kernel) > 0)
        # Distance of every pixel to the layer's mask.
        dist.append(cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, 5))
        if progress:
            progress((i + 1) / steps, "outline of layer %d of %d (%s)" % (i + 1, len(layers), name))

    def near(layer, p):
        x, y = int(np.floor(p[0])), int(np.floor(p[1]))
        d = dist[layer]
        return 0 <= y < d.shape[0] and 0 <= x < d.shape[1] and d[y, x] <= radius / 2

    def ancestors(jn):
        out, j = set(), parents[joint_index(jn)]
        while j >= 0:
            out.add(CANONICAL_JOINTS[j])
            j = parents[j]
        return out

    def child_root(child, parent):
        """The child's root joint when it hangs off the parent layer, else None."""
        fc, fp = follows[layers[child][0]], follows[layers[parent][0]]
        if fc and not ancestors(fc[0]).isdisjoint(fp) and near(parent, joints[joint_index(fc[0])]):
            return fc[0]
        return None

    junctions = []
    for a in range(len(layers)):
        for b in range(a + 1, len(layers)):
            fa, fb = follows[layers[a][0]], follows[layers[b][0]]
            candidates = [j for j in fa if j in fb]
            for root in (child_root(a, b), child_root(b, a)):
                if root is not None and root not in candidates:
                    candidates.append(root)
            meet = grown[a] & grown[b]
            ys, xs = np.nonzero(meet)
            for jn in candidates:
                p = joints[joint_index(jn)]
                if len(xs) == 0:
                    break
                d2 = (xs + 0.5 - p[0]) ** 2 + (ys + 0.5 - p[1]) ** 2
                i = int(np.argmin(d2))
                if d2[i] > radius * radius:
                    continue
                point = (float(p[0]), float(p[1])) if _covers(meet, p) else (float(xs[i] + 0.5), float(ys[i] + 0.5))
                junctions.append((a, b, point, point))
        if progress:
            progress((len(layers) + a + 1) / steps, "junctions of layer %d of %d" % (a + 1, len(layers)))
    return junctions


def create_puppet(layers, joints, follows=None, labels=None, joint_names=CANONICAL_JOINTS, junction_radius=None,
                  progress=None):
    """Template puppet description from one exemplar frame.

    layers: list of (name, (H, W, 4) uint8 RGBA), back to front (depth = position from the front).
    joints: (J, 2) skeleton at that frame in the frame's pixels (J = len(joint_names)).
    follows: optional name -> joint names; layers missing from it use default_follows(name).
    labels: optional name -> (H, W) int32 sub-label map.
    Returns the puppet dict puppet_file.save_puppet writes and PreparedPuppet reads.
    progress(fraction, text), when given, follows the junction search (the long part).
    """
    if not layers:
        raise PuppetError("layers: no layers given")
    joints = np.asarray(joints, np.float64)
    if joints.shape != (len(joint_names), 2):
        raise PuppetError(f"joints: expected shape ({len(joint_names)}, 2), got {joints.shape}")
    h, w = layers[0][1].shape[:2]
    follows = dict(follows or {})
    names = [n for n, _ in layers]
    if len(set(names)) != len(names):
        raise PuppetError("layers: layer names must be unique")
    for name, rgba in layers:
        if rgba.dtype != np.uint8 or rgba.ndim != 3 or rgba.shape[2] != 4:
            raise PuppetError(f"layer '{name}': expected an H x W x 4 uint8 RGBA image, got {rgba.dtype} {rgba.shape}")
        if rgba.shape[:2] != (h, w):
            raise PuppetError(f"layer '{name}': image is {rgba.shape[1]}x{rgba.shape[0]}, "
                              f"the other layers are {w}x{h}")
        if not _alpha_mask(rgba).any():
            raise PuppetError(f"layer '{name}': is empty (alpha is zero everywhere)")
        if name not in follows:
            guess = default_follows(name)
            if guess is None:
                raise PuppetError(f"layer '{name}': name which joints it follows (no default for this name)")
            follows[name] = guess
    out_layers = []
    for depth, (name, rgba) in enumerate(reversed(layers)):
        attachments = {}
        for jn in follows[name]:
            if jn not in joint_names:
                raise PuppetError(f"layer '{name}': follows joint '{jn}', which the rig lacks "
                                  f"(joints: {', '.join(joint_names)})")
            p = joints[joint_names.index(jn)]
            if not np.all(np.isfinite(p)):
                raise PuppetError(f"layer '{name}': joint '{jn}' has no position in the exemplar frame")
            attachments[jn] = (float(p[0]), float(p[1]))
        lab = None if labels is None else labels.get(name)
        out_layers.append({"name": name, "rgba": rgba, "labels": lab, "depth": float(depth),
                           "follows": list(follows[name]), "attachments": attachments})
    out_layers.reverse()  # back to front again; depth counts from the front
    junctions = find_junctions(layers, follows, joints, junction_radius, progress=progress)
    return {"height": h, "width": w, "joint_names": list(joint_names), "layers": out_layers,
            "junctions": [{"layers": [names[a], names[b]], "points": [list(pa), list(pb)]}
                          for a, b, pa, pb in junctions]}


def prepared_puppet(puppet, cell_size=0):
    """The native PreparedPuppet of a puppet dict (validated natively: sizes, empty layers, joints)."""
    from . import _native
    names = [l["name"] for l in puppet["layers"]]
    joint_names = puppet["joint_names"]
    layers = [{"name": l["name"], "rgba": l["rgba"], "labels": l.get("labels"), "depth": l["depth"],
               "attachments": [(joint_index(j, joint_names), x, y) for j, (x, y) in l["attachments"].items()]}
              for l in puppet["layers"]]
    junctions = [(names.index(j["layers"][0]), names.index(j["layers"][1]), tuple(j["points"][0]),
                  tuple(j["points"][1])) for j in puppet["junctions"]]
    return _native.PreparedPuppet(puppet["height"], puppet["width"], layers, junctions, len(joint_names),
                                  cell_size)  # pyramid levels: the native default (RegistrationParams)


def register_exemplar_frame(prepared, frame_layers, source_joints, pins=(), params=None, init=None, frame_labels=None,
                            progress=None, cancel=None):
    """P_d(i) and S_p(i) of one exemplar frame: a pure function of its inputs, so frames run in parallel
    and one frame can be re-run with manual pins.

    frame_layers: {layer name: (H, W, 4) uint8} for every puppet layer; source_joints: S_o(i), (J, 2);
    pins: [(layer name, vertex index, (x, y))]; frame_labels: optional {layer name: (H, W) int32}.
    Returns the native result dict (deformed per layer, stylized_joints, iterations, final_mean_push)."""
    from . import _native
    names = prepared.layer_names
    missing = [n for n in names if n not in frame_layers]
    if missing:
        raise PuppetError(f"exemplar frame: layer '{missing[0]}' is missing (the puppet has {', '.join(names)})")
    unknown = [n for n in frame_layers if n not in names]
    if unknown:
        raise PuppetError(f"exemplar frame: layer '{unknown[0]}' is not in the puppet")
    pin_list = []
    for layer, vertex, pos in pins:
        if layer not in names:
            raise PuppetError(f"pins: layer '{layer}' is not in the puppet")
        pin_list.append((names.index(layer), int(vertex), tuple(pos)))
    labels = None if frame_labels is None else [frame_labels.get(n) for n in names]
    return prepared.register_frame([frame_layers[n] for n in names], np.asarray(source_joints, np.float64),
                                   pins=pin_list, frame_labels=labels, init=init,
                                   params=params or _native.RegistrationParams(), progress=progress, cancel=cancel)
