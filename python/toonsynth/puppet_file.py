"""Puppet files: the template puppet P, the segmented exemplar S_s, and the analysed style-aware puppet.

Layout (documented in docs/puppet-format.md):
    <puppet>/puppet.json                template: canvas, joints, layers (back to front), junctions
    <puppet>/layers/<index>.png         layer RGBA, 8-bit; <index>.labels.png: 16-bit sub-labels
    <puppet>/analysis/analysis.json     per-frame analysis: frames, textures (P_t paths), vertex counts
    <puppet>/analysis/analysis.npz      uncompressed arrays: P_d vertices, S_p, S_o, mesh check data
Everything reloads bit-exactly (PNG is lossless, JSON floats round-trip, NPZ stores raw float64).
"""
import json
import os

import cv2
import numpy as np

from .atomic_file import write_atomic
from .json_input import expect, expect_point, read_json
from .puppet_create import PuppetError

PUPPET_FORMAT = "toonsynth-puppet"
ANALYSIS_FORMAT = "toonsynth-style-aware-puppet"
FORMAT_VERSION = 1


_write_atomic = write_atomic  # analysis.py writes its cache files through the same path


def _write_png(path, image):
    def write(tmp):
        ok, buf = cv2.imencode(".png", image)
        if not ok:
            raise PuppetError(f"{path}: could not encode PNG")
        with open(tmp, "wb") as f:
            f.write(buf.tobytes())
    _write_atomic(path, write)


def _write_json(path, obj):
    def write(tmp):
        with open(tmp, "w") as f:
            json.dump(obj, f, indent=1, allow_nan=False)  # never write what read_json refuses
    _write_atomic(path, write)


def write_rgba(path, rgba):
    _write_png(path, cv2.cvtColor(rgba, cv2.COLOR_RGBA2BGRA))


def _read(path, what):
    # Through OpenImageIO (the native module): one exception naming the file, nothing on stderr.
    from . import _native
    if not os.path.isfile(path):
        raise PuppetError(f"{what}: file '{path}' does not exist")
    try:
        return _native.read_image(path)
    except RuntimeError:
        raise PuppetError(f"{what}: '{path}' is not a readable image (corrupt or truncated)") from None


def read_rgba(path, what="image"):
    """An RGBA uint8 image (grey/RGB files get an opaque alpha); PuppetError naming the file if unreadable."""
    img = _read(path, what)
    if img.dtype == np.uint16:
        img = (img / 257).round().astype(np.uint8)
    elif img.dtype != np.uint8:
        raise PuppetError(f"{what}: '{path}' must be 8- or 16-bit")
    if img.ndim == 2:
        img = img[..., None]
    if img.shape[2] in (1, 2):  # grey (+ alpha)
        grey = np.repeat(img[..., :1], 3, axis=2)
        alpha = img[..., 1:2] if img.shape[2] == 2 else np.full_like(img[..., :1], 255)
        img = np.concatenate([grey, alpha], axis=2)
    elif img.shape[2] == 3:
        img = np.concatenate([img, np.full_like(img[..., :1], 255)], axis=2)
    return np.ascontiguousarray(img)


def read_labels(path, what="labels"):
    lab = _read(path, what)
    if lab.ndim != 2:
        raise PuppetError(f"{what}: '{path}' must be a single-channel label image")
    return lab.astype(np.int32)


# ---- template puppet -------------------------------------------------------------------------

def save_puppet(directory, puppet, progress=None):
    """Write a puppet dict (as puppet_create.create_puppet makes it) to a puppet directory;
    progress(fraction, text), when given, after each layer written."""
    os.makedirs(os.path.join(directory, "layers"), exist_ok=True)
    layers_json = []
    for i, layer in enumerate(puppet["layers"]):
        if progress:
            progress(i / len(puppet["layers"]), "writing layer %d of %d" % (i + 1, len(puppet["layers"])))
        image = f"layers/{i:03d}.png"
        write_rgba(os.path.join(directory, image), layer["rgba"])
        labels = None
        if layer.get("labels") is not None:
            lab = np.asarray(layer["labels"])
            if lab.min() < 0 or lab.max() > 65535:
                raise PuppetError(f"layer '{layer['name']}': sub-labels must be in 0..65535")
            labels = f"layers/{i:03d}.labels.png"
            _write_png(os.path.join(directory, labels), lab.astype(np.uint16))
        layers_json.append({"name": layer["name"], "image": image, "labels": labels, "depth": layer["depth"],
                            "follows": list(layer["follows"]),
                            "attachments": {j: list(p) for j, p in layer["attachments"].items()}})
    _write_json(os.path.join(directory, "puppet.json"), {
        "format": PUPPET_FORMAT, "version": FORMAT_VERSION,
        "canvas": {"width": puppet["width"], "height": puppet["height"]},
        "joint_names": list(puppet["joint_names"]), "layers": layers_json,
        "junctions": [{"layers": list(j["layers"]), "points": [list(p) for p in j["points"]]}
                      for j in puppet["junctions"]],
    })


