"""Paint the exemplar in Grease Pencil: Set Up Painting and Export Exemplar from Grease Pencil.

Set Up Painting makes (or reuses) a Grease Pencil object facing the ToonSynth camera (the scene camera,
or for the automatic side view a camera made from its projection) with one GP layer per puppet layer,
back to front, each with its own colour (a material per layer), the drawing guides as the camera's
background image sequence, the timeline on the source frames (timeline frame f = source frame f - 1 =
guide_000f.png) and onion skinning on.

Export reads every stroke of every layer at every keyed frame on the main thread (points, pressure,
strength, vertex colours, materials, layer opacity and tint, after the object's modifiers: as stored when
nothing changes what is shown, else through Blender's evaluation at each keyed frame), projects them
through the source skeleton's own projection and hands plain arrays to a worker thread, which has
child processes (one per core) rasterize each layer alone (stroke_raster) into
exemplar/NNNN/<layer>.png: full frame, straight alpha, the output size. Blender's renderer is not used, so the user's render settings are never touched
and it runs under --background without a GPU. What it does not reproduce, each named in a one-line
warning: texture, gradient and pattern strokes and fills (drawn as solid in their Base Color), holdout
materials, shader effects, layer blend modes other than Regular.

Grease Pencil API: everything version-specific is in the "GPv2" section below (Blender 3.4-4.2).
Blender 4.3+ (GPv3) replaced it: object type 'GREASEPENCIL', data with layers[].frames[].drawing whose
points are attributes ('position', 'radius' in world units, 'opacity', 'vertex_color'), materials and
onion skinning moved. That API is not implemented or tested here: on 4.3+ the operators say so.
"""
import json
import os
import shutil
import time

import bpy
import numpy as np
from mathutils import Matrix

from . import background, operators, panel_job, timer_steps
from ..drawing_guides import guide_path, write_guides
from ..puppet_file import load_puppet
from ..skeleton_file import save_skeleton
from ..stroke_raster import Stroke, linear_to_srgb, rasterize_files

GP_OBJECT = "ToonSynth Painting"
CAMERA_OBJECT = "ToonSynth Camera"
EXPORT_MARKER = ".toonsynth_gp_frames.json"  # in the exemplar folder: the frames the last export wrote
PAINT_DISTANCE = 10.0  # the drawing plane's distance in front of the camera (world units)
# Back to front for the default side view (the character's left side is the far side).
DEFAULT_LAYERS = ["l_upper_arm", "l_forearm", "l_thigh", "l_shin", "l_foot", "torso", "head",
                  "r_thigh", "r_shin", "r_foot", "r_upper_arm", "r_forearm"]


# ---- GPv2 (Blender 3.4-4.2): every Grease Pencil data access of the add-on ----------------------

def check_gp_api():
    if bpy.app.version >= (4, 3, 0):
        raise panel_job.PanelError("Grease Pencil: Blender %s uses Grease Pencil v3, which ToonSynth does not "
                                   "support yet (tested on 3.4): paint outside Blender and use Exemplar"
                                   % bpy.app.version_string)


def _new_gp_object(name):
    data = bpy.data.grease_pencils.new(name)
    return bpy.data.objects.new(name, data)


def _is_gp(obj):
    return obj is not None and obj.type == "GPENCIL"


def _gp_setup_layers(gpd, names, materials, obj):
    """One layer per name, stacked in the given order (first = back), onion skinning on."""
    for name in names:
        layer = gpd.layers.get(name) or gpd.layers.new(name, set_active=False)
        layer.use_onion_skinning = True
    for i, name in enumerate(names):  # layers[0] is drawn at the back
        layer = gpd.layers[name]
        current = list(gpd.layers).index(layer)
        while current > i:
            gpd.layers.move(layer, "DOWN")
            current -= 1
        while current < i:
            gpd.layers.move(layer, "UP")
            current += 1
    gpd.use_onion_skinning = True
    gpd.onion_mode = "RELATIVE"  # the neighbouring keyframes (the painted frames), one either side
    gpd.ghost_before_range = gpd.ghost_after_range = 1
    for name, mat in zip(names, materials):
        gpd.layers[name].channel_color = mat.grease_pencil.color[:3]
    gpd.layers.active = gpd.layers[names[-1]]


