"""Style transfer to a target skeletal animation (paper 3.2): motion, blending, guides, appearance.

For a target motion T_o: the motion stage finds for each target frame k the voted source frames
{(i, w)} and the stylized target skeleton (T_o(k) + blended P_p). Each voted source frame is mapped
onto the painted exemplar frames (frames painted "on twos" share the weight of an unpainted one);
P_d is blended by N-way ARAP, P_r and P_t linearly, the puppet is posed on the stylized skeleton and
rendered into the guides G_seg and G_app; guided synthesis then paints the frame from the voted
exemplar frames and their own guides (weights G_seg 2, G_app 1 [paper]).
"""
import threading

import numpy as np

from . import _native, motion_style
from .canonical import CANONICAL_PARENTS
from .job import field as job_field

MODES = {"skeleton": "SKELETON_ONLY", "arap": "ARAP_BLEND", "residual": "ARAP_BLEND_RESIDUAL", "full": "FULL"}


def painted_weights(source_frame, painted):
    """A source frame as a mix of painted frames: itself, or its two painted neighbours by distance
    (exemplars painted every k-th frame); outside the painted span, the nearest painted frame."""
    painted = np.asarray(painted)
    pos = int(np.searchsorted(painted, source_frame))
    if pos < len(painted) and painted[pos] == source_frame:
        return [(pos, 1.0)]
    if pos == 0:
        return [(0, 1.0)]
    if pos == len(painted):
        return [(len(painted) - 1, 1.0)]
    a, b = painted[pos - 1], painted[pos]
    t = (source_frame - a) / float(b - a)
    return [(pos - 1, 1.0 - t), (pos, t)]


def painted_vote(vote_source, vote_weight, painted, max_frames=None):
    """One target frame's vote over source frames -> [(painted index, weight)], weights summing to 1,
    the heaviest first; max_frames keeps only the heaviest (renormalised)."""
    acc = {}
    for i, w in zip(vote_source, vote_weight):
        if i < 0 or w <= 0:
            continue
        for k, s in painted_weights(int(i), painted):
            acc[k] = acc.get(k, 0.0) + float(w) * s
    items = sorted(acc.items(), key=lambda kw: (-kw[1], kw[0]))
    if max_frames:
        items = items[:max_frames]
    total = sum(w for _, w in items)
    return [(k, w / total) for k, w in items]


def full_stylized_source(source, painted, stylized_painted):
    """S_p for every source frame: painted frames as analysed, the others with the displacement
    S_p - S_o interpolated between their painted neighbours."""
    source = np.asarray(source, np.float64)
    offsets = np.asarray(stylized_painted) - source[np.asarray(painted)]
    out = source.copy()
    for i in range(len(source)):
        out[i] = source[i] + sum(w * offsets[k] for k, w in painted_weights(i, painted))
    return out


