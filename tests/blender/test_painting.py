"""The Grease Pencil path inside Blender: Set Up Painting, strokes drawn through bpy and exported per layer
(checked against the strokes projected by Blender's own camera code), analyze + synthesize on the export,
Review Registration, a pin added through the operator (only that frame re-analysed), results in the scene."""
import os

import bpy
import cv2
import numpy as np
import pytest
from bpy_extras.object_utils import world_to_camera_view
from mathutils import Vector

from conftest import enable_addon
from test_ui_operators import _setup_scene, demo  # noqa: F401 (demo: the fixture)

SIZE = 128


def _pixel(scene, cam, world):
    """Blender's own camera projection of a world point -> output pixel (x right, y down)."""
    p = world_to_camera_view(scene, cam, Vector(world))
    return np.array([p.x * scene.render.resolution_x, (1.0 - p.y) * scene.render.resolution_y])


def _unpainted_scene(demo, out_name):
    """The demo scene with no exemplar yet, output into tmp/out_name: its settings."""
    if not hasattr(bpy.types.Scene, "toonsynth"):  # another module's read_factory_settings disabled it
        enable_addon()
    return _setup_scene(*demo, out_name, exemplar=False)


def _painting_scene(demo, out_name):
    """The demo scene with no exemplar yet, set up for painting: (settings, scene, Grease Pencil object,
    layer names back to front)."""
    from toonsynth.blender import painting
    manifest = demo[2]
    s = _unpainted_scene(demo, out_name)
    assert bpy.ops.toonsynth.setup_painting() == {"FINISHED"}
    return (s, bpy.context.scene, bpy.data.objects[painting.GP_OBJECT],
            [l["name"] for l in manifest["template"]["layers"]])


def _plane_point(obj, px, scene):
    """The world point of the painting object's XY plane seen at output pixel px (Blender's camera)."""
    from toonsynth.blender import review
    from toonsynth.blender.projection import camera_projection
    P = camera_projection(scene.camera, SIZE, SIZE, scene).matrix
    m = np.array(obj.matrix_world)
    return review.world_at_pixel(P, (m[:3, 3], m[:3, 0], m[:3, 1]), np.asarray(px, np.float64))


def _stroke(frame, obj, mat_index, world_points, line_width, pressure=1.0, cyclic=False):
    st = frame.strokes.new()
    st.material_index, st.line_width, st.use_cyclic = mat_index, line_width, cyclic
    st.points.add(len(world_points))
    inv = obj.matrix_world.inverted()
    for p, w in zip(st.points, world_points):
        p.co = inv @ Vector(w)
        p.pressure, p.strength = pressure, 1.0
    return st


def _distance_to_polyline(px, poly):
    """Distance of every (N, 2) point to the polyline (M, 2)."""
    best = np.full(len(px), np.inf)
    for a, b in zip(poly[:-1], poly[1:]):
        d = b - a
        t = np.clip(((px - a) @ d) / max(d @ d, 1e-12), 0, 1)
        best = np.minimum(best, np.linalg.norm(px - (a + t[:, None] * d), axis=1))
    return best