def gp_material(name, rgb):
    """A solid stroke + fill Grease Pencil material (the layer's swatch)."""
    mat = bpy.data.materials.get(name)
    if mat is None:
        mat = bpy.data.materials.new(name)
        bpy.data.materials.create_gpencil_data(mat)
    gs = mat.grease_pencil
    gs.show_stroke, gs.show_fill = True, True
    gs.color = tuple(rgb) + (1.0,)
    gs.fill_color = tuple(v * 0.8 + 0.2 for v in rgb) + (1.0,)
    return mat


def gp_keyed_frames(obj):
    """Sorted timeline frames at which any layer of the GP object has a keyframe."""
    return sorted({f.frame_number for layer in obj.data.layers for f in layer.frames})


def _layer_strokes(obj, layer, frame, matrix, warnings):
    """The strokes of the layer's GP frame `frame` (None: nothing shown): (world points (N, 3), world
    radii (N,), line RGBA (N, 4) linear or None, fill RGBA (4,) linear or None, dots)."""
    if frame is None:
        return []
    gpd = obj.data
    pix = gpd.pixel_factor
    screen_space = gpd.stroke_thickness_space == "SCREENSPACE"
    scale = float(np.mean(matrix.to_scale()))
    out = []
    for st in frame.strokes:
        n = len(st.points)
        if n == 0 or st.material_index >= len(obj.material_slots):
            continue
        mat = obj.material_slots[st.material_index].material
        gs = mat.grease_pencil if mat is not None else None
        if gs is None or gs.hide:
            continue
        co = np.empty(n * 3, np.float64)
        st.points.foreach_get("co", co)
        pressure, strength, vcol = np.empty(n), np.empty(n), np.empty(n * 4)
        st.points.foreach_get("pressure", pressure)
        st.points.foreach_get("strength", strength)
        st.points.foreach_get("vertex_color", vcol)
        co = co.reshape(n, 3) @ np.array(matrix)[:3, :3].T + np.array(matrix)[:3, 3]
        vcol = vcol.reshape(n, 4)
        # The GP engine's line width: max(1, line_width * pressure * object scale + layer thickness change)
        # pixel_factor / 1000 world units either side of the line (world-space thickness).
        thick = np.maximum(1.0, st.line_width * pressure * scale + layer.line_change)
        radii = thick * pix / 1000.0
        line = fill = None
        if gs.show_stroke:
            base = np.array(gs.color, np.float64)
            rgb = base[:3] * (1 - vcol[:, 3:]) + vcol[:, :3] * vcol[:, 3:]
            line = np.concatenate([rgb, (base[3] * strength)[:, None]], axis=1)
            if gs.stroke_style != "SOLID":
                warnings.add(_unsupported_style(mat, "stroke", gs.stroke_style, gs.stroke_image))
        if gs.show_fill and n >= 3:
            base = np.array(gs.fill_color, np.float64)
            vf = np.array(st.vertex_color_fill, np.float64)
            fill = np.concatenate([base[:3] * (1 - vf[3]) + vf[:3] * vf[3], base[3:]])
            if gs.fill_style != "SOLID":
                warnings.add(_unsupported_style(mat, "fill", gs.fill_style, gs.fill_image))
        if gs.use_stroke_holdout or gs.use_fill_holdout:
            warnings.add("material '%s': holdout (erasing what is under it) is not reproduced: its strokes are "
                         "exported in their colour" % mat.name)
        out.append((co, radii, line, fill, gs.mode != "LINE", screen_space))
    return out


