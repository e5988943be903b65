"""Writes the demo data set: template puppet, source walk, hand-colored exemplar frames, target
motions and a manifest (format in docs/demo.md)."""
import json
import os
import struct
import zlib
from dataclasses import dataclass, replace

import cv2
import numpy as np

from . import character, rig, watercolor
from .posing import BoneWarp, composite, over_paper, posed_bbox, warp_crop

FPS = 24
TEMPLATE_SHEET = 1 << 20  # random-stream id of the template's sheet of paper (frames use their index)
MAX_BEND = 0.14           # rubber-hose bend cap, in bone lengths
WOBBLE = 0.004            # hand-drawn shape wobble amplitude, in units of S
MANIFEST_VERSION = 1


@dataclass
class TemplateLayer:
    spec: character.LayerSpec
    x0: int
    y0: int
    coverage: np.ndarray   # h x w float32
    sublabels: np.ndarray  # h x w uint8
    rgba: np.ndarray       # h x w x 4 float32, painted


@dataclass
class Puppet:
    size: int
    joints: np.ndarray     # J x 2 template pose, pixels
    layers: list           # TemplateLayer, back to front


def _rng(seed, sheet, layer):
    return np.random.default_rng([seed, sheet, layer])


def build_puppet(size, seed):
    """Rasterizes the layers in the neutral pose and paints them on the template's sheet."""
    pose_unit = rig.neutral_pose()
    unit = size / 512.0
    paper, grain = watercolor.make_paper(_rng(seed, TEMPLATE_SHEET, 0), (size, size), unit)
    layers = []
    for index, spec in enumerate(character.layer_specs()):
        coverage, x0, y0 = character.rasterize(spec.shape, pose_unit, size)
        h, w = coverage.shape
        sublabels = np.zeros((h, w), np.uint8)
        for k, name in enumerate(spec.sublabels, start=1):
            sub, _, _ = character.rasterize(character.SUBLABEL_SHAPES[name], pose_unit, size, (x0, y0, x0 + w, y0 + h))
            sublabels[(sub >= 0.5) & (coverage >= 0.5)] = k
        sl = (slice(y0, y0 + h), slice(x0, x0 + w))
        rgba, _ = watercolor.paint_layer(_rng(seed, TEMPLATE_SHEET, index + 1), coverage, sublabels, spec.color,
                                         spec.sub_colors, paper[sl], grain[sl], unit, spec.granulation)
        layers.append(TemplateLayer(spec, x0, y0, coverage, sublabels, rgba))
    return Puppet(size, pose_unit * size, layers), paper


def bone_bends(joints, follows_list):
    """Per frame and layer, the rubber-hose drag bend (bone lengths) of a cyclic animation:
    a limb bends against its angular velocity, so its middle trails its ends."""
    bends = np.zeros((len(joints), len(follows_list)))
    for li, follows in enumerate(follows_list):
        d = joints[:, rig.J[follows[-1]]] - joints[:, rig.J[follows[0]]]
        angle = np.arctan2(d[:, 1], d[:, 0])
        omega = np.angle(np.exp(1j * (np.roll(angle, -1) - np.roll(angle, 1)))) / 2.0
        bends[:, li] = -omega
    return bends


