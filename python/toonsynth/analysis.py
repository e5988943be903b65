"""Analysis: the style-aware puppet P_s = P + per painted frame (P_d, P_r, P_p, P_t) (paper 3.1).

For every painted source frame i: layered ARAP registration of the template puppet P to the
segmented exemplar S_s(i) gives P_d(i) and the stylized skeleton S_p(i); rectifying each layer by
P_d and fitting the residual elastic field gives P_r(i); the layer's pixels pulled back through both
give the rectified texture P_t(i). P_p(i) = S_p(i) - S_o(i) is formed by the motion stage from S_p
and S_o. Frames are independent: they run on threads (the native calls release the GIL), and one
frame can be re-run alone after a manual fix.

The result is cached in the job's cache folder (never in the inputs): analysis/analysis.json + .npz
(P_d, S_p, S_o; docs/puppet-format.md), residual.npz (P_r crops), textures/<frame>/<layer>.png (P_t
crops). A fingerprint of every input file and parameter decides whether the cache is up to date.
"""
import concurrent.futures
import hashlib
import json
import os
import re
import time

import numpy as np

from . import _native
from .cpus import worker_count
from .json_input import expect, expect_point, read_json
from .puppet_create import PuppetError, prepared_puppet
from .puppet_file import (_write_atomic, _write_json, load_analysis, load_exemplar_layers, load_puppet,
                          read_labels, read_rgba, save_analysis, write_rgba)

CACHE_VERSION = 9
RESIDUAL_CROP_MARGIN = 16  # px around each template layer's box that P_r is fitted on
# P_d's map reaches this far (px) past the lattice, each cell's map extended: the painted frame layer
# can lie past the deformed template (a tip P_d did not stretch to), and P_r must see all of it.
PD_MAP_EXTEND_PX = RESIDUAL_CROP_MARGIN


class AnalysisError(ValueError):
    pass


def exemplar_frames(exemplar_dir, layer_names, source_frame_count):
    """[(source frame, {layer: path})] of the painted frames: folders named by their source frame
    number (0-based, 4 digits), each with one <layer>.png per puppet layer; any subset of the source
    frames may be painted (every k-th frame, "on twos"). Optional sub-label maps <layer>.labels.png."""
    if not os.path.isdir(exemplar_dir):
        raise AnalysisError("exemplar: folder '%s' does not exist" % exemplar_dir)
    folders = sorted(d for d in os.listdir(exemplar_dir)
                     if d.isdigit() and os.path.isdir(os.path.join(exemplar_dir, d)))
    if not folders:
        raise AnalysisError("exemplar: '%s' holds no painted frames (expected folders 0000, 0001, ... with one "
                            "PNG per layer)" % exemplar_dir)
    out = []
    for d in folders:
        i = int(d)
        if i >= source_frame_count:
            raise AnalysisError("exemplar: frame folder '%s' is beyond the source motion's %d frames (0-%d)"
                                % (os.path.join(exemplar_dir, d), source_frame_count, source_frame_count - 1))
        paths = {}
        for name in layer_names:
            p = os.path.join(exemplar_dir, d, name + ".png")
            if not os.path.isfile(p):
                raise AnalysisError("exemplar frame %s: layer '%s' is missing (no file '%s')" % (d, name, p))
            paths[name] = p
        out.append((i, paths))
    return out


def _file_digest(path, h):
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)


def fingerprint(puppet_dir, frames, source_joints, analyzer):
    """Hash of every input the analysis reads: puppet files, exemplar files, S_o and every setting of
    the analyzer."""
    return _cache_keys(puppet_dir, frames, np.asarray(source_joints, np.float64), analyzer)[1]


def _combined(puppet_digest, frame_keys):
    """The whole analysis' fingerprint from its frames' keys (each already covers the puppet)."""
    h = hashlib.sha256(puppet_digest.encode())
    for i, key in frame_keys:
        h.update(b"%d:%s" % (i, key.encode()))
    return h.hexdigest()