def test_strokes_drawn_in_grease_pencil_export_per_layer_where_the_camera_sees_them(demo):
    from toonsynth.blender import painting
    from toonsynth.puppet_file import read_rgba
    from toonsynth.stroke_raster import linear_to_srgb
    tmp, data, manifest = demo
    s, scene, obj, names = _painting_scene(demo, "strokes")
    assert [l.info for l in obj.data.layers] == names  # back to front, as the puppet stacks them
    assert obj.data.use_onion_skinning and (scene.frame_start, scene.frame_end) == (1, manifest["source"]["frames"])
    bg = scene.camera.data.background_images[0]
    assert bg.image.source == "SEQUENCE" and bg.image_user.frame_duration == manifest["source"]["frames"]
    assert len({tuple(round(c, 3) for c in obj.material_slots[i].material.grease_pencil.color)
                for i in range(len(names))}) == len(names)  # a distinct swatch per layer
    # Layer l at timeline frame 1 and 4: a line of 3 points (material l) and a filled triangle (fill only).
    fill_mat = painting.gp_material("Test Fill", (0.2, 0.6, 0.1))
    fill_mat.grease_pencil.show_stroke = False
    obj.data.materials.append(fill_mat)
    fi = len(obj.material_slots) - 1
    for i in range(len(names)):  # the swatches fill closed shapes too: these lines are open
        obj.material_slots[i].material.grease_pencil.show_fill = False
    drawn = {}
    width_px = 12.0  # thick enough that a 25 % error in the line width is more than the 1 px tolerance
    obj.data.pixel_factor = 4.0  # "Thickness Scale": this demo's world is large for GP's 1000-unit line widths
    ortho_px_per_unit = SIZE / scene.camera.data.ortho_scale
    for l, name in enumerate(names):
        layer = obj.data.layers[name]
        for tf in (1, 4):
            frame = next((f for f in layer.frames if f.frame_number == tf), None) or layer.frames.new(tf)
            y = 10 + 8 * l + (tf - 1)
            line_px = np.array([[10.0, y], [40.0 + l, y + 3], [60.0, y - 2.5]])
            tri_px = np.array([[80.0, 20 + 7 * l], [110.0, 22 + 7 * l], [95.0, 30 + 7 * l]])
            line_w = [_plane_point(obj, p, scene) for p in line_px]
            tri_w = [_plane_point(obj, p, scene) for p in tri_px]
            # line_width: GP thickness units (at most 1000), pixel_factor / 1000 world units each side.
            lw = int(round(width_px / 2 / ortho_px_per_unit * 1000.0 / obj.data.pixel_factor))
            assert lw < 1000
            _stroke(frame, obj, l, line_w, lw)
            _stroke(frame, obj, fi, tri_w, 1, cyclic=True)
            drawn[(tf - 1, name)] = (line_w, tri_w, lw * obj.data.pixel_factor / 1000.0 * ortho_px_per_unit)
    render = {k: getattr(scene.render, k) for k in ("engine", "filepath", "resolution_x", "resolution_y",
                                                    "film_transparent", "use_compositing", "use_sequencer")}
    image_settings = (scene.render.image_settings.file_format, scene.render.image_settings.color_mode)
    assert bpy.ops.toonsynth.export_gp_exemplar() == {"FINISHED"}
    ex = tmp / "strokes" / "exemplar"
    assert s.exemplar_dir == str(ex)
    assert sorted(d for d in os.listdir(ex) if d.isdigit()) == ["0000", "0003"]
    assert open(ex / "layers.txt").read().split() == names
    assert s.status == "Exported 2 frames x %d layers = %d PNGs into %s" % (len(names), 2 * len(names), ex)
    ys, xs = np.mgrid[0:SIZE, 0:SIZE]
    centres = np.stack([xs.ravel() + 0.5, ys.ravel() + 0.5], axis=1)
    for (i, name), (line_w, tri_w, radius) in drawn.items():
        rgba = read_rgba(str(ex / ("%04d" % i) / (name + ".png")))
        assert rgba.shape == (SIZE, SIZE, 4)
        a = rgba[..., 3].ravel() / 255.0
        line = np.array([_pixel(scene, scene.camera, w) for w in line_w])
        tri = np.array([_pixel(scene, scene.camera, w) for w in tri_w])
        d_line = _distance_to_polyline(centres, line)
        inside_tri = np.array([cv2.pointPolygonTest(tri.astype(np.float32), tuple(c), True) for c in centres])
        covered = a > 0.5
        # Position: every covered pixel is within 1 px of the drawn line's width or of the triangle ...
        stray = covered & ~((d_line <= radius + 1.0) | (inside_tri >= -1.0))
        assert not stray.any(), (i, name, radius, centres[stray][:5], d_line[stray][:5], inside_tri[stray][:5], line, tri)
        # ... and coverage: everything deeper than 1 px inside the line or the triangle is covered.
        missed = ~covered & ((d_line <= radius - 1.0) | (inside_tri >= 1.0))
        assert not missed.any(), (i, name, radius, centres[missed][:5], d_line[missed][:5], a[missed][:5])
        # Colour: the line is its layer's swatch, the triangle the fill material's, in sRGB.
        mat = obj.material_slots[names.index(name)].material.grease_pencil
        mid = np.round(line[1]).astype(int)
        want = linear_to_srgb(np.array(mat.color))[:3] * 255
        assert np.abs(rgba[mid[1], mid[0], :3] - want).max() <= 2, (rgba[mid[1], mid[0]], want)
        c = np.round(tri.mean(axis=0)).astype(int)
        want = linear_to_srgb(np.array(fill_mat.grease_pencil.fill_color))[:3] * 255
        assert np.abs(rgba[c[1], c[0], :3] - want).max() <= 2
        assert rgba[c[1], c[0], 3] == 255
    # The user's render settings and the current frame were not touched by the export.
    assert {k: getattr(scene.render, k) for k in render} == render
    assert (scene.render.image_settings.file_format, scene.render.image_settings.color_mode) == image_settings
    assert scene.frame_current == 1