def _unsupported_style(mat, part, style, image):
    """The one-line warning for a stroke or fill style the export does not draw (only Solid is drawn)."""
    what = {"TEXTURE": "texture%s" % (" '%s'" % image.name if image is not None else ""),
            "GRADIENT": "gradient", "PATTERN": "pattern"}.get(style, style.lower())
    return ("material '%s': its %s %s is not reproduced: exported as solid %s in the %s's Base Color (only Solid "
            "strokes and fills are drawn as they look)" % (mat.name, what, part, part, part))


def _animated(idb):
    ad = idb.animation_data if idb is not None else None
    return ad is not None and (ad.action is not None or len(ad.drivers) or len(ad.nla_tracks))


def shown_as_stored(obj, scene):
    """True when what the GP object shows at a frame is the strokes stored in each layer's keyframe at or
    before it, placed by the object's matrix: no modifiers (time offset, build, noise...), no parent or
    constraints, no animation, drivers or NLA on the object, its data (layer opacity, tint, transforms) or
    its materials, no layer parented, transformed or locked to its current frame, and no time remapping in
    the scene (Blender shows frame f * new / old there). Its keyed frames
    are then read from layer.frames without changing the scene frame; else from Blender's evaluation at
    each (scene.frame_set), as sampling.py does for armatures not posed by their action alone."""
    if len(obj.grease_pencil_modifiers) or obj.parent is not None or len(obj.constraints):
        return False
    if scene.render.frame_map_old != scene.render.frame_map_new:
        return False
    if _animated(obj) or _animated(obj.data) or any(_animated(slot.material) for slot in obj.material_slots):
        return False
    return all(layer.parent is None and not layer.lock_frame and tuple(layer.location) == (0.0, 0.0, 0.0)
               and tuple(layer.rotation) == (0.0, 0.0, 0.0) and tuple(layer.scale) == (1.0, 1.0, 1.0)
               for layer in obj.data.layers)


def _shown_frame(layer, f):
    """The layer's keyframe shown at timeline frame f: its last at or before f (None before its first, as
    Blender shows nothing there). Looked up at each read: the modal export yields to the interface between
    frames, and a keyframe deleted meanwhile must not be read."""
    shown = None
    for fr in layer.frames:
        if fr.frame_number <= f and (shown is None or fr.frame_number > shown.frame_number):
            shown = fr
    return shown


def unsupported_look(obj):
    """One-line warnings for what the export of `obj` does not draw at all: shader effects, layer blend
    modes other than Regular (the export draws every layer alone, as the exemplar needs)."""
    out = ["object '%s': shader effect '%s' (%s) is not reproduced" % (obj.name, fx.name, fx.type.lower())
           for fx in obj.shader_effects if fx.show_render or fx.show_viewport]
    out += ["layer '%s': blend mode %s is not reproduced (exported as Regular)" % (layer.info, layer.blend_mode.title())
            for layer in obj.data.layers if layer.blend_mode != "REGULAR"]
    return out


def _layer_look(layer):
    return float(layer.opacity), np.array(layer.tint_color, np.float64), float(layer.tint_factor)


# ---- camera, layers, set-up ----------------------------------------------------------------------

def camera_from_projection(scene, P, width, height, name=CAMERA_OBJECT):
    """An orthographic camera (made or updated) whose world -> pixel map is the orthographic 3 x 4 P."""
    P = np.asarray(P, np.float64)
    s = np.linalg.norm(P[0, :3])
    right, up = P[0, :3] / s, -P[1, :3] / s
    back = np.cross(right, up)  # the camera looks along -back
    centre = right * (width / 2 - P[0, 3]) / s + up * (P[1, 3] - height / 2) / s
    obj = bpy.data.objects.get(name)
    if obj is None or obj.type != "CAMERA":
        obj = bpy.data.objects.new(name, bpy.data.cameras.new(name))
    if obj.name not in scene.collection.objects and not any(obj.name in c.objects for c in scene.collection.children_recursive):
        scene.collection.objects.link(obj)
    obj.data.type = "ORTHO"
    obj.data.ortho_scale = max(width, height) / s
    obj.data.sensor_fit = "AUTO"
    obj.data.shift_x = obj.data.shift_y = 0.0
    obj.data.clip_start, obj.data.clip_end = 0.1, 1000.0
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = right, up, back, centre + back * 100
    obj.matrix_world = Matrix(m.tolist())
    return obj