def _read_meta(path, fmt, missing):
    """The JSON document at path, checked to be of format fmt; PuppetError(missing) when absent."""
    if not os.path.isfile(path):
        raise PuppetError(missing)
    meta = read_json(path, PuppetError, fmt + " file")
    if not isinstance(meta, dict):
        raise PuppetError(f"{path}: must be a JSON object, got {type(meta).__name__}")
    _check_format(meta, path, fmt)
    return meta


def _check_puppet_meta(meta, path):
    """puppet.json's fields, each checked where it is read so a broken file is one line naming the field:
    canvas, unique joint names, layers (unique names, images inside the puppet folder, known joints),
    junctions between two different named layers at finite points."""
    def need(obj, key, kinds, where):
        if key not in obj:
            raise PuppetError(f"{path}: '{where}' is required")
        return expect(obj[key], kinds, where, PuppetError, path)

    canvas = need(meta, "canvas", dict, "canvas")
    for k in ("width", "height"):
        v = need(canvas, k, int, "canvas." + k)
        if not 1 <= v <= 16384:
            raise PuppetError(f"{path}: 'canvas.{k}' must be 1..16384, got {v}")
    joints = need(meta, "joint_names", list, "joint_names")
    for i, j in enumerate(joints):
        expect(j, str, f"joint_names[{i}]", PuppetError, path)
    if len(set(joints)) != len(joints):
        raise PuppetError(f"{path}: 'joint_names' names a joint twice")
    layers = need(meta, "layers", list, "layers")
    if not layers:
        raise PuppetError(f"{path}: 'layers' is empty")
    names = []
    for i, layer in enumerate(layers):
        w = f"layers[{i}]"
        expect(layer, dict, w, PuppetError, path)
        name = need(layer, "name", str, w + ".name")
        if name in names:
            raise PuppetError(f"{path}: '{w}.name': two layers are named '{name}' (layer names must be unique)")
        names.append(name)
        for key in ("image", "labels"):
            if key == "labels" and layer.get(key) is None:
                continue
            rel = need(layer, key, str, f"{w}.{key}")
            if os.path.isabs(rel) or os.path.normpath(rel).startswith(".."):
                raise PuppetError(f"{path}: '{w}.{key}' {rel!r} must be a path inside the puppet folder")
        need(layer, "depth", (int, float), w + ".depth")
        follows = need(layer, "follows", list, w + ".follows")
        for k, j in enumerate(follows):
            expect(j, str, f"{w}.follows[{k}]", PuppetError, path)
            if j not in joints:
                raise PuppetError(f"{path}: '{w}.follows': layer '{name}' follows joint '{j}', which the rig "
                                  f"lacks (joint_names: {', '.join(joints)})")
        for j, p in need(layer, "attachments", dict, w + ".attachments").items():
            if j not in joints:
                raise PuppetError(f"{path}: '{w}.attachments': layer '{name}' is attached to joint '{j}', "
                                  "which the rig lacks")
            expect_point(p, f"{w}.attachments.{j}", PuppetError, path)
    for i, jn in enumerate(expect(meta.get("junctions", []), list, "junctions", PuppetError, path)):
        w = f"junctions[{i}]"
        expect(jn, dict, w, PuppetError, path)
        pair = need(jn, "layers", list, w + ".layers")
        if len(pair) != 2 or pair[0] == pair[1]:
            raise PuppetError(f"{path}: '{w}.layers' must name two different layers, got {json.dumps(pair)}")
        for k, n in enumerate(pair):
            expect(n, str, f"{w}.layers[{k}]", PuppetError, path)
            if n not in names:
                raise PuppetError(f"{path}: '{w}.layers' names layer '{n}', which the puppet lacks "
                                  f"(layers: {', '.join(names)})")
        points = need(jn, "points", list, w + ".points")
        if len(points) != 2:
            raise PuppetError(f"{path}: '{w}.points' must be two points [[x, y], [x, y]]")
        for k, p in enumerate(points):
            expect_point(p, f"{w}.points[{k}]", PuppetError, path)


def _check_format(meta, path, fmt):
    if meta.get("format") != fmt:
        raise PuppetError(f"{path}: not a {fmt} file (format is {meta.get('format')!r})")
    if not isinstance(meta.get("version"), int) or meta["version"] > FORMAT_VERSION:
        raise PuppetError(f"{path}: format version {meta.get('version')!r} is newer than this ToonSynth "
                          f"reads ({FORMAT_VERSION})")