def _blob(obj, scene, centre, radius=8.0):
    """World points of a 12-point closed outline around output pixel `centre`."""
    return [_plane_point(obj, np.asarray(centre) + radius * np.array([np.cos(a), np.sin(a)]), scene)
            for a in np.linspace(0, 2 * np.pi, 12, endpoint=False)]


def _export_pngs(s, folder):
    """Export Exemplar from Grease Pencil into `folder`: {relative path: PNG bytes}."""
    s.exemplar_dir = str(folder)
    assert bpy.ops.toonsynth.export_gp_exemplar() == {"FINISHED"}
    return {os.path.relpath(os.path.join(d, f), folder): open(os.path.join(d, f), "rb").read()
            for d, _, files in os.walk(folder) for f in files if f.endswith(".png")}


class _FrameChanges:
    """The scene frames set while inside (frame_change_pre)."""

    def __enter__(self):
        self.frames = []
        bpy.app.handlers.frame_change_pre.append(self._seen)
        return self

    def _seen(self, scene, *_):
        self.frames.append(scene.frame_current)

    def __exit__(self, *exc):
        bpy.app.handlers.frame_change_pre.remove(self._seen)


def test_keyed_frames_read_as_stored_export_as_blenders_evaluation_does_without_changing_the_frame(
        demo, tmp_path, monkeypatch):
    """No modifiers or animation: the keyed frames are read from the layers' own frames, never changing the
    scene frame, and give the same layer PNGs, byte for byte, as reading each keyed frame through Blender's
    evaluation at that frame (forced here); a layer shows its last keyframe where it has none, and nothing
    before its first (as Blender draws it)."""
    from toonsynth.blender import painting
    from toonsynth.puppet_file import read_rgba
    s, scene, obj, names = _painting_scene(demo, "stored")
    keys = {names[0]: (1, 4, 7), names[1]: (4, 10), names[2]: (2,)}
    for l, (name, tfs) in enumerate(keys.items()):
        for tf in tfs:
            _stroke(obj.data.layers[name].frames.new(tf), obj, l, _blob(obj, scene, (20.0 + 8 * tf, 25.0 + 30 * l)),
                    20, cyclic=True)
    scene.frame_set(5)
    assert painting.shown_as_stored(obj, scene)
    with _FrameChanges() as changes:
        stored = _export_pngs(s, tmp_path / "stored")
    assert changes.frames == [] and scene.frame_current == 5
    monkeypatch.setattr(painting, "shown_as_stored", lambda obj, scene: False)
    with _FrameChanges() as changes:
        evaluated = _export_pngs(s, tmp_path / "evaluated")
    assert changes.frames == [1, 2, 4, 7, 10, 5] and scene.frame_current == 5  # stepped, then restored
    assert sorted({os.path.dirname(p) for p in stored}) == ["0000", "0001", "0003", "0006", "0009"]
    assert sorted(stored) == sorted(evaluated) and all(stored[p] == evaluated[p] for p in stored)

    def alpha(tf, name):
        return read_rgba(str(tmp_path / "stored" / ("%04d" % (tf - 1)) / (name + ".png")))[..., 3]
    assert not alpha(1, names[2]).any() and alpha(2, names[2]).any()
    assert all((alpha(tf, names[2]) == alpha(2, names[2])).all() for tf in (4, 7, 10))  # held
    assert not alpha(2, names[1]).any() and (alpha(7, names[1]) == alpha(4, names[1])).all()
    assert not (alpha(10, names[1]) == alpha(4, names[1])).all() and (alpha(10, names[0]) == alpha(7, names[0])).all()