def toonsynth_camera(context, skel):
    """The camera the source skeleton is projected through: the scene camera (Scene Camera mode), else an
    orthographic 'ToonSynth Camera' made from the automatic side view (made the scene camera)."""
    s, scene = context.scene.toonsynth, context.scene
    if s.camera_mode == "SCENE":
        if scene.camera is None:
            raise panel_job.PanelError("Camera: scene '%s' has no camera" % scene.name)
        return scene.camera
    if abs(skel.projection[2, :3]).max() > 1e-12:
        raise panel_job.PanelError("Camera: the automatic view is not orthographic")  # never: it is by construction
    cam = camera_from_projection(scene, skel.projection, skel.width, skel.height)
    scene.camera = cam
    return cam


def painting_layers(s):
    """The GP layer names back to front: the puppet's layers, else Layer Order, else the exemplar's
    layers.txt, else the user guide's twelve typical layers; and where they came from."""
    folder = bpy.path.abspath(s.puppet_dir) if s.puppet_dir.strip() else ""
    if folder and os.path.isfile(os.path.join(folder, "puppet.json")):
        return [l["name"] for l in load_puppet(folder)["layers"]], "the puppet"
    if s.puppet_layers.strip():
        return [n.strip() for n in s.puppet_layers.split(",") if n.strip()], "Layer Order"
    ex = bpy.path.abspath(s.exemplar_dir) if s.exemplar_dir.strip() else ""
    order = os.path.join(ex, operators.LAYER_ORDER_FILE)
    if ex and os.path.isfile(order):
        with open(order, encoding="utf-8") as f:
            return [ln.strip() for ln in f if ln.strip()], order
    return list(DEFAULT_LAYERS), "the default layers"


def layer_swatch(i, n):
    """A distinct, saturated colour per layer (hues spread by the golden angle)."""
    import colorsys
    return colorsys.hsv_to_rgb((i * 0.618034) % 1.0, 0.75, 0.9)


def gp_painting_object(context, create=True):
    obj = bpy.data.objects.get(GP_OBJECT)
    if _is_gp(obj) or not create:
        return obj if _is_gp(obj) else None
    obj = _new_gp_object(GP_OBJECT)
    context.scene.collection.objects.link(obj)
    return obj


def set_up_painting(context):
    """Make or reuse the painting object, layers, swatches, guides background, timeline, onion skin;
    returns (object, layer names, where the names came from, number of source frames)."""
    check_gp_api()
    s, scene = context.scene.toonsynth, context.scene
    out = panel_job.settings_folder(s.output_dir, "Output", must_exist=False)
    skel = panel_job.source_skeleton(context, out)
    names, origin = painting_layers(s)
    if len(set(names)) != len(names) or not names:
        raise panel_job.PanelError("Layer Order: layer names must be unique and not empty")
    cam = toonsynth_camera(context, skel)
    guides = os.path.join(out, operators.GUIDES_DIR)
    if operators.guides_drift(out, skel) is not None or not os.path.isfile(guide_path(guides, 0)):
        write_guides(skel, guides)
        save_skeleton(os.path.join(guides, operators.GUIDES_SKELETON), skel)
    n = len(skel.joints)

    obj = gp_painting_object(context)
    obj.matrix_world = cam.matrix_world @ Matrix.Translation((0.0, 0.0, -PAINT_DISTANCE))
    obj.data.pixel_factor = 1.0
    materials = [gp_material("ToonSynth %s" % name, layer_swatch(i, len(names))) for i, name in enumerate(names)]
    for mat in materials:
        if mat.name not in obj.data.materials:
            obj.data.materials.append(mat)
    _gp_setup_layers(obj.data, names, materials, obj)

    # The drawing guides behind the strokes: guide_0001.png at timeline frame 1.
    img_name = "ToonSynth Guides"
    old = bpy.data.images.get(img_name)
    if old is not None:
        bpy.data.images.remove(old)
    img = bpy.data.images.load(guide_path(guides, 0))
    img.name, img.source = img_name, "SEQUENCE"
    cd = cam.data
    bg = next((b for b in cd.background_images if b.image is None or b.image.name == img_name), None) \
        or cd.background_images.new()
    bg.image, bg.alpha, bg.display_depth, bg.frame_method = img, 0.6, "BACK", "FIT"
    bg.image_user.frame_start, bg.image_user.frame_duration, bg.image_user.frame_offset = 1, n, 0
    bg.image_user.use_auto_refresh = True
    cd.show_background_images = True

    scene.frame_start, scene.frame_end = 1, n
    scene.render.resolution_x, scene.render.resolution_y = skel.width, skel.height
    scene.render.resolution_percentage = 100
    ts = scene.tool_settings
    ts.gpencil_stroke_placement_view3d = "ORIGIN"
    ts.gpencil_sculpt.lock_axis = "VIEW"
    if not s.exemplar_dir.strip():
        s.exemplar_dir = os.path.join(out, "exemplar")
    return obj, names, origin, n