def _puppet_digest(puppet_dir, params):
    h = hashlib.sha256()
    h.update(json.dumps({"cache_version": CACHE_VERSION, "params": params}, sort_keys=True).encode())
    for root, _, files in sorted(os.walk(puppet_dir)):
        for f in sorted(files):
            p = os.path.join(root, f)
            h.update(os.path.relpath(p, puppet_dir).encode())
            _file_digest(p, h)
    return h.hexdigest()


def _frame_inputs(h, i, paths):
    h.update(b"frame%d" % i)
    for name in sorted(paths):
        h.update(name.encode())
        _file_digest(paths[name], h)
        lab = _labels_path(paths[name])
        if os.path.isfile(lab):
            _file_digest(lab, h)
    if os.path.isfile(pins_path(paths)):
        _file_digest(pins_path(paths), h)


def _frame_key(puppet_digest, i, paths, source_pose):
    """What one painted frame's analysis depends on: the puppet, its own files, S_o(i)."""
    h = hashlib.sha256(puppet_digest.encode())
    _frame_inputs(h, i, paths)
    h.update(np.ascontiguousarray(source_pose, np.float64).tobytes())
    return h.hexdigest()


class _Checkpoints:
    """Each analysed frame is kept at once in <cache>/frames/<frame>.npz under its input key, so an
    interrupted analysis resumes with the frames it had finished (and a re-run after editing one
    frame only redoes that frame)."""

    def __init__(self, cache_dir, layer_count):
        self.dir = os.path.join(cache_dir, "frames")
        self.layers = layer_count

    def _path(self, i):
        return os.path.join(self.dir, "%04d.npz" % i)

    def load(self, i, key):
        try:
            with np.load(self._path(i), allow_pickle=False) as z:
                if str(z["key"]) != key:
                    return None
                L = self.layers
                return {"deformed": [z["deformed_%03d" % l] for l in range(L)],
                        "stylized_joints": z["stylized_joints"], "crops": [tuple(int(v) for v in c) for c in z["crops"]],
                        "residuals": [z["residual_%03d" % l] for l in range(L)],
                        "textures": [z["texture_%03d" % l] for l in range(L)],
                        "iterations": int(z["iterations"]), "final_mean_push": float(z["final_mean_push"])}
        except (OSError, KeyError, ValueError):
            return None

    def save(self, i, key, r):
        os.makedirs(self.dir, exist_ok=True)
        arrays = {"key": np.array(key), "stylized_joints": r["stylized_joints"], "crops": np.asarray(r["crops"], np.int32),
                  "iterations": np.array(r["iterations"]), "final_mean_push": np.array(r["final_mean_push"])}
        for l in range(self.layers):
            arrays["deformed_%03d" % l] = np.asarray(r["deformed"][l])
            arrays["residual_%03d" % l] = r["residuals"][l]
            arrays["texture_%03d" % l] = r["textures"][l]

        def write(tmp):
            with open(tmp, "wb") as f:
                np.savez(f, **arrays)
        _write_atomic(self._path(i), write)


def _labels_path(layer_png):
    return layer_png[:-len(".png")] + ".labels.png"


def pins_path(paths):
    """The frame's optional pins file: manual drags that fix a badly registered frame."""
    return os.path.join(os.path.dirname(next(iter(paths.values()))), "pins.json")


