"""Writes the demo data set: template puppet, source walk, hand-colored exemplar frames, target
motions and a manifest (format in docs/demo.md)."""
import json
import os
import struct
import zlib
from dataclasses import dataclass, replace

import cv2
import numpy as np

from . import bvh, character, rig, watercolor
from ..skeleton_file import Skeleton2D, save_skeleton
from .posing import BoneWarp, composite, over_paper, posed_bbox, warp_crop

FPS = 24
TEMPLATE_SHEET = 1 << 20  # random-stream id of the template's sheet of paper (frames use their index)
MAX_BEND = 0.14           # rubber-hose bend cap, in bone lengths
WOBBLE = 0.004            # hand-drawn shape wobble amplitude, in units of S
MANIFEST_VERSION = 1
SHEET_TILE = 256          # contact sheet tile size, pixels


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
    """One hand-colored frame: every layer posed onto joints (J x 2 px), bent by its drag (bends: per
    layer, from bone_bends, times the layer's bend_gain, capped at MAX_BEND), volume layers bulged by
    `bulge`, wobbled, and painted afresh on this frame's sheet of paper `sheet`.
    Returns (paper RGB, [(rgba float32 crop, painted sub-label crop, x0, y0, layer index)])."""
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
        bbox = posed_bbox(warp, layer.coverage, layer.x0, layer.y0, size, 4 * unit + 3 * WOBBLE * size)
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


def _png_bytes(image, canvas=None, x0=0, y0=0):
    """PNG of an H x W [x 2|3|4] uint8 image, or of a canvas (height, width) that is zero except for
    `image` placed at (x0, y0): the filtered rows are built from the crop alone. Every row uses the
    'Up' filter and zlib level 3, about twice as fast as libpng's adaptive filtering here."""
    h, w = image.shape[:2]
    channels = 1 if image.ndim == 2 else image.shape[2]
    ch, cw = (h, w) if canvas is None else canvas
    rows = image.reshape(h, w * channels)
    filtered = np.zeros((ch, cw * channels + 1), np.uint8)
    filtered[:, 0] = 2
    cols = slice(1 + x0 * channels, 1 + (x0 + w) * channels)
    filtered[y0, cols] = rows[0]
    filtered[y0 + 1:y0 + h, cols] = rows[1:] - rows[:-1]  # uint8 arithmetic wraps modulo 256, as PNG wants
    if y0 + h < ch:
        filtered[y0 + h, cols] = 0 - rows[-1]

    def chunk(tag, data):
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data))
    color_type = {1: 0, 2: 4, 3: 2, 4: 6}[channels]
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", cw, ch, 8, color_type, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(filtered.tobytes(), 3)) + chunk(b"IEND", b""))


def _write_png(path, image, canvas=None, x0=0, y0=0):
    """Atomic PNG write (temp file + rename) of _png_bytes(image, canvas, x0, y0)."""
    os.makedirs(os.path.dirname(path), exist_ok=True)
    tmp = path + ".tmp"
    with open(tmp, "wb") as f:
        f.write(_png_bytes(np.ascontiguousarray(image), canvas, x0, y0))
    os.replace(tmp, path)


def _write_motion(out_dir, rel_path, joints, size, name, rest=None):
    """A motion (F x J x 2 pixels) as a 2D skeleton file (docs/skeleton-format.md), on the spot, and,
    given the rest pose (J x 2), as a BVH next to it that projects back onto it (demo/bvh.py).
    Returns the manifest entry's paths."""
    os.makedirs(os.path.dirname(os.path.join(out_dir, rel_path)), exist_ok=True)
    entry = {"path": rel_path}
    if rest is not None:
        entry["bvh"] = os.path.splitext(rel_path)[0] + ".bvh"
        bvh.write_bvh(os.path.join(out_dir, entry["bvh"]), joints, rest, size, FPS)
    save_skeleton(os.path.join(out_dir, rel_path),
                  Skeleton2D(joints=joints, names=rig.JOINTS, parents=rig.PARENTS, fps=FPS, width=size, height=size,
                             source_file=entry.get("bvh", "toonsynth.demo:" + name), in_place=True,
                             projection=bvh.projection(size)))
    return entry


_FRAME_JOB = None  # what the exemplar-frame workers share (set by write_demo, inherited by fork)