def load_puppet(directory):
    """Read a puppet directory back into the dict save_puppet wrote (images bit-exact)."""
    path = os.path.join(directory, "puppet.json")
    meta = _read_meta(path, PUPPET_FORMAT, f"puppet: '{path}' does not exist")
    _check_puppet_meta(meta, path)
    h, w = meta["canvas"]["height"], meta["canvas"]["width"]
    layers = []
    for layer in meta["layers"]:
        rgba = read_rgba(os.path.join(directory, layer["image"]), f"layer '{layer['name']}'")
        if rgba.shape[:2] != (h, w):
            raise PuppetError(f"layer '{layer['name']}': image is {rgba.shape[1]}x{rgba.shape[0]}, "
                              f"the puppet canvas is {w}x{h}")
        labels = None
        if layer.get("labels"):
            lp = os.path.join(directory, layer["labels"])
            labels = read_labels(lp, f"layer '{layer['name']}' labels")
            if labels.shape != (h, w):
                raise PuppetError(f"layer '{layer['name']}' labels: '{lp}' is {labels.shape[1]}x{labels.shape[0]}, "
                                  f"the puppet canvas is {w}x{h}")
        layers.append({"name": layer["name"], "rgba": rgba, "labels": labels, "depth": layer["depth"],
                       "follows": list(layer["follows"]),
                       "attachments": {j: tuple(p) for j, p in layer["attachments"].items()}})
    for layer in layers:
        for j in layer["attachments"]:
            if j not in meta["joint_names"]:
                raise PuppetError(f"layer '{layer['name']}': attachment to joint '{j}', which the rig lacks")
    return {"height": h, "width": w, "joint_names": list(meta["joint_names"]), "layers": layers,
            "junctions": [{"layers": list(j["layers"]), "points": [list(p) for p in j["points"]]}
                          for j in meta["junctions"]]}


# ---- segmented exemplar S_s ------------------------------------------------------------------

def split_labeled_frame(color, labels, layer_labels):
    """Per-layer RGBA images from one colour image and a label map.

    color: (H, W, 3|4) uint8 RGB[A]; labels: (H, W) int; layer_labels: layer name -> label value
    (or a list of values). A layer gets the colour where the label matches, alpha 0 elsewhere."""
    color = np.asarray(color)
    labels = np.asarray(labels)
    if color.shape[:2] != labels.shape:
        raise PuppetError(f"labels: label map is {labels.shape[1]}x{labels.shape[0]}, "
                          f"the colour image is {color.shape[1]}x{color.shape[0]}")
    out = {}
    for name, values in layer_labels.items():
        mask = np.isin(labels, np.atleast_1d(values))
        rgba = np.zeros(labels.shape + (4,), np.uint8)
        rgba[..., :3] = color[..., :3]
        rgba[..., 3] = np.where(mask, color[..., 3] if color.shape[2] == 4 else 255, 0)
        rgba[~mask, :3] = 0
        out[name] = rgba
    return out


def exemplar_frame_indices(source_frame_count, step=1, offset=0):
    """Source frames an exemplar painted every `step`-th frame from `offset` covers."""
    return list(range(offset, source_frame_count, step))


def exemplar_frame_paths(directory, layer_names, source_frame_count, step=1, offset=0):
    """Paths of a per-layer exemplar: <directory>/<frame:04d>/<layer>.png for each covered frame.

    Returns [(source_frame, {layer: path})]. Raises PuppetError when the number of frame folders
    does not match the source (with step/offset), or when a frame lacks a layer."""
    if not os.path.isdir(directory):
        raise PuppetError(f"exemplar: directory '{directory}' does not exist")
    frames = exemplar_frame_indices(source_frame_count, step, offset)
    folders = sorted(d for d in os.listdir(directory) if d.isdigit() and os.path.isdir(os.path.join(directory, d)))
    found = [int(d) for d in folders]
    if found != frames:
        raise PuppetError(f"exemplar: '{directory}' has {len(found)} frame folders "
                          f"{found[:3]}{'...' if len(found) > 3 else ''}, the source has {source_frame_count} "
                          f"frames, painted every {step} from {offset}: expected {len(frames)} folders {frames[:3]}...")
    out = []
    for i, folder in zip(frames, folders):
        paths = {}
        for name in layer_names:
            p = os.path.join(directory, folder, f"{name}.png")
            if not os.path.isfile(p):
                raise PuppetError(f"exemplar frame {folder}: layer '{name}' is missing (no file '{p}')")
            paths[name] = p
        out.append((i, paths))
    return out