class Analyzer:
    """The template puppet prepared once; analyze_frame(frame) is then independent per frame."""

    def __init__(self, puppet_dir, cell_size=0, registration=None):
        self.puppet = load_puppet(puppet_dir)
        self.layer_names = [l["name"] for l in self.puppet["layers"]]
        try:
            self.prepared = prepared_puppet(self.puppet, cell_size=cell_size)
        except ValueError as exc:  # the native checks (sizes, points off the canvas) do not know the file
            raise PuppetError("%s: %s" % (os.path.join(puppet_dir, "puppet.json"), exc)) from None
        self.meshes = self.prepared.meshes
        self.cell_size = cell_size
        self.params = _native.RegistrationParams()
        for key, value in (registration or {}).items():
            setattr(self.params, key, value)
        self.template_alpha = [l["rgba"][..., 3] for l in self.puppet["layers"]]
        # The crop each layer's residual is fitted on (residual_batch's own, margin 16): P_d is only
        # needed there, so its dense map is computed over the crop alone.
        self.map_crops = [tuple(_native.layer_crop(a, RESIDUAL_CROP_MARGIN)) for a in self.template_alpha]
        self.template_labels = [None if l.get("labels") is None else np.asarray(l["labels"], np.int32)
                                for l in self.puppet["layers"]]

    def settings(self):
        """Every setting a frame's analysis reads (the cache key's parameters): the lattice cell size, the
        residual crop margin, how far P_d's map reaches past the lattice and every field of the registration
        parameters, set or left at its default."""
        reg = {k: getattr(self.params, k) for k, v in vars(type(self.params)).items() if isinstance(v, property)}
        return {"cell_size": self.cell_size, "residual_crop_margin": RESIDUAL_CROP_MARGIN,
                "pd_map_extend_px": PD_MAP_EXTEND_PX, "registration": reg}

    def load_frame(self, paths):
        """The frame's layers (puppet order) and optional sub-label maps; sizes checked against the canvas."""
        layers = load_exemplar_layers(paths, self.puppet["height"], self.puppet["width"])
        labels = []
        for name in self.layer_names:
            lp = _labels_path(paths[name])
            lab = read_labels(lp, "exemplar layer '%s' labels" % name) if os.path.isfile(lp) else None
            if lab is not None and lab.shape != layers[name].shape[:2]:
                raise AnalysisError("exemplar layer '%s' labels: '%s' is %dx%d, the layer '%s' is %dx%d" % (
                    name, lp, lab.shape[1], lab.shape[0], paths[name], layers[name].shape[1], layers[name].shape[0]))
            labels.append(lab)
        return [layers[n] for n in self.layer_names], labels

    def load_pins(self, paths):
        """pins.json of a frame: [{"layer": name, "template": [x, y], "frame": [x, y]}, ...] -> native pins.
        The lattice vertex nearest to the template point is held at the frame point. Points must lie
        within a canvas size of the canvas (a pin far off it is a typo, not a drag)."""
        p = pins_path(paths)
        if not os.path.isfile(p):
            return []
        items = expect(read_json(p, AnalysisError, "pins file"), list, "pins", AnalysisError, p)
        h, w = self.puppet["height"], self.puppet["width"]
        pins = []
        for n, it in enumerate(items):
            where = "pins[%d]" % n
            expect(it, dict, where, AnalysisError, p)
            unknown = sorted(set(it) - {"layer", "template", "frame"})
            missing = [k for k in ("layer", "template", "frame") if k not in it]
            if unknown or missing:
                raise AnalysisError("%s: '%s' %s; a pin is {\"layer\": name, \"template\": [x, y], \"frame\": [x, y]}"
                                    % (p, where, ("has an unknown key '%s'" % unknown[0]) if unknown
                                       else ("lacks '%s'" % missing[0])))
            expect(it["layer"], str, where + ".layer", AnalysisError, p)
            if it["layer"] not in self.layer_names:
                raise AnalysisError("%s: '%s.layer' names layer '%s', which the puppet lacks (layers: %s)"
                                    % (p, where, it["layer"], ", ".join(self.layer_names)))
            layer = self.layer_names.index(it["layer"])
            points = {}
            for key in ("template", "frame"):
                x, y = expect_point(it[key], "%s.%s" % (where, key), AnalysisError, p)
                if not (-w <= x <= 2 * w and -h <= y <= 2 * h):
                    raise AnalysisError("%s: '%s.%s' (%g, %g) lies more than a canvas size off the %dx%d canvas"
                                        % (p, where, key, x, y, w, h))
                points[key] = (x, y)
            rest = np.asarray(self.meshes[layer].rest)
            vertex = int(np.argmin(((rest - np.asarray(points["template"], np.float64)) ** 2).sum(axis=1)))
            pins.append((layer, vertex, points["frame"]))
        return pins

    def analyze_frame(self, frame_layers, frame_labels, source_joints, pins=(), cancel=None):
        """One painted frame -> dict deformed (P_d per layer), stylized_joints (S_p), residuals (P_r crops),
        crops (x, y, w, h per layer), textures (P_t crops, RGBA uint8)."""
        t0 = time.perf_counter()
        reg = self.prepared.register_frame(list(frame_layers), np.asarray(source_joints, np.float64),
                                           pins=list(pins), params=self.params,
                                           frame_labels=[None if l is None else l for l in frame_labels]
                                           if any(l is not None for l in frame_labels) else None,
                                           cancel=cancel)
        t1 = time.perf_counter()
        inputs = []
        for l, mesh in enumerate(self.meshes):
            crop = self.map_crops[l]
            d = {"map": mesh.dense_map(reg["deformed"][l], crop=crop, extend=PD_MAP_EXTEND_PX), "map_origin": crop[:2],
                 "template_mask": self.template_alpha[l], "frame_layer": frame_layers[l],
                 "template_layer": self.puppet["layers"][l]["rgba"]}
            if reg["hidden"][l] is not None:  # a layer cut where layers in front cover it
                d["frame_hidden"] = reg["hidden"][l]
            if self.template_labels[l] is not None and frame_labels[l] is not None:
                d["template_labels"] = self.template_labels[l]
                d["frame_labels"] = frame_labels[l]
            inputs.append(d)
        try:
            res = _native.residual_batch(inputs, crop_margin=RESIDUAL_CROP_MARGIN, cancel=cancel)
        except ValueError as exc:
            m = re.match(r"layers\[(\d+)\]", str(exc))
            if not m or "is empty" not in str(exc):
                raise
            raise AnalysisError("layer '%s' did not register: it landed off its painted pixels. Was the exemplar "
                                "painted over this source motion, with this camera and resolution? (or pin the "
                                "frame, docs/user-guide.md)" % self.layer_names[int(m.group(1))]) from None
        t2 = time.perf_counter()
        stylized = stylized_joints(self.puppet, self.meshes, reg["deformed"], [r["map"] for r in res],
                                   [r["crop"] for r in res], self.prepared.attachment_weights)
        missing = ~np.isfinite(stylized).all(axis=1)
        stylized[missing] = np.asarray(source_joints)[missing]  # joints no layer follows keep the source pose
        return {"deformed": reg["deformed"], "stylized_joints": stylized,
                "crops": [tuple(int(v) for v in r["crop"]) for r in res],
                "residuals": [np.asarray(r["field"], np.float32) for r in res],
                "maps": [r["map"] for r in res],  # P_d after P_r: template pixel -> frame, per crop
                "textures": [_to_rgba8(r["texture"]) for r in res],
                "iterations": reg["iterations"], "level_iterations": reg["level_iterations"],
                "final_mean_push": reg["final_mean_push"],
                "seconds": {"registration": t1 - t0, "residual": t2 - t1}}  # wall time of the two stages


