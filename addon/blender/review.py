"""Review Registration, Add Pin, Re-analyze Frame: see how each painted frame was understood, fix it by dragging.

Review Registration draws the registered puppet over one painted frame (core.review_overlay: every
layer's outline and lattice under P_d, S_p black, S_o grey) into the image 'ToonSynth Review', shown in
an Image Editor and as the ToonSynth camera's background (front), with the per-layer fit numbers and the
bad fits in the panel; Previous / Next step through the painted frames. The image is also written to
<Output>/review/NNNN.png.

Add Pin puts an empty ('ToonSynth Pin') on the lattice vertex of a layer nearest to the 3D cursor, on the
drawing plane in front of the ToonSynth camera; the artist drags it (G, in camera view, over the review
image) to where that point belongs in the painted frame. Re-analyze Frame writes the frame's pins into
its pins.json (template point = the vertex' rest position, frame point = the empty's position through
the source projection) and re-runs the analysis of that frame only (the other frames come from the
analysis checkpoints); the review is then redrawn.
"""
import json
import os

import bpy
import numpy as np
from bpy.props import EnumProperty, FloatProperty, IntProperty, StringProperty

from . import operators, painting, panel_job, timer_steps
from .properties import scene_settings_registration
from .. import analysis, pipeline, review_overlay
from ..puppet_file import write_rgba

REVIEW_IMAGE = "ToonSynth Review"
PIN_PREFIX = "ToonSynth Pin"
_state = {}  # the loaded analysis, kept between clicks: key -> (analyzer, style puppet, skeleton)


def _layer_items(self, context):
    st = _state.get("current")
    names = st["analyzer"].layer_names if st else []
    # Blender keeps no reference to dynamic enum strings: the list is held here.
    _state["layer_items"] = [("", "Nearest to the 3D Cursor", "The layer whose registered lattice is nearest to "
                              "the 3D cursor")] + [(n, n, "Pin layer '%s'" % n) for n in names]
    return _state["layer_items"]


class ToonSynthReviewSettings(bpy.types.PropertyGroup):
    frame_index: IntProperty(name="Painted Frame", default=0, min=0,
                             description="Which painted exemplar frame is reviewed (0 = the first painted one)")
    iou_min: FloatProperty(name="Overlap Bar", default=review_overlay.IOU_MIN, min=0.0, max=1.0,
                           description="A layer whose registered outline overlaps its painted pixels less than "
                                       "this (intersection over union) is listed as a bad fit")
    report: StringProperty(default="", options={"SKIP_SAVE"})  # JSON of the last review, for the panel
    pin_layer: EnumProperty(name="Layer", items=_layer_items)


def _paths(context):
    s = context.scene.toonsynth
    out = panel_job.settings_folder(s.output_dir, "Output", must_exist=False)
    puppet = panel_job.puppet_folder(s)
    if not os.path.isfile(os.path.join(puppet, "puppet.json")):
        raise panel_job.PanelError("Puppet: no puppet in '%s' (puppet.json missing): use Create Puppet from "
                                   "Exemplar Frame first" % puppet)
    cache = os.path.join(out, "cache", "style_puppet")
    if not os.path.isfile(os.path.join(cache, "analysis", "analysis.json")):
        raise panel_job.PanelError("Review: no analysis in '%s': use Analyze Exemplar first" % cache)
    return out, puppet, cache, panel_job.exemplar_folder(s)


def load_review_state(context, reload=False):
    """The analysis of the panel's puppet and exemplar (loaded once, again when its files changed)."""
    out, puppet, cache, exemplar = _paths(context)
    stamp = os.path.getmtime(os.path.join(cache, "analysis", "analysis.json"))
    key = (puppet, cache, exemplar, stamp)
    st = _state.get("current")
    if reload or st is None or st["key"] != key:
        an = st["analyzer"] if st and st["key"][0] == puppet else analysis.Analyzer(puppet)
        style = analysis.StylePuppet(cache, an)
        skel = panel_job.source_skeleton(context, out)
        frames = dict(analysis.exemplar_frames(exemplar, an.layer_names, len(skel.joints)))
        st = {"key": key, "analyzer": an, "style": style, "skel": skel, "frames": frames, "out": out,
              "exemplar": exemplar}
        _state["current"] = st
    return st


def review_current(context):
    """Review the settings' painted frame: returns the review dict, the overlay image and its PNG path."""
    st = load_review_state(context)
    rs = context.scene.toonsynth_review
    style, an = st["style"], st["analyzer"]
    k = min(rs.frame_index, len(style.frames) - 1)
    rs.frame_index = k
    layers, _ = an.load_frame(st["frames"][style.frames[k]])
    review = review_overlay.review_frame(an, style, k, layers, iou_min=rs.iou_min)
    h, w = an.puppet["height"], an.puppet["width"]
    img = review_overlay.overlay_image(review, layers, w, h)
    path = os.path.join(st["out"], "review", "%04d.png" % review["frame"])
    os.makedirs(os.path.dirname(path), exist_ok=True)
    write_rgba(path, img)
    rs.report = json.dumps({"frame": review["frame"], "k": k, "count": len(style.frames),
                            "layers": [[e["name"], round(e["iou"], 3), e["flipped"], round(e["turn_deg"], 1)]
                                       for e in review["layers"]], "bad": review["bad"]})
    return review, img, path