# ---- export ------------------------------------------------------------------------------------

def _view_dirs(P, pts):
    """Unit viewing directions (camera to point) at world points under the 3 x 4 projection P."""
    P = np.asarray(P, np.float64)
    if np.abs(P[2, :3]).max() < 1e-12:  # orthographic: one direction
        d = np.cross(P[0, :3], P[1, :3])
        return np.broadcast_to(d / np.linalg.norm(d), pts.shape)
    centre = np.linalg.svd(P)[2][-1]
    centre = centre[:3] / centre[3]
    d = pts - centre
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def project(P, pts):
    h = pts @ P[:, :3].T + P[:, 3]
    return h[:, :2] / h[:, 2:3]


def _pixel_strokes(items, P, look):
    """World strokes of one layer -> stroke_raster.Strokes in output pixels (sRGB colours)."""
    opacity, tint, tint_factor = look
    strokes = []
    for co, radii, line, fill, dots, screen_space in items:
        px = project(P, co)
        if screen_space:
            rpx = radii * 1000.0 / 2.0  # screen-space thickness is a width in pixels
        else:
            view = _view_dirs(P, co)
            side = np.cross(view, np.where(np.abs(view[:, 2:3]) < 0.9, [[0, 0, 1.0]], [[1.0, 0, 0]]))
            side /= np.linalg.norm(side, axis=1, keepdims=True)
            rpx = np.linalg.norm(project(P, co + side * radii[:, None]) - px, axis=1)

        def look_of(rgba):
            if rgba is None:
                return None
            rgba = np.array(rgba, np.float64)
            rgba[..., :3] = rgba[..., :3] * (1 - tint_factor) + tint[:3] * tint_factor
            rgba[..., 3] *= opacity
            return linear_to_srgb(rgba)
        line, fill = look_of(line), look_of(fill)
        if dots and line is not None:
            strokes += [Stroke(px[i:i + 1], rpx[i:i + 1], line[i]) for i in range(len(px))]
            line = None
        if line is not None or fill is not None:
            strokes.append(Stroke(px, rpx, line, fill))
    return strokes


def collect_painting(context, obj, layer_names, projection, n_frames):
    """Main thread: every keyed frame's strokes per layer in pixels: {exemplar frame: {layer: [Stroke]}},
    plus warnings. Read as stored where that is what the object shows (shown_as_stored), else the scene
    frame is stepped through the keyed frames (modifiers, animation) and restored."""
    return timer_steps.drain(collect_painting_steps(context, obj, layer_names, projection, n_frames))