def stylized_joints(puppet, meshes, deformed, maps, crops, weights=None):
    """S_p: every joint at the mean of the attachment points on it, each carried into the frame by its
    layer's full map P_d(x + P_r(x)) (the residual corrects P_d's ends, which is where joints sit: on
    the Pepper artwork the worst joint goes from 3.6 px with P_d alone to 1.7 px); an attachment the
    composed map does not reach (NaN there) falls back to its P_d position. NaN rows: no layer.
    weights: per layer, per attachment (PreparedPuppet.attachment_weights: less for a point far off
    its layer); None = all 1."""
    names = puppet["joint_names"]
    total, count = np.zeros((len(names), 2)), np.zeros(len(names))
    for l, (layer, mesh, d, m, (x0, y0, w, h)) in enumerate(zip(puppet["layers"], meshes, deformed, maps, crops)):
        m = np.asarray(m)
        for a, (joint, (px, py)) in enumerate(layer["attachments"].items()):
            wt = 1.0 if weights is None else weights[l][a]
            q = _bilinear(m, px - x0 - 0.5, py - y0 - 0.5)
            if q is None:
                q = np.asarray(mesh.deform_points(d, np.array([[px, py]], np.float64)))[0]
            j = names.index(joint)
            total[j] += wt * q
            count[j] += wt
    with np.errstate(invalid="ignore", divide="ignore"):
        return total / count[:, None]