class TargetRenderer:
    """Everything per puppet and exemplar that every target frame reuses."""

    def __init__(self, analyzer, style, exemplar_paths, sigma_space=None, synthesis=None, max_voted=None,
                 frame_synthesis=None):
        """sigma_space: G_app's smoothing; synthesis: the _native.SynthesisParams of every frame (guide
        weights included; each frame gets its own seed); frame_synthesis: where render_frame synthesizes a
        fully blended frame ("rectified" or "target", the job's synthesis.frame). Defaults: the job's
        sigma_space, guide weights (seg, app) and synthesis.frame over the native SynthesisParams' own defaults."""
        self.analyzer = analyzer
        self.frame_synthesis = job_field("synthesis.frame").default if frame_synthesis is None else frame_synthesis
        self.style = style
        self.sigma_space = float(job_field("smoothing.sigma_space").default if sigma_space is None else sigma_space)
        if synthesis is None:
            synthesis = _native.SynthesisParams(guide_weights=[job_field("guide_weights.seg").default,
                                                               job_field("guide_weights.app").default])
        self.synthesis = _native.SynthesisParams(synthesis)
        self.max_voted = max_voted
        puppet = analyzer.puppet
        names = puppet["joint_names"]
        self.joint_names = names
        self.size = (puppet["width"], puppet["height"])
        # The prepared puppet's layers, junctions and template skeleton, as the native poser reads them.
        self.poser = _native.PuppetPoser(analyzer.prepared, CANONICAL_PARENTS)
        lname = [l["name"] for l in puppet["layers"]]
        # Split body: layers pinned to lower-body joints only follow the lower body's vote.
        lower = set(motion_style.CANONICAL_LOWER_JOINTS) - set(motion_style.CANONICAL_UPPER_JOINTS)
        lower_names = {names[j] for j in lower} if list(names) == list(motion_style.CANONICAL_JOINTS) else set()
        self.lower_layers = [bool(layer["attachments"]) and set(layer["attachments"]) <= lower_names | {"pelvis"}
                             for layer in puppet["layers"]]
        # Layers back to front: larger depth = further back.
        self.draw_order = sorted(range(len(lname)), key=lambda l: (-puppet["layers"][l]["depth"], l))
        self.exemplar_paths = exemplar_paths  # [(source frame, {layer: path})], same order as style.frames
        self._exemplars = {}
        self._painted = {}
        self._lock = threading.Lock()
        self._frame_locks = {}

    # -- motion ---------------------------------------------------------------------------------

    def stylize_motion(self, source, target, *, window_radius, foot_contacts, cyclic_source, split_body,
                       ground_travel=None):
        """T_o -> (stylized T_p (T, J, 2), votes) via search + vote over S_o. votes: {"body": (vote_source,
        vote_weight)}, with split_body {"upper": ..., "lower": ...} (the two halves' own matches).
        foot_contacts: planted feet stay planted in the ground frame (motion_style.plant_feet; ground_travel
        (T, 2) px for an in-place target: the travel removed from it)."""
        s_p = full_stylized_source(source, self.style.frames, self.style.stylized_joints)
        r = motion_style.transfer_style(np.asarray(source, np.float64), s_p, np.asarray(target, np.float64),
                                  window_radius=window_radius, foot_contacts=False,
                                  cyclic_source=cyclic_source, split_body=split_body)
        if foot_contacts:
            r["stylized"], r["contacts"] = motion_style.plant_feet(target, r["stylized"], ground_travel=ground_travel)
        if split_body:
            return r["stylized"], {"upper": (r["vote_source"], r["vote_weight"]),
                                   "lower": (r["vote_source_lower"], r["vote_weight_lower"])}
        return r["stylized"], {"body": (r["vote_source"], r["vote_weight"])}

    def frame_vote(self, votes, k):
        """Target frame k's painted frames [(painted index, weight)] and, with split-body votes, each
        layer's own weights over them: a layer on lower-body joints only blends the lower body's vote,
        the others the upper body's; the synthesis draws on both halves' frames (mean weights)."""
        if "body" in votes:
            vs, vw = votes["body"]
            return painted_vote(vs[k], vw[k], self.style.frames, self.max_voted), None
        halves = {h: dict(painted_vote(vs[k], vw[k], self.style.frames, self.max_voted)) for h, (vs, vw) in votes.items()}
        frames = sorted(set(halves["upper"]) | set(halves["lower"]))
        mean = {f: 0.5 * (halves["upper"].get(f, 0.0) + halves["lower"].get(f, 0.0)) for f in frames}
        voted = sorted(mean.items(), key=lambda kw: (-kw[1], kw[0]))
        layer_weights = [[halves["lower" if low else "upper"].get(f, 0.0) for f, _ in voted] for low in self.lower_layers]
        return voted, layer_weights

    # -- exemplar guides ------------------------------------------------------------------------

    def exemplar(self, k):
        """Painted frame k's style image (composite RGBA) and its guides (G_seg, G_app), built once."""
        self._load(k)
        return self._exemplars[k]

    def painted(self, k):
        """Painted frame k's layers and composed maps P_d(x + P_r(x)) as the renderer samples them: the
        rectified texture P_t(x) = S(M(x)) is read straight from the artist's pixels, one resampling
        (a P_t image on the template grid, resampled again by the render, costs ~6 dB; docs/blend-render.md)."""
        self._load(k)
        return self._painted[k]

    def _load(self, k):
        # One lock per painted frame: worker threads load different frames at once, never one twice.
        with self._lock:
            lock = self._frame_locks.setdefault(k, threading.Lock())
        with lock:
            if k in self._exemplars:
                return
            layers, labels = self.analyzer.load_frame(self.exemplar_paths[k][1])
            st = self.style
            sub = [None if l is None else np.clip(l, 0, 14).astype(np.uint8) for l in labels]
            self._painted[k] = _native.PaintedFrame(self.poser, layers, st.deformed[k], st.residuals[k], st.crops,
                                                    frame_labels=sub)
            comp = _native.composite_layers([layers[l] for l in self.draw_order],
                                            [sub[l] for l in self.draw_order] if any(s is not None for s in sub) else [])
            # composite_layers numbers layers by their position in the list: map back to puppet layers.
            lab = _relabel(comp["labels"], self.draw_order)
            seg = _native.segmentation_guide(lab)
            app = _native.appearance_guide(comp["rgba"], lab, self.sigma_space)
            # 8-bit, as painted: a quarter of float32's memory for every exemplar frame kept.
            self._exemplars[k] = (_to_u8(comp["rgba"]), seg, _to_u8(app[..., :3]))

    # -- one target frame -------------------------------------------------------------------------

    def guides(self, voted, target_joints, mode="full", layer_weights=None):
        """Blend the voted painted frames, pose on target_joints, render: the native guide dict.
        layer_weights: per layer its own weights over `voted` (frame_vote with split body)."""
        ks = [k for k, _ in voted]
        ws = [w for _, w in voted]
        st = self.style
        nl = len(st.layer_names)
        return _native.target_guides(
            self.poser, ws, [st.stylized_joints[k] for k in ks],
            [[st.deformed[k][l] for k in ks] for l in range(nl)],
            residuals=[[st.residuals[k][l] for k in ks] for l in range(nl)] if mode in ("residual", "full") else None,
            crops=st.crops, painted=[self.painted(k) for k in ks] if mode == "full" else None,
            target_joints=np.asarray(target_joints, np.float64), size=self.size,
            mode=getattr(_native.BlendMode, MODES[mode]), sigma_space=self.sigma_space, draw_order=self.draw_order,
            layer_weights=layer_weights)

    def render_frame(self, voted, target_joints, frame_seed, mode="full", layer_weights=None, cancel=None):
        """One target frame: (RGBA uint8 image, its guides). A fully blended frame with rectified frame
        synthesis has each layer synthesized in its painted frame's pixels (synthesize_rectified); any other
        frame gets its guides (mode: the blend) synthesized in the target's pixels (guides, synthesize)."""
        if mode == "full" and self.frame_synthesis == "rectified":
            g = self.synthesize_rectified(voted, target_joints, frame_seed, layer_weights=layer_weights, cancel=cancel)
            return g["image"], g
        g = self.guides(voted, target_joints, mode=mode, layer_weights=layer_weights)
        return self.synthesize(voted, g, frame_seed, cancel=cancel), g

    def synthesize(self, voted, guides, frame_seed, cancel=None):
        """Guided synthesis of one frame from the voted exemplar frames: RGBA uint8, full frame size.

        Only the character is synthesized: the target and each exemplar are cut to their foreground's
        box (+ a margin for the patches), so the background costs nothing."""
        styles, src_guides = [], []
        for k, _ in voted:
            rgba, seg, app = self.exemplar(k)
            y, x = _box(rgba[..., 3] > 0, CROP_MARGIN)
            styles.append(rgba[y, x])
            src_guides.append([seg[y, x], app[y, x]])
        fg = guides["labels"] > 0
        out = np.zeros(fg.shape + (4,), np.uint8)
        if not fg.any():
            return out
        y, x = _box(fg, CROP_MARGIN)
        mask = fg[y, x].astype(np.uint8) * 255
        params = _native.SynthesisParams(self.synthesis)
        params.seed = frame_seed
        image, _ = _native.synthesize(styles, src_guides, [guides["seg"][y, x], _to_u8(guides["app"][y, x, :3])],
                                      mask=mask, params=params, cancel=cancel)
        out[y, x] = image
        return out


    def synthesize_rectified(self, voted, target_joints, frame_seed, layer_weights=None, cancel=None):
        """Guides and synthesis of one frame in one call, each layer synthesized in the pixels of a voted painted
        frame drawn by the vote from frame_seed (where its patches have the orientation the artist painted) and
        carried into the target by its composed maps (docs/synthesis.md, Rotation). Returns guides()' dict with
        "image" (RGBA uint8, full frame), "labels" of the synthesized frame and "rectified_frame" (per layer the
        index into `voted` whose paint it shows)."""
        ks = [k for k, _ in voted]
        st = self.style
        nl = len(st.layer_names)
        return _native.synthesize_rectified(
            self.poser, [w for _, w in voted], [st.stylized_joints[k] for k in ks],
            [[st.deformed[k][l] for k in ks] for l in range(nl)],
            residuals=[[st.residuals[k][l] for k in ks] for l in range(nl)], crops=st.crops,
            painted=[self.painted(k) for k in ks], target_joints=np.asarray(target_joints, np.float64), size=self.size,
            sigma_space=self.sigma_space, draw_order=self.draw_order, layer_weights=layer_weights,
            seed=frame_seed, params=self.synthesis, cancel=cancel)


CROP_MARGIN = 16  # px around the foreground kept for the synthesis (patches and coarse levels see context)


def _box(mask, margin):
    """Slices of the bounding box of mask's True pixels, grown by margin and clipped to the image."""
    ys, xs = np.nonzero(mask)
    if len(ys) == 0:
        return slice(0, mask.shape[0]), slice(0, mask.shape[1])
    return (slice(max(0, ys.min() - margin), min(mask.shape[0], ys.max() + 1 + margin)),
            slice(max(0, xs.min() - margin), min(mask.shape[1], xs.max() + 1 + margin)))


def _to_u8(img):
    return (np.clip(img, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def _relabel(labels, order):
    """Labels of a composite made from layers in `order` -> the same labels with puppet layer numbers."""
    labels = np.asarray(labels, np.int32)
    out = labels.copy()
    fg = labels > 0
    layer_pos = (labels[fg] - 1) // 16
    sub = (labels[fg] - 1) % 16
    out[fg] = 1 + 16 * np.asarray(order, np.int32)[layer_pos] + sub
    return out