_SHOWN_OTHERWISE = {
    "modifier": lambda obj, scene: obj.grease_pencil_modifiers.new("Time", "GP_TIME"),
    "parent": lambda obj, scene: setattr(obj, "parent", scene.camera),
    "constraint": lambda obj, scene: obj.constraints.new("COPY_LOCATION"),
    "animated object": lambda obj, scene: obj.keyframe_insert("location", frame=1),
    "animated layer opacity": lambda obj, scene: obj.data.layers[0].keyframe_insert("opacity", frame=1),
    "animated material": lambda obj, scene: obj.material_slots[0].material.grease_pencil.keyframe_insert(
        "color", frame=1),
    "layer moved": lambda obj, scene: setattr(obj.data.layers[0], "location", (0.0, 0.1, 0.0)),
    "layer turned": lambda obj, scene: setattr(obj.data.layers[0], "rotation", (0.0, 0.0, 0.2)),
    "layer scaled": lambda obj, scene: setattr(obj.data.layers[0], "scale", (1.0, 1.5, 1.0)),
    "layer parented": lambda obj, scene: setattr(obj.data.layers[0], "parent", scene.camera),
    "layer frame locked": lambda obj, scene: setattr(obj.data.layers[0], "lock_frame", True),
    "time remapped": lambda obj, scene: setattr(scene.render, "frame_map_new", 200),
}


@pytest.mark.parametrize("change", list(_SHOWN_OTHERWISE))
def test_whatever_can_change_what_a_keyed_frame_shows_reads_it_through_blenders_evaluation(demo, change):
    from toonsynth.blender import painting
    s, scene, obj, names = _painting_scene(demo, "rule")
    assert painting.shown_as_stored(obj, scene)
    _SHOWN_OTHERWISE[change](obj, scene)
    assert not painting.shown_as_stored(obj, scene)


def test_a_grease_pencil_object_with_a_modifier_exports_what_the_modifier_shows(demo, tmp_path):
    """An Offset modifier moves the strokes: the export reads each keyed frame through Blender's evaluation
    (the scene frame restored after) and its layer is shifted by the offset as Blender's camera projects it."""
    from mathutils import Vector
    from toonsynth.blender import painting
    from toonsynth.puppet_file import read_rgba
    s, scene, obj, names = _painting_scene(demo, "modifier")
    centre = (50.0, 60.0)
    for tf in (1, 3):
        _stroke(obj.data.layers[names[0]].frames.new(tf), obj, 0, _blob(obj, scene, centre, 10.0), 20, cyclic=True)
    scene.frame_set(2)
    plain = tmp_path / "plain"
    _export_pngs(s, plain)
    offset = 12.0 / (SIZE / scene.camera.data.ortho_scale)  # about 12 px along the object's x axis
    obj.grease_pencil_modifiers.new("Shift", "GP_OFFSET").location = (offset, 0.0, 0.0)
    assert not painting.shown_as_stored(obj, scene)
    with _FrameChanges() as changes:
        _export_pngs(s, tmp_path / "shifted")
    assert changes.frames and scene.frame_current == 2
    at = Vector(_plane_point(obj, centre, scene))
    want = _pixel(scene, scene.camera, at + obj.matrix_world.to_3x3() @ Vector((offset, 0, 0))) - \
        _pixel(scene, scene.camera, at)
    assert np.hypot(*want) > 10
    ys, xs = np.mgrid[0:SIZE, 0:SIZE]
    for i in ("0000", "0002"):
        moved = []
        for folder in (plain, tmp_path / "shifted"):
            a = read_rgba(str(folder / i / (names[0] + ".png")))[..., 3].astype(np.float64)
            moved.append(np.array([(a * xs).sum(), (a * ys).sum()]) / a.sum())
        np.testing.assert_allclose(moved[1] - moved[0], want, atol=0.25)


def _paint_demo_frames_in_gp(obj, scene, data, names, frames):
    """The demo's painted exemplar layers redrawn as filled Grease Pencil strokes (their outer contours),
    with a fill material per layer of the layer's mean colour; returns {frame: {layer: alpha}}."""
    from toonsynth.blender import painting
    from toonsynth.puppet_file import read_rgba
    truth = {}
    for l, name in enumerate(names):
        layer = obj.data.layers[name]
        for i in frames:
            rgba = read_rgba(os.path.join(data, "exemplar", "layers", "%04d" % i, name + ".png"))
            mask = (rgba[..., 3] > 127).astype(np.uint8)
            contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
            frame = next((f for f in layer.frames if f.frame_number == i + 1), None) or layer.frames.new(i + 1)
            srgb = rgba[mask > 0, :3].mean(axis=0) / 255.0
            lin = np.where(srgb <= 0.04045, srgb / 12.92, ((srgb + 0.055) / 1.055) ** 2.4)
            mat = painting.gp_material("Demo %s %d" % (name, i), lin)
            mat.grease_pencil.show_stroke = False
            mat.grease_pencil.fill_color = tuple(lin) + (1.0,)
            obj.data.materials.append(mat)
            for c in contours:
                pts = c.reshape(-1, 2).astype(np.float64) + 0.5
                if len(pts) >= 3:
                    _stroke(frame, obj, len(obj.material_slots) - 1,
                            [_plane_point(obj, p, scene) for p in pts], 1, cyclic=True)
            truth[(i, name)] = mask
    return truth