def _bilinear(img, fx, fy):
    """Bilinear sample of an (H, W, 2) array at array coordinates (pixel centres at integers); None
    outside it or where a tap is NaN."""
    j, i = int(np.floor(fx)), int(np.floor(fy))
    if i < 0 or j < 0 or i + 1 >= img.shape[0] or j + 1 >= img.shape[1]:
        return None
    ax, ay = fx - j, fy - i
    q = (img[i, j] * (1 - ax) + img[i, j + 1] * ax) * (1 - ay) + (img[i + 1, j] * (1 - ax) + img[i + 1, j + 1] * ax) * ay
    return q.astype(np.float64) if np.isfinite(q).all() else None


def _to_rgba8(img):
    img = np.asarray(img)
    if img.dtype == np.uint8:
        return img
    return (np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8)


def _cache_keys(puppet_dir, frames, source_joints, analyzer):
    """({frame: checkpoint key}, fingerprint): every input file hashed once, with every setting of the
    analyzer (Analyzer.settings); the frames' keys make up the fingerprint."""
    puppet_digest = _puppet_digest(puppet_dir, analyzer.settings())
    keys = {i: _frame_key(puppet_digest, i, p, source_joints[i]) for i, p in frames}
    return keys, _combined(puppet_digest, [(i, keys[i]) for i, _ in frames])


def _stamp_matches(cache_dir, digest):
    stamp = os.path.join(cache_dir, "analysis", "fingerprint.txt")
    if not os.path.isfile(stamp):
        return False
    with open(stamp) as f:
        return f.read() == digest


def is_up_to_date(puppet_dir, exemplar_dir, source_joints, cache_dir, analyzer):
    """Whether analyze() with this analyzer would reuse the cache as it is (nothing to recompute)."""
    source_joints = np.asarray(source_joints, np.float64)
    frames = exemplar_frames(exemplar_dir, analyzer.layer_names, len(source_joints))
    return _stamp_matches(cache_dir, _cache_keys(puppet_dir, frames, source_joints, analyzer)[1])


def analyze(puppet_dir, exemplar_dir, source_joints, cache_dir, workers=0, force=False, only_frames=None,
            analyzer=None, progress=None, cancel=None):
    """Build (or reuse) the style-aware puppet in cache_dir; returns the cache folder.

    source_joints: (F, J, 2) S_o. only_frames: re-run these painted frames even when their inputs did
    not change. Frames whose inputs did not change since they were analysed are taken from their
    checkpoints (an interrupted run resumes). The cache files are written atomically at the end.
    analyzer: the prepared Analyzer of this puppet, which carries the registration settings (the
    caller's, when it renders next); default: one with the native defaults. The cache key covers every
    setting it holds (Analyzer.settings)."""
    analyzer = analyzer or Analyzer(puppet_dir)
    source_joints = np.asarray(source_joints, np.float64)
    frames = exemplar_frames(exemplar_dir, analyzer.layer_names, len(source_joints))
    keys, digest = _cache_keys(puppet_dir, frames, source_joints, analyzer)
    if not force and only_frames is None and _stamp_matches(cache_dir, digest):
        if progress:
            progress(1.0, "analysis up to date")
        return cache_dir

    checkpoints = _Checkpoints(cache_dir, len(analyzer.layer_names))
    results = {}
    if not force:
        for i, _ in frames:
            if only_frames is None or i not in only_frames:
                r = checkpoints.load(i, keys[i])
                if r is not None:
                    results[i] = r
    todo = [(i, p) for i, p in frames if i not in results]
    done = [0]

    def run(item):
        i, paths = item
        if cancel is not None and cancel.is_set():
            raise _native.Cancelled("cancelled")
        layers, labels = analyzer.load_frame(paths)
        try:
            r = analyzer.analyze_frame(layers, labels, source_joints[i], pins=analyzer.load_pins(paths), cancel=cancel)
        except AnalysisError as exc:
            raise AnalysisError("exemplar frame %04d: %s" % (i, exc)) from None
        checkpoints.save(i, keys[i], r)
        return i, r

    n_workers = worker_count(workers)
    with concurrent.futures.ThreadPoolExecutor(max_workers=max(1, min(n_workers, len(todo) or 1))) as pool:
        futures = [pool.submit(run, item) for item in todo]
        try:
            for fut in futures:
                i, r = fut.result()
                results[i] = r
                done[0] += 1
                if progress:
                    progress(done[0] / max(1, len(todo)), "analysed exemplar frame %d" % i)
        except BaseException:
            for fut in futures:  # a bad frame stops the run now, not after every other frame
                fut.cancel()
            raise

    order = [i for i, _ in frames]
    _save(cache_dir, analyzer, order, results, source_joints, digest)
    return cache_dir