def collect_painting_steps(context, obj, layer_names, projection, n_frames):
    """collect_painting as a generator yielding after each keyed frame (the modal operator reads a few per
    timer tick); closed early, it restores the scene frame."""
    missing = [n for n in layer_names if obj.data.layers.get(n) is None]
    if missing:
        raise panel_job.PanelError("Grease Pencil: object '%s' has no layer '%s' (Set Up Painting makes one per "
                                   "puppet layer)" % (obj.name, missing[0]))
    keyed = gp_keyed_frames(obj)
    if not keyed:
        raise panel_job.PanelError("Grease Pencil: object '%s' has no keyframes: draw the exemplar frames first"
                                   % obj.name)
    outside = [f for f in keyed if not 1 <= f <= n_frames]
    if outside:
        raise panel_job.PanelError("Grease Pencil: keyframe at frame %d is outside the source frames 1-%d "
                                   "(timeline frame f is source frame f - 1)" % (outside[0], n_frames))
    warnings, frames = set(), {}

    def read(gp, f, shown):  # gp: the object (as stored) or its evaluated copy; shown(layer name): its GP frame
        frames[f - 1] = {}
        for name in layer_names:
            layer = gp.data.layers[name]
            items = _layer_strokes(gp, layer, shown(name), gp.matrix_world, warnings)
            frames[f - 1][name] = _pixel_strokes(items, projection, _layer_look(layer))
    if shown_as_stored(obj, context.scene):
        # Nothing to evaluate: no frame change, so no depsgraph update and no viewport redraw per keyed frame.
        for f in keyed:
            read(obj, f, lambda name: _shown_frame(obj.data.layers[name], f))
            yield
        return frames, sorted(warnings) + unsupported_look(obj)
    scene = context.scene
    current = scene.frame_current
    try:
        for f in keyed:
            scene.frame_set(f)
            ev = obj.evaluated_get(context.evaluated_depsgraph_get())
            read(ev, f, lambda name: ev.data.layers[name].active_frame)
            yield
    finally:
        scene.frame_set(current)
    return frames, sorted(warnings) + unsupported_look(obj)


def write_exemplar(frames, layer_names, exemplar_dir, width, height, progress=None, cancel=None, workers=0,
                   on_start=None, on_cancel=None):
    """Worker thread (no bpy): rasterize every layer of every frame into exemplar_dir/NNNN/<layer>.png (in
    child processes, one per core: stroke_raster.rasterize_files) and write layers.txt. Each frame folder
    is written under a temporary name and renamed, so a cancelled export leaves only complete frames;
    frames the previous export wrote and that are no longer keyed are removed (other folders are left
    alone). Returns the frame numbers written."""
    os.makedirs(exemplar_dir, exist_ok=True)
    marker = os.path.join(exemplar_dir, EXPORT_MARKER)
    previous = []
    if os.path.isfile(marker):
        try:
            with open(marker) as fh:
                previous = [int(v) for v in json.load(fh)]
        except (ValueError, TypeError, OSError):
            previous = []
    order = os.path.join(exemplar_dir, operators.LAYER_ORDER_FILE)
    with open(order + ".tmp", "w", encoding="utf-8") as fh:
        fh.write("\n".join(layer_names) + "\n")
    os.replace(order + ".tmp", order)
    pid = os.getpid()
    tmp = {i: os.path.join(exemplar_dir, ".%04d.tmp%d" % (i, pid)) for i in frames}
    items = [(os.path.join(tmp[i], name + ".png"), frames[i][name]) for i in sorted(frames) for name in layer_names]
    frame_of = {os.path.join(tmp[i], name + ".png"): (i, name) for i in frames for name in layer_names}
    remaining = {i: len(layer_names) for i in frames}
    written = []

    def on_written(path):
        i, name = frame_of[path]
        remaining[i] -= 1
        if remaining[i] == 0:  # the frame is complete: in place in one rename
            final = os.path.join(exemplar_dir, "%04d" % i)
            if os.path.isdir(final):
                shutil.rmtree(final)
            os.replace(tmp[i], final)
            written.append(i)
        if progress:
            progress((len(items) - sum(remaining.values())) / len(items), "frame %04d, layer %s" % (i, name))

    for folder in tmp.values():
        shutil.rmtree(folder, ignore_errors=True)
        os.makedirs(folder)
    try:
        rasterize_files(items, width, height, workers, on_written, cancel, on_start, on_cancel)
    finally:
        for folder in tmp.values():
            shutil.rmtree(folder, ignore_errors=True)
    for i in previous:
        if i not in frames and os.path.isdir(os.path.join(exemplar_dir, "%04d" % i)):
            shutil.rmtree(os.path.join(exemplar_dir, "%04d" % i))
    with open(marker + ".tmp", "w") as fh:
        json.dump(sorted(frames), fh)
    os.replace(marker + ".tmp", marker)
    return written