@pytest.fixture(scope="module")
def gp_analysed(demo):
    """The demo exemplar redrawn in Grease Pencil, exported, made into a puppet and analysed."""
    tmp, data, manifest = demo
    s, scene, obj, names = _painting_scene(demo, "gp")
    painted = sorted(int(d) for d in os.listdir(os.path.join(data, "exemplar", "layers")) if d.isdigit())
    truth = _paint_demo_frames_in_gp(obj, scene, data, names, painted)
    assert bpy.ops.toonsynth.export_gp_exemplar() == {"FINISHED"}
    s.puppet_frame = 0
    assert bpy.ops.toonsynth.create_puppet() == {"FINISHED"}
    assert bpy.ops.toonsynth.analyze() == {"FINISHED"}
    return s, tmp, data, manifest, truth, painted


def test_a_grease_pencil_exemplar_exports_analyses_and_synthesizes(gp_analysed):
    from toonsynth import _native
    from toonsynth.puppet_file import read_rgba
    s, tmp, data, manifest, truth, painted = gp_analysed
    ex = tmp / "gp" / "exemplar"
    ious = []
    for (i, name), mask in truth.items():
        got = read_rgba(str(ex / ("%04d" % i) / (name + ".png")))[..., 3] > 127
        ious.append((got & (mask > 0)).sum() / max(1, (got | (mask > 0)).sum()))
    assert min(ious) > 0.9, min(ious)  # the exported silhouettes are the painted ones
    assert bpy.ops.toonsynth.synthesize() == {"FINISHED"}
    for f in (1, 2):
        img = _native.read_image(str(tmp / "gp" / "out" / "run" / ("%04d.png" % f)))
        assert img.shape == (SIZE, SIZE, 4) and 0.03 < (img[..., 3] > 128).mean() < 0.6


def test_review_and_a_pin_dragged_through_the_operators_moves_the_layer_and_reanalyses_only_that_frame(gp_analysed):
    from toonsynth.blender import painting, review
    from toonsynth import analysis
    s, tmp, data, manifest, truth, painted = gp_analysed
    scene = bpy.context.scene
    rs = scene.toonsynth_review
    rs.frame_index = 0
    assert bpy.ops.toonsynth.review_registration(step=1) == {"FINISHED"}
    assert rs.frame_index == 1
    img = bpy.data.images[review.REVIEW_IMAGE]
    assert tuple(img.size) == (SIZE, SIZE)
    assert (tmp / "gp" / "review" / ("%04d.png" % painted[1])).is_file()
    st = review.load_review_state(bpy.context)
    k, name = 1, "l_forearm" if "l_forearm" in st["analyzer"].layer_names else st["analyzer"].layer_names[-1]
    l = st["analyzer"].layer_names.index(name)
    before = np.asarray(st["style"].deformed[k][l]).copy()
    v = len(before) // 2
    obj = bpy.data.objects[painting.GP_OBJECT]
    scene.cursor.location = _plane_point(obj, before[v], scene)
    assert bpy.ops.toonsynth.add_pin(layer=name) == {"FINISHED"}
    pin = review.pin_empties(painted[1])[0]
    np.testing.assert_allclose(pin["toonsynth_template"], np.asarray(st["analyzer"].meshes[l].rest)[v])
    delta = np.array([3.0, -2.0])
    pin.location = _plane_point(obj, before[v] + delta, scene)  # the drag
    cache = tmp / "gp" / "cache" / "style_puppet" / "frames"
    others = {f: os.stat(cache / f).st_mtime_ns for f in os.listdir(cache) if f != "%04d.npz" % painted[1]}
    calls = []
    original = analysis.Analyzer.analyze_frame
    analysis.Analyzer.analyze_frame = lambda self, *a, **kw: (calls.append(1), original(self, *a, **kw))[1]
    try:
        assert bpy.ops.toonsynth.reanalyze_frame() == {"FINISHED"}
    finally:
        analysis.Analyzer.analyze_frame = original
    assert len(calls) == 1  # only the pinned frame was registered again ...
    assert {f: os.stat(cache / f).st_mtime_ns for f in others} == others  # ... the others kept their checkpoints
    import json
    pins = json.load(open(tmp / "gp" / "exemplar" / ("%04d" % painted[1]) / "pins.json"))
    assert len(pins) == 1 and pins[0]["layer"] == name
    np.testing.assert_allclose(pins[0]["frame"], before[v] + delta, atol=1e-6)
    after = np.asarray(review.load_review_state(bpy.context)["style"].deformed[k][l])
    np.testing.assert_allclose(after[v] - before[v], delta, atol=0.05)  # moved by the pinned amount
    assert s.status.startswith("Re-analysed frame %04d with 1 pins" % painted[1])