def _save(cache_dir, analyzer, order, results, source_joints, digest):
    os.makedirs(cache_dir, exist_ok=True)
    tex_root = os.path.join(cache_dir, "textures")
    textures = []
    for i in order:
        d = os.path.join(tex_root, "%04d" % i)
        os.makedirs(d, exist_ok=True)
        entry = {}
        for l, name in enumerate(analyzer.layer_names):
            p = os.path.join(d, name + ".png")
            write_rgba(p, results[i]["textures"][l])
            entry[name] = os.path.relpath(p, cache_dir)
        textures.append(entry)
    arrays = {"crops": np.array([results[order[0]]["crops"]], np.int32).reshape(len(analyzer.layer_names), 4)}
    for k, i in enumerate(order):
        if [tuple(c) for c in results[i]["crops"]] != [tuple(c) for c in arrays["crops"]]:
            raise AnalysisError("analysis: frame %d has different layer crops than frame %d" % (i, order[0]))
        for l in range(len(analyzer.layer_names)):
            arrays["field_%04d_%03d" % (k, l)] = results[i]["residuals"][l]

    def write_npz(tmp):
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)
    _write_atomic(os.path.join(cache_dir, "residual.npz"), write_npz)
    save_analysis(cache_dir, analyzer.layer_names, analyzer.meshes, order,
                  [results[i]["deformed"] for i in order], [results[i]["stylized_joints"] for i in order],
                  [source_joints[i] for i in order], textures,
                  params={"iterations": [int(results[i]["iterations"]) for i in order]})
    def write_digest(tmp):
        with open(tmp, "w") as f:
            f.write(digest)
    _write_atomic(os.path.join(cache_dir, "analysis", "fingerprint.txt"), write_digest)


class StylePuppet:
    """The analysed style-aware puppet, read back from the cache: per painted frame k (source frame
    frames[k]) P_d meshes, S_p, P_r crops, and the paths of the P_t crops (texture(k, l) reads one)."""

    def __init__(self, cache_dir, analyzer):
        a = load_analysis(cache_dir, analyzer.meshes)
        if a["layers"] != analyzer.layer_names:
            raise AnalysisError("analysis: made for layers %s, the puppet has %s" % (a["layers"], analyzer.layer_names))
        self.layer_names = a["layers"]
        self.frames = [int(i) for i in a["frames"]]
        self.deformed = a["deformed"]
        self.stylized_joints = np.asarray(a["stylized_joints"])
        self.source_joints = np.asarray(a["source_joints"])
        with np.load(os.path.join(cache_dir, "residual.npz"), allow_pickle=False) as z:
            self.crops = [tuple(int(v) for v in c) for c in z["crops"]]
            self.residuals = [[z["field_%04d_%03d" % (k, l)] for l in range(len(self.layer_names))]
                              for k in range(len(self.frames))]
        # P_t images are kept for inspection; rendering samples the painted layers instead (transfer.py),
        # so they are read only when asked for.
        self.texture_paths = [[os.path.join(cache_dir, t[name]) for name in self.layer_names] for t in a["textures"]]

    def texture(self, k, l):
        """P_t of painted frame k, layer l: RGBA uint8 over the layer's crop."""
        return read_rgba(self.texture_paths[k][l], "cached texture")