def paint_frame(puppet, joints, seed, sheet, bends=None, bulge=0.0):
    """One hand-colored frame: every layer posed onto joints (J x 2 px) with its bend (radians per
    frame of drag, scaled by the layer's bend_gain) and the shared squash bulge, wobbled and painted
    afresh on this frame's sheet. Returns (paper, [(rgba float32 crop, painted sub-labels, x0, y0)])."""
    size = puppet.size
    unit = size / 512.0
    paper, grain = watercolor.make_paper(_rng(seed, sheet, 0), (size, size), unit)
    out = []
    for index, layer in enumerate(puppet.layers):
        spec = layer.spec
        rng = _rng(seed, sheet, index + 1)
        bend = 0.0 if bends is None else float(np.clip(spec.bend_gain * bends[index], -MAX_BEND, MAX_BEND))
        warp = BoneWarp(spec.follows, puppet.joints, joints, volume=spec.volume, bend=bend,
                        bulge=bulge if spec.volume else 0.0)
        h, w = layer.coverage.shape
        bbox = posed_bbox(warp, layer.x0, layer.y0, h, w, size, 4 * unit + WOBBLE * size)
        bw, bh = bbox[2] - bbox[0], bbox[3] - bbox[1]
        if bw <= 0 or bh <= 0:
            continue
        wobble = (WOBBLE * size * watercolor.fbm(rng, (bh, bw), 0.06 * size, 2),
                  WOBBLE * size * watercolor.fbm(rng, (bh, bw), 0.06 * size, 2))
        coverage = warp_crop(layer.coverage, layer.x0, layer.y0, warp, bbox, cv2.INTER_LINEAR, wobble)
        sublabels = warp_crop(layer.sublabels, layer.x0, layer.y0, warp, bbox, cv2.INTER_NEAREST, wobble)
        sl = (slice(bbox[1], bbox[3]), slice(bbox[0], bbox[2]))
        rgba, painted = watercolor.paint_layer(rng, coverage, sublabels, spec.color, spec.sub_colors,
                                               paper[sl], grain[sl], unit, spec.granulation)
        out.append((rgba, painted, bbox[0], bbox[1], index))
    return paper, out


def label_table(puppet):
    """Label ids of the exemplar label maps: 0 background, then one per layer, then one per sub-label."""
    table = [{"id": i + 1, "layer": layer.spec.name, "sublabel": None} for i, layer in enumerate(puppet.layers)]
    for layer in puppet.layers:
        for name in layer.spec.sublabels:
            table.append({"id": len(table) + 1, "layer": layer.spec.name, "sublabel": name})
    return table


def _to_u8(x):
    return np.clip(np.rint(np.asarray(x) * 255.0), 0, 255).astype(np.uint8)


def _png_bytes(image):
    """PNG of an H x W [x 2|3|4] uint8 image. Every row uses the 'Up' filter and zlib level 3: about
    twice as fast as libpng's adaptive filtering on these mostly empty layer frames."""
    h, w = image.shape[:2]
    channels = 1 if image.ndim == 2 else image.shape[2]
    rows = image.reshape(h, w * channels)
    filtered = np.empty((h, w * channels + 1), np.uint8)
    filtered[:, 0] = 2
    filtered[0, 1:] = rows[0]
    filtered[1:, 1:] = rows[1:] - rows[:-1]  # uint8 arithmetic wraps modulo 256, as PNG wants

    def chunk(tag, data):
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data))
    color_type = {1: 0, 2: 4, 3: 2, 4: 6}[channels]
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, color_type, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(filtered.tobytes(), 3)) + chunk(b"IEND", b""))


def _write_png(path, image):
    """Atomic PNG write (temp file + rename); image H x W [x 3|4] uint8 RGB[A]."""
    os.makedirs(os.path.dirname(path), exist_ok=True)
    tmp = path + ".tmp"
    with open(tmp, "wb") as f:
        f.write(_png_bytes(np.ascontiguousarray(image)))
    os.replace(tmp, path)


def _write_motion(path, joints, extra=None):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    arrays = dict(joints=np.asarray(joints, np.float64), names=np.array(rig.JOINTS),
                  parents=np.array(rig.PARENTS, np.int32), fps=np.float64(FPS))
    arrays.update(extra or {})
    tmp = path + ".tmp.npz"
    np.savez(tmp, **arrays)
    os.replace(tmp, path)