def test_results_in_the_scene_fill_the_camera_view_and_alpha_over_at_the_targets_frames(gp_analysed):
    s, tmp, data, manifest, truth, painted = gp_analysed
    scene = bpy.context.scene
    out = tmp / "gp" / "out" / "run"
    n = len([f for f in os.listdir(out) if f.endswith(".png") and f[:-4].isdigit()])
    assert bpy.ops.toonsynth.show_results() == {"FINISHED"}
    plane = bpy.data.objects["ToonSynth Result run"]
    corners = np.array([_pixel(scene, scene.camera, plane.matrix_world @ v.co) for v in plane.data.vertices])
    np.testing.assert_allclose(corners, [[0, 0], [SIZE, 0], [SIZE, SIZE], [0, SIZE]], atol=1.0)
    start = int(round(s.targets[0].action.frame_range[0]))
    tex = next(nd for nd in plane.active_material.node_tree.nodes if nd.type == "TEX_IMAGE")
    assert tex.image.source == "SEQUENCE" and tex.image_user.frame_start == start
    assert tex.image_user.frame_duration == n
    strip = scene.sequence_editor.sequences["ToonSynth Result run"]
    assert strip.blend_type == "ALPHA_OVER" and strip.channel == 2
    assert (strip.frame_final_start, strip.frame_final_duration) == (start, n)


def test_painting_review_and_results_in_the_ui_export_cancels_on_esc_screenshots(gp_analysed, tmp_path):
    """Blender with its UI under Xvfb (Mesa), driven by paint_screenshot.py: the painting set-up in camera
    view, Export from the panel (modal) cancelled by Esc mid-way and then run to the end, the review
    overlay in an Image Editor, the result in the scene. TOONSYNTH_SCREENSHOT_DIR=docs/images keeps the
    three PNGs (paint-setup.png, paint-review.png, paint-results.png)."""
    import json
    import shutil
    from conftest import ADDON_DIR, run_blender_under_xvfb
    from toonsynth import _native
    s, tmp, data, manifest, truth, painted = gp_analysed
    if not shutil.which("xvfb-run"):
        pytest.skip("xvfb-run is not installed")
    blend = str(tmp_path / "paint.blend")
    bpy.ops.wm.save_as_mainfile(filepath=blend, copy=True)
    script = os.path.join(os.path.dirname(os.path.abspath(__file__)), "paint_screenshot.py")
    _, log = run_blender_under_xvfb(blend, script, [str(tmp_path), ADDON_DIR], 600)  # software GL: minutes
    assert (tmp_path / "paint.json").is_file(), log[-3000:]
    ui = json.load(open(tmp_path / "paint.json"))
    names = [l["name"] for l in manifest["template"]["layers"]]
    assert ui["cancelled"] == "Export cancelled" and ui["progress_seen"].startswith("Export: frame "), ui
    assert not [n for n in ui["after_cancel"] if n.startswith(".")  and "tmp" in n]  # no half-written frame
    assert ui["exported"] == "Exported %d frames x %d layers = %d PNGs into %s" % (
        len(painted), len(names), len(painted) * len(names), tmp / "gp" / "exemplar")
    assert json.loads(ui["review"])["frame"] in painted
    assert ui["results"].startswith("In the scene: run at frames ")
    keep = os.environ.get("TOONSYNTH_SCREENSHOT_DIR")
    for shot, kept in (("painting.png", "paint-setup.png"), ("review.png", "paint-review.png"),
                       ("results.png", "paint-results.png")):
        img = _native.read_image(str(tmp_path / shot))
        assert img.shape[:2] == (1100, 1400)
        rgb = img[..., :3].astype(np.int16)
        assert ((rgb.max(axis=2) - rgb.min(axis=2)) > 60).mean() > 0.002, shot  # colours, not only greys
        if keep:
            shutil.copyfile(tmp_path / shot, os.path.join(keep, kept))