def load_exemplar_layers(paths, height=None, width=None):
    """Read one exemplar frame {layer: path} -> {layer: RGBA}; all layers must share one size."""
    out = {}
    for name, p in paths.items():
        rgba = read_rgba(p, f"exemplar layer '{name}'")
        if height is None:
            height, width = rgba.shape[:2]
        if rgba.shape[:2] != (height, width):
            raise PuppetError(f"exemplar layer '{name}': '{p}' is {rgba.shape[1]}x{rgba.shape[0]}, "
                              f"expected {width}x{height}")
        out[name] = rgba
    return out


# ---- analysed style-aware puppet ---------------------------------------------------------------

def save_analysis(directory, layer_names, meshes, frames, deformed, stylized_joints, source_joints,
                  textures, pose_difference=None, params=None):
    """Write the per-frame analysis of a puppet directory.

    frames: source frame indices (F,); deformed: per frame a list of (V_l, 2) arrays (P_d);
    stylized_joints / source_joints: (F, J, 2) S_p / S_o; textures: per frame {layer: path} (P_t);
    meshes: the LatticeMesh of each layer (rest vertices and cells are stored so a reload can check
    that P_d indexes the same mesh); pose_difference: optional (F, ...) P_p array; params: dict.
    """
    F = len(frames)
    adir = os.path.join(directory, "analysis")
    os.makedirs(adir, exist_ok=True)
    if len(deformed) != F or len(stylized_joints) != F or len(source_joints) != F or len(textures) != F:
        raise PuppetError(f"analysis: {F} frames, but deformed/stylized_joints/source_joints/textures have "
                          f"{len(deformed)}/{len(stylized_joints)}/{len(source_joints)}/{len(textures)} entries")
    arrays = {"frames": np.asarray(frames, np.int64),
              "stylized_joints": np.asarray(stylized_joints, np.float64),
              "source_joints": np.asarray(source_joints, np.float64)}
    for l, mesh in enumerate(meshes):
        arrays[f"vertices_{l:03d}"] = np.stack([np.asarray(d[l], np.float64) for d in deformed]) if F else \
            np.zeros((0,) + mesh.rest.shape)
        arrays[f"rest_{l:03d}"] = mesh.rest
        arrays[f"cells_{l:03d}"] = mesh.cells.astype(np.int32)
    if pose_difference is not None:
        arrays["pose_difference"] = np.asarray(pose_difference, np.float64)
    def write_npz(tmp):
        with open(tmp, "wb") as f:  # a file object: np.savez adds no suffix; uncompressed = raw bytes
            np.savez(f, **arrays)
    _write_atomic(os.path.join(adir, "analysis.npz"), write_npz)
    _write_json(os.path.join(adir, "analysis.json"), {
        "format": ANALYSIS_FORMAT, "version": FORMAT_VERSION, "layers": list(layer_names),
        "frames": [int(i) for i in frames], "vertex_counts": [int(m.rest.shape[0]) for m in meshes],
        "textures": [{name: t[name] for name in layer_names} for t in textures],
        "pose_difference": pose_difference is not None, "registration": params or {},
    })


def load_analysis(directory, meshes=None):
    """Read the analysis back: dict with frames, deformed (per frame, per layer (V, 2)), stylized_joints,
    source_joints, textures, pose_difference (or None), params. With meshes given, checks that the stored
    rest vertices and cells are exactly those meshes' (else the puppet changed since the analysis)."""
    adir = os.path.join(directory, "analysis")
    jpath = os.path.join(adir, "analysis.json")
    meta = _read_meta(jpath, ANALYSIS_FORMAT, f"analysis: '{jpath}' does not exist (run the analysis first)")
    with np.load(os.path.join(adir, "analysis.npz"), allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    names = meta["layers"]
    if meshes is not None:
        if len(meshes) != len(names):
            raise PuppetError(f"analysis: made for {len(names)} layers, the puppet has {len(meshes)}")
        for l, mesh in enumerate(meshes):
            if not (np.array_equal(arrays[f"rest_{l:03d}"], mesh.rest) and
                    np.array_equal(arrays[f"cells_{l:03d}"], mesh.cells)):
                raise PuppetError(f"analysis: layer '{names[l]}' mesh differs from the puppet's; re-run the analysis")
    F = len(meta["frames"])
    deformed = [[arrays[f"vertices_{l:03d}"][i] for l in range(len(names))] for i in range(F)]
    return {"layers": names, "frames": arrays["frames"], "deformed": deformed,
            "stylized_joints": arrays["stylized_joints"], "source_joints": arrays["source_joints"],
            "textures": meta["textures"], "pose_difference": arrays.get("pose_difference"),
            "params": meta["registration"]}