def _show(context, img_rgba, path):
    """The overlay as the image 'ToonSynth Review': in an Image Editor and in front of the camera view."""
    h, w = img_rgba.shape[:2]
    img = bpy.data.images.get(REVIEW_IMAGE)
    if img is None or tuple(img.size) != (w, h):
        if img is not None:
            bpy.data.images.remove(img)
        img = bpy.data.images.new(REVIEW_IMAGE, w, h, alpha=True)
    # Blender images are stored bottom row first.
    img.pixels.foreach_set((np.flipud(img_rgba).astype(np.float32) / 255.0).ravel())
    img.update()
    cam = context.scene.camera
    if cam is not None:
        bg = next((b for b in cam.data.background_images if b.image == img), None) or cam.data.background_images.new()
        bg.image, bg.display_depth, bg.alpha, bg.frame_method = img, "FRONT", 0.75, "FIT"
        cam.data.show_background_images = True
    if context.window is not None:
        operators.show_in_image_editor(context, img, 1)
    return img


class TOONSYNTH_OT_review_registration(operators._Reporting, bpy.types.Operator):
    """Show how a painted frame was registered: each layer's outline and lattice and the stylized skeleton
    over the painting, with per-layer fit numbers and the bad fits (Previous / Next step through frames)"""
    bl_idname = "toonsynth.review_registration"
    bl_label = "Review Registration"

    step: IntProperty(name="Step", default=0, description="Frames to step before reviewing (-1 previous, 1 next)")

    poll = classmethod(lambda cls, context: operators._settings_idle(context))

    def run(self, context):
        rs = context.scene.toonsynth_review
        st = load_review_state(context)
        rs.frame_index = (rs.frame_index + self.step) % len(st["style"].frames)
        review, img, path = review_current(context)
        _show(context, img, path)
        n_bad = len(review["bad"])
        operators.STATE.status = "Review of frame %04d: %d bad fits" % (review["frame"], n_bad)
        self.report({"WARNING"} if n_bad else {"INFO"},
                    "Frame %04d (%d of %d): %s" % (review["frame"], rs.frame_index + 1, len(st["style"].frames),
                                                  "; ".join(review["bad"]) if n_bad else "every layer fits"))
        return {"FINISHED"}


# ---- pins ----------------------------------------------------------------------------------------

def _plane(context):
    """(origin, u, v) of the drawing plane: the painting object's XY plane, else one PAINT_DISTANCE in
    front of the scene camera."""
    obj = painting.gp_painting_object(context, create=False)
    m = np.array(obj.matrix_world) if obj is not None else None
    if m is None:
        cam = context.scene.camera
        if cam is None:
            raise panel_job.PanelError("Camera: scene '%s' has no camera: use Set Up Painting first" % context.scene.name)
        m = np.array(cam.matrix_world)
        m[:3, 3] = m[:3, 3] - m[:3, 2] / np.linalg.norm(m[:3, 2]) * painting.PAINT_DISTANCE
    return m[:3, 3], m[:3, 0], m[:3, 1]


def world_at_pixel(P, plane, px):
    """The point of the plane that the 3 x 4 projection P maps to pixel px."""
    o, u, v = plane
    P = np.asarray(P, np.float64)
    rows = P[:2] - np.outer(px, P[2])  # (P_i - px_i P_3) . [X, 1] = 0
    a = np.stack([rows[:, :3] @ u, rows[:, :3] @ v], axis=1)
    b = -(rows[:, :3] @ o + rows[:, 3])
    s, t = np.linalg.solve(a, b)
    return o + s * u + t * v


def pin_empties(frame=None):
    return [o for o in bpy.data.objects if o.type == "EMPTY" and "toonsynth_layer" in o
            and (frame is None or int(o["toonsynth_frame"]) == frame)]