def frame_layers_u8(frame_layers, size):
    """Full-frame uint8 RGBA per layer index of one painted frame, and the composite made from
    exactly those quantized layers (so the per-layer and the composited exemplar forms agree)."""
    images, crops = {}, []
    for rgba, _, x0, y0, index in frame_layers:
        h, w = rgba.shape[:2]
        q = _to_u8(rgba)
        images[index] = np.zeros((size, size, 4), np.uint8)
        images[index][y0:y0 + h, x0:x0 + w] = q
        crops.append((q.astype(np.float32) / 255.0, x0, y0))
    return images, composite(crops, size)


def write_demo(out_dir, size=512, seed=0, frames=24, every=1):
    """Generates the whole demo data set under out_dir; returns the manifest dict."""
    if size < 64:
        raise ValueError("size: %d is too small (at least 64 pixels)" % size)
    if frames < 8:
        raise ValueError("frames: %d is too short for a walk cycle (at least 8)" % frames)
    if every < 1:
        raise ValueError("every: %d must be >= 1" % every)
    os.makedirs(out_dir, exist_ok=True)
    puppet, template_paper = build_puppet(size, seed)
    table = label_table(puppet)
    sub_ids = {(t["layer"], t["sublabel"]): t["id"] for t in table}

    walk = replace(rig.SOURCE_WALK, cycle_frames=frames)
    source = rig.gait_frames(walk) * size
    styled_gait = rig.stylized(walk)
    styled = rig.gait_frames(styled_gait) * size
    torso_scale = rig.torso_length_scale(styled_gait)
    _write_motion(os.path.join(out_dir, "source", "walk.npz"), source)
    _write_motion(os.path.join(out_dir, "source", "walk_stylized.npz"), styled,
                  {"torso_scale": torso_scale})
    targets = []
    for name, gait, cycles in (("sneak", rig.SNEAK, 1), ("run", rig.RUN, 2)):
        path = os.path.join("targets", name + ".npz")
        motion = rig.gait_frames(gait, gait.cycle_frames * cycles) * size
        _write_motion(os.path.join(out_dir, path), motion)
        targets.append({"name": name, "path": path, "frames": len(motion), "cyclic": True})

    layer_entries = []
    for depth, layer in enumerate(puppet.layers):
        spec = layer.spec
        full = np.zeros((size, size, 4), np.uint8)
        h, w = layer.coverage.shape
        full[layer.y0:layer.y0 + h, layer.x0:layer.x0 + w] = _to_u8(layer.rgba)
        image_path = os.path.join("template", "layers", spec.name + ".png")
        _write_png(os.path.join(out_dir, image_path), full)
        entry = {"name": spec.name, "image": image_path, "depth": depth, "follows": list(spec.follows),
                 "attachments": {j: puppet.joints[rig.J[j]].tolist() for j in spec.follows},
                 "color": list(spec.color), "sublabels": None}
        if spec.sublabels:
            sub_full = np.zeros((size, size), np.uint8)
            sub_full[layer.y0:layer.y0 + h, layer.x0:layer.x0 + w] = layer.sublabels
            sub_path = os.path.join("template", "sublabels", spec.name + ".png")
            _write_png(os.path.join(out_dir, sub_path), sub_full)
            entry["sublabels"] = {"map": sub_path,
                                  "labels": {n: k for k, n in enumerate(spec.sublabels, start=1)}}
        layer_entries.append(entry)
    template_preview = composite([(l.rgba, l.x0, l.y0) for l in puppet.layers], size)
    _write_png(os.path.join(out_dir, "template", "preview.png"), _to_u8(over_paper(template_preview, template_paper)))

    by_name = {l.spec.name: l for l in puppet.layers}
    junctions = []
    for layer in puppet.layers:
        parent = _parent_layer(layer.spec, by_name)
        if parent is not None:
            joint = layer.spec.follows[0] if layer.spec.name != "hat" else "head"
            point = puppet.joints[rig.J[joint]].tolist()
            junctions.append({"layers": [parent, layer.spec.name], "joint": joint, "points": [point, point]})

    bends = bone_bends(styled, [l.spec.follows for l in puppet.layers])
    exemplar_frames = list(range(0, frames, every))
    sheet_tiles = []
    layers_pattern = os.path.join("exemplar", "layers", "{frame:04d}", "{layer}.png")
    color_pattern = os.path.join("exemplar", "color", "{frame:04d}.png")
    labels_pattern = os.path.join("exemplar", "labels", "{frame:04d}.png")
    for f in exemplar_frames:
        paper, painted = paint_frame(puppet, styled[f], seed, f, bends[f], bulge=max(0.0, 1.0 - torso_scale[f]))
        images, color = frame_layers_u8(painted, size)
        labels = np.zeros((size, size), np.uint8)
        for rgba, sub, x0, y0, index in painted:
            img = images[index]
            name = puppet.layers[index].spec.name
            _write_png(os.path.join(out_dir, layers_pattern.format(frame=f, layer=name)), img)
            h, w = rgba.shape[:2]
            region = labels[y0:y0 + h, x0:x0 + w]
            opaque = img[y0:y0 + h, x0:x0 + w, 3] >= 128
            region[opaque] = index + 1
            for k, sub_name in enumerate(puppet.layers[index].spec.sublabels, start=1):
                region[opaque & (sub == k)] = sub_ids[(name, sub_name)]
        _write_png(os.path.join(out_dir, color_pattern.format(frame=f)), _to_u8(color))
        _write_png(os.path.join(out_dir, labels_pattern.format(frame=f)), labels)
        sheet_tiles.append((f, _to_u8(over_paper(color, paper))))
    _write_png(os.path.join(out_dir, "exemplar", "contact_sheet.png"), _contact_sheet(sheet_tiles, size))

    manifest = {
        "format": "toonsynth-demo", "version": MANIFEST_VERSION, "seed": seed,
        "resolution": [size, size], "fps": FPS,
        "joints": list(rig.JOINTS), "parents": list(rig.PARENTS),
        "template": {"pose": puppet.joints.tolist(), "preview": os.path.join("template", "preview.png"),
                     "layers": layer_entries, "junctions": junctions},
        "source": {"path": os.path.join("source", "walk.npz"), "frames": frames, "cyclic": True,
                   "stylized_path": os.path.join("source", "walk_stylized.npz"),
                   "style": dict(rig.STYLE)},
        "exemplar": {"frames": exemplar_frames, "every": every, "layers": layers_pattern,
                     "color": color_pattern, "labels": labels_pattern, "label_table": table,
                     "contact_sheet": os.path.join("exemplar", "contact_sheet.png")},
        "targets": targets,
    }
    tmp = os.path.join(out_dir, "manifest.json.tmp")
    with open(tmp, "w") as f:
        json.dump(manifest, f, indent=1)
    os.replace(tmp, os.path.join(out_dir, "manifest.json"))
    return manifest


def _parent_layer(spec, by_name):
    """The layer this one hangs from (its junction partner at its root joint)."""
    name = spec.name
    side = name[:2] if name[:2] in ("l_", "r_") else ""
    parents = {"head": "torso", "hat": "head", "upper_arm": "torso", "forearm": "upper_arm",
               "thigh": "torso", "shin": "thigh", "foot": "shin"}
    part = name[len(side):]
    if part not in parents:
        return None
    parent = parents[part]
    return parent if parent in by_name else side + parent


def _contact_sheet(tiles, size, tile=256, cols=6):
    """Exemplar frames over their paper, downscaled into a grid with frame numbers."""
    rows = (len(tiles) + cols - 1) // cols
    sheet = np.full((rows * tile, min(cols, len(tiles)) * tile, 3), 255, np.uint8)
    for i, (f, img) in enumerate(tiles):
        small = cv2.resize(img, (tile, tile), interpolation=cv2.INTER_AREA)
        cv2.putText(small, "%d" % f, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (90, 80, 70), 1, cv2.LINE_AA)
        r, c = divmod(i, cols)
        sheet[r * tile:(r + 1) * tile, c * tile:(c + 1) * tile] = small
    return sheet