def test_export_without_a_painting_or_with_a_key_outside_the_source_is_one_error(demo):
    from toonsynth.blender import painting
    tmp, data, manifest = demo
    _unpainted_scene(demo, "bad")
    with pytest.raises(RuntimeError, match=r"Grease Pencil: no 'ToonSynth Painting' object: use Set Up Painting first"):
        bpy.ops.toonsynth.export_gp_exemplar()
    assert bpy.ops.toonsynth.setup_painting() == {"FINISHED"}
    obj = bpy.data.objects[painting.GP_OBJECT]
    with pytest.raises(RuntimeError, match=r"has no keyframes: draw the exemplar frames first"):
        bpy.ops.toonsynth.export_gp_exemplar()
    obj.data.layers[0].frames.new(40)
    with pytest.raises(RuntimeError) as err:
        bpy.ops.toonsynth.export_gp_exemplar()
    assert "keyframe at frame 40 is outside the source frames 1-12" in str(err.value)
    assert len([ln for ln in str(err.value).splitlines() if ln.strip()]) == 1
    assert not (tmp / "bad" / "exemplar").exists()


def test_what_the_export_does_not_draw_is_one_warning_line_each(demo):
    from toonsynth.blender import painting
    tmp, data, manifest = demo
    _setup_scene(tmp, data, manifest, "looks")
    scene = bpy.context.scene
    assert bpy.ops.toonsynth.setup_painting() == {"FINISHED"}
    obj = bpy.data.objects[painting.GP_OBJECT]
    names = [l.info for l in obj.data.layers]
    image = bpy.data.images.new("Paper", 8, 8)
    looks = [("TEXTURE", "GRADIENT", False), ("SOLID", "SOLID", True)]
    for l, (stroke_style, fill_style, holdout) in enumerate(looks):
        gs = obj.material_slots[l].material.grease_pencil
        gs.show_fill = True
        if stroke_style == "TEXTURE":
            gs.stroke_style, gs.stroke_image = "TEXTURE", image
        gs.fill_style = fill_style
        gs.use_fill_holdout = holdout
        frame = obj.data.layers[names[l]].frames.new(1)
        tri = [_plane_point(obj, p, scene) for p in ([20.0, 20 + 30 * l], [60.0, 24 + 30 * l], [40.0, 40 + 30 * l])]
        _stroke(frame, obj, l, tri, 20, cyclic=True)
    obj.data.layers[names[1]].blend_mode = "MULTIPLY"
    obj.shader_effects.new("Glow", "FX_GLOW")
    skel = painting.operators.source_skeleton(bpy.context, str(tmp / "looks"))
    frames, warnings = painting.collect_painting(bpy.context, obj, names, skel.projection, len(skel.joints))
    m0, m1 = obj.material_slots[0].material.name, obj.material_slots[1].material.name
    assert warnings == sorted([
        "material '%s': its gradient fill is not reproduced: exported as solid fill in the fill's Base Color (only "
        "Solid strokes and fills are drawn as they look)" % m0,
        "material '%s': its texture 'Paper' stroke is not reproduced: exported as solid stroke in the stroke's Base "
        "Color (only Solid strokes and fills are drawn as they look)" % m0,
        "material '%s': holdout (erasing what is under it) is not reproduced: its strokes are exported in their "
        "colour" % m1,
    ]) + ["object '%s': shader effect 'Glow' (fx_glow) is not reproduced" % obj.name,
          "layer '%s': blend mode Multiply is not reproduced (exported as Regular)" % names[1]]
    assert all("\n" not in w for w in warnings)
    assert len(frames[0][names[0]]) == 1 and frames[0][names[0]][0].fill is not None  # still drawn, solid