def add_pin(context, layer_name=""):
    """An empty on the registered lattice vertex nearest to the 3D cursor (of `layer_name`, or of any
    layer) in the reviewed frame; returns it."""
    st = load_review_state(context)
    rs = context.scene.toonsynth_review
    an, style, P = st["analyzer"], st["style"], st["skel"].projection
    k = min(rs.frame_index, len(style.frames) - 1)
    cursor = painting.project(np.asarray(P), np.array([context.scene.cursor.location], np.float64))[0]
    best = None
    for l, name in enumerate(an.layer_names):
        if layer_name and name != layer_name:
            continue
        d = np.asarray(style.deformed[k][l])
        v = int(np.argmin(((d - cursor) ** 2).sum(axis=1)))
        dist = float(np.hypot(*(d[v] - cursor)))
        if best is None or dist < best[0]:
            best = (dist, l, v, d[v])
    if best is None:
        raise panel_job.PanelError("Add Pin: the puppet has no layer '%s'" % layer_name)
    _, l, v, at = best
    frame = style.frames[k]
    obj = bpy.data.objects.new("%s %04d %s" % (PIN_PREFIX, frame, an.layer_names[l]), None)
    obj.empty_display_type, obj.empty_display_size = "SPHERE", 0.05 * _pixel_world(P)
    obj.show_in_front = True
    obj.location = world_at_pixel(P, _plane(context), at)
    obj["toonsynth_frame"], obj["toonsynth_layer"] = frame, an.layer_names[l]
    obj["toonsynth_template"] = [float(c) for c in np.asarray(an.meshes[l].rest)[v]]
    context.scene.collection.objects.link(obj)
    for o in context.view_layer.objects:
        o.select_set(False)
    obj.select_set(True)
    context.view_layer.objects.active = obj
    return obj


def _pixel_world(P):
    """World size of about 20 output pixels (the empties' display size)."""
    return 20.0 / max(np.linalg.norm(np.asarray(P)[0, :3]), 1e-9)


def write_frame_pins(context, frame):
    """pins.json of the exemplar frame from its pin empties (pins the file has on layer/template points
    no empty stands for are kept); returns (path, pins)."""
    st = load_review_state(context)
    P = st["skel"].projection
    paths = st["frames"].get(frame)
    if paths is None:
        raise panel_job.PanelError("Re-analyze Frame: exemplar frame %04d is not painted" % frame)
    path = analysis.pins_path(paths)
    pins = []
    for o in pin_empties(frame):
        q = painting.project(np.asarray(P), np.array([o.matrix_world.translation], np.float64))[0]
        pins.append({"layer": o["toonsynth_layer"], "template": [float(c) for c in o["toonsynth_template"]],
                     "frame": [float(q[0]), float(q[1])]})
    if os.path.isfile(path):
        with open(path, encoding="utf-8") as f:
            old = json.load(f)
        taken = {(p["layer"], tuple(p["template"])) for p in pins}
        pins = [p for p in old if (p["layer"], tuple(p["template"])) not in taken] + pins
    with open(path + ".tmp", "w", encoding="utf-8") as f:
        json.dump(pins, f, indent=1)
    os.replace(path + ".tmp", path)
    return path, pins


class TOONSYNTH_OT_add_pin(operators._Reporting, bpy.types.Operator):
    """Add a pin on the registered layer point nearest to the 3D cursor in the reviewed frame: drag the empty
    (G, in camera view) to where that point belongs in the painting, then Re-analyze Frame"""
    bl_idname = "toonsynth.add_pin"
    bl_label = "Add Pin"
    bl_options = {"REGISTER", "UNDO"}

    layer: StringProperty(name="Layer", default="", description="Layer to pin (empty: the nearest to the 3D cursor)")

    poll = classmethod(lambda cls, context: operators._settings_idle(context))

    def run(self, context):
        obj = add_pin(context, self.layer or context.scene.toonsynth_review.pin_layer)
        self.report({"INFO"}, "Pin '%s' added: drag it to where that point belongs, then Re-analyze Frame" % obj.name)
        return {"FINISHED"}


class TOONSYNTH_OT_reanalyze_frame(operators._BackgroundOperator, bpy.types.Operator):
    """Save the reviewed frame's pins into its pins.json and analyse that frame again (only that frame);
    the review is redrawn"""
    bl_idname = "toonsynth.reanalyze_frame"
    bl_label = "Re-analyze Frame"
    verb = "Re-analysis"

    def prepare(self, context):
        st = load_review_state(context)
        rs = context.scene.toonsynth_review
        frame = st["style"].frames[min(rs.frame_index, len(st["style"].frames) - 1)]
        path, pins = write_frame_pins(context, frame)
        job = timer_steps.drain(operators.pipeline_job_steps(context))
        job["_toonsynth_frame"], job["_toonsynth_pins"] = frame, len(pins)
        return job, lambda progress, cancel: pipeline.analyze(job, frames=str(frame), progress=progress,
                                                              cancel=cancel.native)

    def done(self, context, job, result):
        review, img, path = review_current(bpy.context)
        _show(bpy.context, img, path)
        return "Re-analysed frame %04d with %d pins: %d bad fits" % (job["_toonsynth_frame"], job["_toonsynth_pins"],
                                                                    len(review["bad"]))


_classes = (ToonSynthReviewSettings, TOONSYNTH_OT_review_registration, TOONSYNTH_OT_add_pin,
            TOONSYNTH_OT_reanalyze_frame)


register, unregister = scene_settings_registration(_classes, "toonsynth_review", ToonSynthReviewSettings)