def prepare_export_steps(context):
    """Main thread: checks, strokes in pixels, as a generator yielding after each keyed frame read;
    returns (info, work(progress, cancel))."""
    check_gp_api()
    s = context.scene.toonsynth
    out = panel_job.settings_folder(s.output_dir, "Output", must_exist=False)
    obj = gp_painting_object(context, create=False)
    if obj is None:
        raise panel_job.PanelError("Grease Pencil: no '%s' object: use Set Up Painting first" % GP_OBJECT)
    skel = panel_job.source_skeleton(context, out)
    names = [l.info for l in obj.data.layers]
    wanted, _ = painting_layers(s)
    if set(wanted) <= set(names):
        names = wanted
    t0 = time.monotonic()
    frames, warnings = yield from collect_painting_steps(context, obj, names, skel.projection, len(skel.joints))
    exemplar = panel_job.settings_folder(s.exemplar_dir, "Exemplar", must_exist=False) if s.exemplar_dir.strip() \
        else os.path.join(out, "exemplar")
    info = {"exemplar": exemplar, "frames": sorted(frames), "layers": names, "warnings": warnings,
            "collect_s": time.monotonic() - t0}

    def work(progress, cancel):
        return write_exemplar(frames, names, exemplar, skel.width, skel.height, progress, cancel,
                              workers=panel_job._workers(), on_start=background.child_priority,
                              on_cancel=background.normal_priority)
    return info, work


class TOONSYNTH_OT_setup_painting(operators._Reporting, bpy.types.Operator):
    """Make (or reuse) a Grease Pencil object in front of the ToonSynth camera with one layer per puppet
    layer (back to front, a colour each), the drawing guides as the camera background, the timeline on
    the source frames and onion skinning on"""
    bl_idname = "toonsynth.setup_painting"
    bl_label = "Set Up Painting"
    bl_options = {"REGISTER", "UNDO"}

    poll = classmethod(lambda cls, context: operators._settings_idle(context))

    def run(self, context):
        obj, names, origin, n = set_up_painting(context)
        operators.STATE.status = "Painting: %d layers, frames 1-%d" % (len(names), n)
        self.report({"INFO"}, "Grease Pencil '%s': %d layers from %s, timeline frames 1-%d = source frames 0-%d"
                    % (obj.name, len(names), origin, n, n - 1))
        return {"FINISHED"}


class TOONSYNTH_OT_export_gp_exemplar(operators._BackgroundOperator, bpy.types.Operator):
    """Write every layer of every keyed Grease Pencil frame alone as a full-frame, straight-alpha PNG
    (exemplar/NNNN/<layer>.png, the output size); Esc cancels, leaving only complete frames"""
    bl_idname = "toonsynth.export_gp_exemplar"
    bl_label = "Export Exemplar from Grease Pencil"
    verb = "Export"

    def _prepare_steps(self, context):
        info, work = yield from prepare_export_steps(context)
        for w in info["warnings"]:
            self.report({"WARNING"}, w)
        return info, work

    def done(self, context, info, written):
        s = bpy.context.scene.toonsynth
        s.exemplar_dir = info["exemplar"]
        return "Exported %d frames x %d layers = %d PNGs into %s" % (
            len(written), len(info["layers"]), len(written) * len(info["layers"]), info["exemplar"])


_classes = (TOONSYNTH_OT_setup_painting, TOONSYNTH_OT_export_gp_exemplar)


register, unregister = bpy.utils.register_classes_factory(_classes)