def _write_exemplar_frame(f):
    """Paints source frame f on its own sheet and writes its layers, composite and label map.
    Returns the frame over its paper, downscaled for the contact sheet."""
    job = _FRAME_JOB
    puppet, size, out_dir, patterns = job["puppet"], job["puppet"].size, job["out_dir"], job["patterns"]
    paper, painted = paint_frame(puppet, job["joints"][f], job["seed"], f, job["bends"][f],
                                 bulge=max(0.0, 1.0 - job["torso_scale"][f]))
    # Quantize first and composite the quantized layers, so the two exemplar forms agree exactly.
    quantized = [(_to_u8(rgba), sub, x0, y0, index) for rgba, sub, x0, y0, index in painted]
    color = composite([(q.astype(np.float32) / 255.0, x0, y0) for q, _, x0, y0, _ in quantized], size)
    labels = np.zeros((size, size), np.uint8)
    for q, sub, x0, y0, index in quantized:
        spec = puppet.layers[index].spec
        layer_path = os.path.join(out_dir, patterns["layers"].format(frame=f, layer=spec.name))
        _write_png(layer_path, q, (size, size), x0, y0)
        if spec.sublabels:  # the layer's own sub-label map beside it (eyes, mouth, belt), as an artist paints it
            _write_png(layer_path[:-len(".png")] + ".labels.png", sub.astype(np.uint8), (size, size), x0, y0)
        h, w = q.shape[:2]
        region = labels[y0:y0 + h, x0:x0 + w]
        opaque = q[..., 3] >= 128
        region[opaque] = index + 1
        for k, sub_name in enumerate(spec.sublabels, start=1):
            region[opaque & (sub == k)] = job["sub_ids"][(spec.name, sub_name)]
    _write_png(os.path.join(out_dir, patterns["color"].format(frame=f)), _to_u8(color))
    _write_png(os.path.join(out_dir, patterns["labels"].format(frame=f)), labels)
    return cv2.resize(_to_u8(over_paper(color, paper)), (SHEET_TILE, SHEET_TILE), interpolation=cv2.INTER_AREA)


def _write_template(out_dir, puppet, paper):
    """Writes the template layers, sub-label maps and preview; returns the manifest's layer and
    junction entries."""
    size = puppet.size
    layer_entries = []
    for depth, layer in enumerate(puppet.layers):
        spec = layer.spec
        image_path = os.path.join("template", "layers", spec.name + ".png")
        _write_png(os.path.join(out_dir, image_path), _to_u8(layer.rgba), (size, size), layer.x0, layer.y0)
        entry = {"name": spec.name, "image": image_path, "depth": depth, "follows": list(spec.follows),
                 "attachments": {j: puppet.joints[rig.J[j]].tolist() for j in spec.follows},
                 "color": list(spec.color), "sublabels": None}
        if spec.sublabels:
            sub_path = os.path.join("template", "sublabels", spec.name + ".png")
            _write_png(os.path.join(out_dir, sub_path), layer.sublabels, (size, size), layer.x0, layer.y0)
            entry["sublabels"] = {"map": sub_path,
                                  "labels": {n: k for k, n in enumerate(spec.sublabels, start=1)}}
        layer_entries.append(entry)
    template_preview = composite([(l.rgba, l.x0, l.y0) for l in puppet.layers], size)
    _write_png(os.path.join(out_dir, "template", "preview.png"), _to_u8(over_paper(template_preview, paper)))

    junctions = []
    for layer in puppet.layers:
        if layer.spec.hangs_from is not None:
            parent, joint = layer.spec.hangs_from
            point = puppet.joints[rig.J[joint]].tolist()
            junctions.append({"layers": [parent, layer.spec.name], "joint": joint, "points": [point, point]})
    return layer_entries, junctions


def write_demo(out_dir, size=512, seed=0, frames=24, every=1, workers=2):
    """Generates the whole demo data set under out_dir; returns the manifest dict. `workers`
    processes paint the exemplar frames (the output does not depend on it)."""
    if size < 64:
        raise ValueError("size: %d is too small (at least 64 pixels)" % size)
    if frames < 8:
        raise ValueError("frames: %d is too short for a walk cycle (at least 8)" % frames)
    if every < 1:
        raise ValueError("every: %d must be >= 1" % every)
    if workers < 1:
        raise ValueError("workers: %d must be >= 1" % workers)
    try:
        os.makedirs(out_dir, exist_ok=True)
    except OSError as exc:
        raise OSError("out_dir '%s': cannot create it (%s)" % (out_dir, exc.strerror or exc)) from None
    puppet, template_paper = build_puppet(size, seed)
    table = label_table(puppet)

    walk = replace(rig.SOURCE_WALK, cycle_frames=frames)
    source = rig.gait_frames(walk) * size
    styled_gait = rig.stylized(walk)
    styled = rig.gait_frames(styled_gait) * size
    torso_scale = rig.torso_length_scale(styled_gait)
    source_entry = _write_motion(out_dir, os.path.join("source", "walk.npz"), source, size, "walk", puppet.joints)
    styled_entry = _write_motion(out_dir, os.path.join("source", "walk_stylized.npz"), styled, size, "walk_stylized")
    targets = []
    for name, gait, cycles in (("sneak", rig.SNEAK, 1), ("run", rig.RUN, 2)):
        motion = rig.gait_frames(gait, gait.cycle_frames * cycles) * size
        entry = _write_motion(out_dir, os.path.join("targets", name + ".npz"), motion, size, name, puppet.joints)
        targets.append(dict(name=name, frames=len(motion), cyclic=True, **entry))

    layer_entries, junctions = _write_template(out_dir, puppet, template_paper)

    patterns = {"layers": os.path.join("exemplar", "layers", "{frame:04d}", "{layer}.png"),
                "color": os.path.join("exemplar", "color", "{frame:04d}.png"),
                "labels": os.path.join("exemplar", "labels", "{frame:04d}.png")}
    exemplar_frames = list(range(0, frames, every))
    global _FRAME_JOB
    _FRAME_JOB = dict(puppet=puppet, joints=styled, bends=bone_bends(styled, [l.spec.follows for l in puppet.layers]),
                      torso_scale=torso_scale, seed=seed, out_dir=out_dir, patterns=patterns,
                      sub_ids={(t["layer"], t["sublabel"]): t["id"] for t in table})
    try:
        if workers > 1 and len(exemplar_frames) > 1:
            # Frames are independent and seeded by their index: any split gives the same bytes.
            # fork shares the puppet with the workers without pickling it. Imported here only:
            # merely importing multiprocessing makes Blender 3.4 segfault at exit under pytest.
            import multiprocessing
            # Each worker runs OpenCV on one thread: the processes are the parallelism, and no forked
            # child relies on the parent's thread pool.
            with multiprocessing.get_context("fork").Pool(min(workers, len(exemplar_frames)),
                                                          cv2.setNumThreads, (1,)) as pool:
                tiles = pool.map(_write_exemplar_frame, exemplar_frames)
        else:
            tiles = [_write_exemplar_frame(f) for f in exemplar_frames]
    finally:
        _FRAME_JOB = None
    sheet = _contact_sheet(list(zip(exemplar_frames, tiles)))
    _write_png(os.path.join(out_dir, "exemplar", "contact_sheet.png"), sheet)
    # The same frames faded, with S_p (red) and S_o (dark grey) drawn over them: the motion stylization.
    overlays = [(f, _draw_skeletons(255 - (255 - tile) // 3, [(styled[f], (210, 30, 30)), (source[f], (50, 50, 50))],
                                    SHEET_TILE / size)) for f, tile in zip(exemplar_frames, tiles)]
    _write_png(os.path.join(out_dir, "exemplar", "skeletons_sheet.png"), _contact_sheet(overlays))

    manifest = {
        "format": "toonsynth-demo", "version": MANIFEST_VERSION, "seed": seed,
        "resolution": [size, size], "fps": FPS,
        "joints": list(rig.JOINTS), "parents": list(rig.PARENTS),
        "template": {"pose": puppet.joints.tolist(), "preview": os.path.join("template", "preview.png"),
                     "layers": layer_entries, "junctions": junctions},
        "projection": bvh.projection(size).tolist(),
        "source": {"path": source_entry["path"], "bvh": source_entry["bvh"], "frames": frames, "cyclic": True,
                   "stylized_path": styled_entry["path"],
                   "style": dict(rig.STYLE), "torso_scale": torso_scale.tolist()},
        "exemplar": {"frames": exemplar_frames, "every": every, "layers": patterns["layers"],
                     "color": patterns["color"], "labels": patterns["labels"], "label_table": table,
                     "contact_sheet": os.path.join("exemplar", "contact_sheet.png"),
                     "skeletons_sheet": os.path.join("exemplar", "skeletons_sheet.png")},
        "targets": targets,
    }
    tmp = os.path.join(out_dir, "manifest.json.tmp")
    with open(tmp, "w") as f:
        json.dump(manifest, f, indent=1)
    os.replace(tmp, os.path.join(out_dir, "manifest.json"))
    return manifest


def _draw_skeletons(image, skeletons, scale):
    """image (RGB uint8) with each skeleton [(J x 2 pixels, RGB)] drawn as bones, anti-aliased."""
    out = image.copy()
    shift = 4
    for joints, color in skeletons:
        p = np.rint(joints * scale * (1 << shift)).astype(int)
        for j, parent in enumerate(rig.PARENTS):
            if parent >= 0:
                cv2.line(out, tuple(p[parent]), tuple(p[j]), color, 1, cv2.LINE_AA, shift)
    return out


def _contact_sheet(tiles, cols=6):
    """Exemplar frames [(frame, tile)] in a grid with frame numbers."""
    tile = SHEET_TILE
    rows = (len(tiles) + cols - 1) // cols
    sheet = np.full((rows * tile, min(cols, len(tiles)) * tile, 3), 255, np.uint8)
    for i, (f, small) in enumerate(tiles):
        small = small.copy()
        cv2.putText(small, "%d" % f, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (90, 80, 70), 1, cv2.LINE_AA)
        r, c = divmod(i, cols)
        sheet[r * tile:(r + 1) * tile, c * tile:(c + 1) * tile] = small
    return sheet
