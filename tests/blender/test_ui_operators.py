"""The ToonSynth panel's operators on the generated demo character, under blender --background:
drawing guides, Create Puppet, Analyze, Synthesize, Preview, targets, cancel, bad input."""
import json
import os

import bpy
import numpy as np
import pytest

from frame_gate import HANG_GUARD_S, hold_frames_after_the_first, wait_until
from test_headless_job import _camera_from_projection

SIZE = 128


def _setup_scene(tmp, data, manifest, out_name="out", exemplar=True):
    """Source walk and target run imported from the demo BVHs, a scene camera seeing them as the
    exemplar was painted, and the panel settings pointing at the demo's exemplar (or at none) and at
    the output folder tmp/out_name."""
    from toonsynth.blender import bvh_import
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    _camera_from_projection(scene, manifest["projection"], SIZE, SIZE)
    source = bvh_import.import_bvh(os.path.join(data, manifest["source"]["bvh"]))
    source.name = "Walk"
    target = bvh_import.import_bvh(os.path.join(data, manifest["targets"][1]["bvh"]))
    target.name = "Run"
    target.animation_data.action.name = "run"
    s = scene.toonsynth
    s.source_armature, s.source_action = source, source.animation_data.action
    s.skip_tpose, s.camera_mode, s.in_place = False, "SCENE", False
    s.resolution_x = s.resolution_y = SIZE
    s.fps = manifest["fps"]
    s.exemplar_dir = os.path.join(data, "exemplar", "layers") if exemplar else ""
    s.output_dir = str(tmp / out_name)
    s.puppet_dir = ""
    s.puppet_layers = ",".join(l["name"] for l in manifest["template"]["layers"])
    bpy.context.view_layer.objects.active = target
    assert bpy.ops.toonsynth.target_add() == {"FINISHED"}
    s.frame_range = "1-2"
    return s


def _prepared_synthesis():
    """(job, work) as Synthesize prepares them without an event loop: its preparation steps run to their
    end, then its work in this process."""
    from toonsynth.blender import operators, timer_steps
    job = timer_steps.drain(operators.pipeline_job_steps(bpy.context))
    return job, operators.synthesis_work(job)


@pytest.fixture(scope="module")
def demo(tmp_path_factory, addon):
    from toonsynth.demo import write_demo
    tmp = tmp_path_factory.mktemp("ui")
    data = str(tmp / "data")
    manifest = write_demo(data, size=SIZE, seed=5, frames=12, every=3, workers=1)
    return tmp, data, manifest


@pytest.fixture(scope="module")
def prepared(demo):
    """Create Puppet (exemplar frame 0) and Analyze, once; returns the puppet folder the panel was set to."""
    tmp, data, manifest = demo
    s = _setup_scene(tmp, data, manifest)
    assert bpy.ops.toonsynth.create_puppet() == {"FINISHED"}
    assert bpy.ops.toonsynth.analyze() == {"FINISHED"}
    return s.puppet_dir


@pytest.fixture
def analysed(demo, prepared):
    """A fresh scene set up like `prepared`'s, its analysis in the cache (reused: same inputs)."""
    s = _setup_scene(*demo)
    s.puppet_dir = prepared
    return (s,) + demo


def test_target_add_takes_the_active_armature_and_remove_drops_it(demo):
    s = _setup_scene(*demo)
    assert len(s.targets) == 1 and s.targets[0].armature.name == "Run" and s.targets[0].action.name == "run"
    bpy.context.view_layer.objects.active = s.source_armature
    assert bpy.ops.toonsynth.target_add() == {"FINISHED"}
    assert len(s.targets) == 2 and s.targets[1].armature is None and s.active_target == 1  # never the source
    assert bpy.ops.toonsynth.target_remove() == {"FINISHED"}
    assert len(s.targets) == 1 and s.active_target == 0 and s.targets[0].armature.name == "Run"


def test_export_guides_one_png_per_source_frame_under_the_camera_shared_with_targets(demo):
    from toonsynth.drawing_guides import guide_path
    from toonsynth.skeleton_file import load_skeleton
    tmp, data, manifest = demo
    s = _setup_scene(*demo)
    s.camera_mode = "AUTO"
    s.output_dir = str(tmp / "guides_auto")
    assert bpy.ops.toonsynth.export_guides() == {"FINISHED"}
    n = manifest["source"]["frames"]
    guides = tmp / "guides_auto" / "guides"
    pngs = sorted(f for f in os.listdir(guides) if f.endswith(".png"))
    assert pngs == sorted(os.path.basename(guide_path(str(guides), k)) for k in range(n))
    assert bpy.data.images.load(str(guides / pngs[0])).size[:] == (SIZE, SIZE)
    # The automatic side camera frames source and target together: both motions share one projection.
    source = load_skeleton(str(tmp / "guides_auto" / "cache" / "motions" / "source.npz"))
    target = load_skeleton(str(tmp / "guides_auto" / "cache" / "motions" / "target_run.npz"))
    assert source.joints.shape == (n, 18, 2)
    np.testing.assert_array_equal(source.projection, target.projection)
    both = np.concatenate([source.joints, target.joints]).reshape(-1, 2)
    lo, hi = both.min(axis=0), both.max(axis=0)  # the union is framed with the 10 % margin
    assert (lo >= 0.1 * SIZE - 1e-6).all() and (hi <= 0.9 * SIZE + 1e-6).all()
    assert np.isclose(hi - lo, 0.8 * SIZE).any()


def test_a_source_skeleton_that_moved_since_the_guides_were_exported_is_flagged(demo):
    from toonsynth.blender import operators, panel_job
    tmp, data, manifest = demo
    s = _setup_scene(*demo)
    s.output_dir = out = str(tmp / "guides_drift")
    assert bpy.ops.toonsynth.export_guides() == {"FINISHED"}
    assert os.path.isfile(os.path.join(out, "guides", "skeleton.npz"))
    assert operators.guides_drift(out, panel_job.source_skeleton(bpy.context, out)) is None
    s.camera_mode = "AUTO"  # another camera: the painted frames no longer fit the skeleton
    warning = operators.guides_drift(out, panel_job.source_skeleton(bpy.context, out))
    assert warning.startswith("the source skeleton moved by up to ")
    s.camera_mode, s.source_frame_end = "SCENE", 6
    assert "the source motion has 6 frames, the drawing guides" in operators.guides_drift(
        out, panel_job.source_skeleton(bpy.context, out))


def test_the_preparation_reads_no_exported_motion_back_and_warns_as_the_files_do(analysed, monkeypatch):
    """The job's preparation takes the skeletons export_motions saved from the export itself: none of the
    cache's skeleton files is read back. Its warnings are those the files on disk give: the framing
    checks and the guides' drift, computed here from the files it wrote. The modal operator's steps and
    the synchronous operator prepare alike (a camera moved since the guides were exported: the figure
    leaves the frame and no longer fits the guides)."""
    from mathutils import Vector
    from toonsynth import framing, job_motions, skeleton_file
    from toonsynth.blender import operators, panel_job, timer_steps
    from toonsynth.blender.background import STATE
    s, tmp, data, manifest = analysed
    s.output_dir = out = str(tmp / "no_read_back")
    assert bpy.ops.toonsynth.export_guides() == {"FINISHED"}
    cam = bpy.context.scene.camera
    cam.location += Vector(cam.matrix_world.col[0][:3]) * (0.6 * cam.data.ortho_scale)  # 0.6 of the width right
    bpy.context.view_layer.update()
    reads, load = [], skeleton_file.load_skeleton

    def recorded(path):
        reads.append(os.path.abspath(str(path)))
        return load(path)
    for mod in (skeleton_file, job_motions, panel_job, operators):
        monkeypatch.setattr(mod, "load_skeleton", recorded, raising=False)
    # As the modal operator runs it: a step per timer tick (here, one step per call).
    STATE.warnings = []
    steps = operators.TOONSYNTH_OT_synthesize._prepare_steps(None, bpy.context)
    ticks, prepared = 0, None
    while prepared is None:
        prepared, ticks = timer_steps.step_result(steps, budget_s=0.0), ticks + 1
    job, work = prepared
    stepped = list(STATE.warnings)
    exported = {os.path.abspath(job_motions.exported_path(job, r)) for r, _ in job_motions.motion_list(job)}
    assert ticks >= 3 and work is None  # the child process does the work
    assert all(os.path.isfile(p) for p in exported) and not exported & set(reads), reads
    # The oracle: the same checks on the skeleton files as written.
    monkeypatch.undo()
    on_disk = job_motions.load_motions(job)
    expected = framing.framing_warnings(on_disk["source"], {"run": on_disk["target run"]}) + \
        [operators.guides_drift(out, on_disk["source"])]
    assert any(w.startswith("Source leaves the frame in ") for w in expected), expected
    assert expected[-1].startswith("the source skeleton moved by up to 76.8 px"), expected  # 0.6 x 128 px
    assert stepped == expected
    # The synchronous operator (the analysis itself left out): the same steps, the same warnings.
    for mod in (skeleton_file, job_motions, panel_job, operators):
        monkeypatch.setattr(mod, "load_skeleton", recorded, raising=False)
    monkeypatch.setattr(operators.pipeline, "analyze", lambda job, **kw: "the analysis")
    reads.clear()
    assert bpy.ops.toonsynth.analyze() == {"FINISHED"}
    assert STATE.warnings == expected and not exported & set(reads), reads


def test_create_puppet_analyze_synthesize_and_preview(analysed):
    from toonsynth import _native
    from toonsynth.job import load_job
    from toonsynth.puppet_file import load_puppet
    from toonsynth.skeleton_file import load_skeleton
    s, tmp, data, manifest = analysed
    out = tmp / "out"
    # Create Puppet: the exemplar frame's layers, attached at the source skeleton of frame 0.
    assert s.puppet_dir == str(out / "puppet")
    puppet = load_puppet(s.puppet_dir)
    assert [l["name"] for l in puppet["layers"]] == [l["name"] for l in manifest["template"]["layers"]]
    walk = load_skeleton(os.path.join(data, manifest["source"]["path"])).joints[0]
    torso = next(l for l in puppet["layers"] if l["name"] == "torso")
    assert np.abs(np.array(torso["attachments"]["pelvis"]) - walk[0]).max() < 0.01
    # Analyze wrote the job the panel describes and the style-aware puppet in its cache.
    job = load_job(str(out / "job.json"))
    assert job["source"]["armature"] == "Walk" and [t["name"] for t in job["targets"]] == ["run"]
    assert job["camera"] == "scene" and job["resolution"] == [SIZE, SIZE] and job["frame_range"] == "1-2"
    assert os.path.isfile(out / "cache" / "style_puppet" / "analysis" / "analysis.json")
    # Synthesize the two requested frames.
    assert bpy.ops.toonsynth.synthesize() == {"FINISHED"}
    frames = [out / "out" / "run" / ("%04d.png" % f) for f in (1, 2)]
    assert all(f.is_file() for f in frames) and not (out / "out" / "run" / "0003.png").exists()
    img = _native.read_image(str(frames[0]))
    assert img.shape == (SIZE, SIZE, 4) and 0.03 < (img[..., 3] > 128).mean() < 0.6
    assert s.status.startswith("Synthesized 2 frames of run") and not s.running and s.progress == 1.0
    # Preview: an image sequence datablock and a sequencer strip of the two frames.
    assert bpy.ops.toonsynth.preview(show_in="BOTH") == {"FINISHED"}
    seq = bpy.data.images["ToonSynth run"]
    assert seq.source == "SEQUENCE" and os.path.samefile(bpy.path.abspath(seq.filepath), frames[0])
    strip = bpy.context.scene.sequence_editor.sequences["ToonSynth run"]
    assert strip.type == "IMAGE" and [e.filename for e in strip.elements] == ["0001.png", "0002.png"]
    assert strip.frame_final_duration == 2 and os.path.samefile(bpy.path.abspath(strip.directory), frames[0].parent)
    assert (bpy.context.scene.frame_start, bpy.context.scene.frame_end) == (1, 2)


def test_synthesize_reports_the_summary_frames_kept_and_each_targets_empty_frames(addon):
    """Synthesize's status line and warnings from a synthesis summary as the child process hands it back
    (JSON: lists, not tuples): the frames written and kept, and one line per target with empty frames."""
    from toonsynth.blender.operators import TOONSYNTH_OT_synthesize as synthesize
    summary = json.loads(json.dumps({"written": {"walk": ["/o/out/walk/0001.png", "/o/out/walk/0002.png"],
                                                 "run": ["/o/out/run/0001.png"]},
                                     "rendered": 1, "empty": {"walk": [1, 2], "run": [1, 1]}}))
    assert synthesize.done(None, None, None, summary) == \
        "Synthesized 3 frames of walk, run into /o/out (1 rendered, 2 unchanged kept)"
    assert synthesize.result_warnings(None, None, summary) == [
        "Target 'run': 1 of 1 frames are empty (nothing of the character in the frame)",
        "Target 'walk': 1 of 2 frames are empty (nothing of the character in the frame)"]
    summary.update(rendered=3, empty={})
    assert synthesize.done(None, None, None, summary) == "Synthesized 3 frames of walk, run into /o/out"
    assert synthesize.result_warnings(None, None, summary) == []


def test_cancel_during_synthesis_stops_leaving_only_complete_frames_and_resume_completes(analysed):
    from toonsynth.blender import background
    from toonsynth import _native, job_motions, transfer
    from toonsynth.skeleton_file import load_skeleton
    s, tmp, data, manifest = analysed
    s.frame_range = ""
    s.output_format = "TIFF8"  # a fresh sequence: every frame is still to do
    job, work = _prepared_synthesis()
    folder = tmp / "out" / "out" / "run"
    total = len(load_skeleton(job_motions.exported_path(job, "target run")).joints)
    bg = background.BackgroundJob(work)
    restore = hold_frames_after_the_first(transfer.TargetRenderer, bg.cancel.is_set)
    try:
        bg.start()
        wait_until(lambda: bg.done() or (folder.is_dir() and any(f.endswith(".tif") for f in os.listdir(folder))))
        assert not bg.done(), bg.error  # the other frames are held: the run cannot have ended
        bg.cancel.set()
        bg.join(HANG_GUARD_S)
    finally:
        restore()
    # The work stopped, with Cancelled, leaving the one complete frame and no temporary file.
    assert bg.done() and isinstance(bg.error, _native.Cancelled), bg.error
    names = sorted(os.listdir(folder))
    done = [n for n in names if n.endswith(".tif")]
    assert len(done) == 1 and 1 < total, names
    assert all(n.endswith(".tif") or n.endswith(".png") for n in names)  # no temporary left behind
    kept = {n: ((folder / n).stat().st_ino, (folder / n).read_bytes()) for n in done}
    assert _native.read_image(str(folder / done[0])).shape == (SIZE, SIZE, 4)
    # Resume: the same job again renders every frame still missing and leaves the finished one alone.
    job, work = _prepared_synthesis()
    background.run_now(work)
    done = sorted(n for n in os.listdir(folder) if n.endswith(".tif"))
    assert done == ["%04d.tif" % f for f in range(1, total + 1)]
    # Not rewritten (a rewrite renames a new file into place: another inode).
    assert all(((folder / n).stat().st_ino, (folder / n).read_bytes()) == k for n, k in kept.items())
    for n in done:
        img = _native.read_image(str(folder / n))
        assert img.shape == (SIZE, SIZE, 4) and 0.03 < (img[..., 3] > 128).mean() < 0.6


@pytest.mark.parametrize("break_it, message", [
    (lambda s, d: setattr(s, "source_armature", None), "Source: no armature chosen"),
    (lambda s, d: setattr(s, "source_action", _foreign_action()),
     "Source: action 'Foreign' does not belong to armature 'Walk': it animates bones the armature lacks (Tail)"),
    (lambda s, d: setattr(s.targets[0], "action", _foreign_action()),
     "Target 1: action 'Foreign' does not belong to armature 'Run'"),
    (lambda s, d: s.targets.clear(), "Targets: add a target armature"),
    (lambda s, d: setattr(s, "exemplar_dir", d), "Exemplar: '%s' holds no painted frames"),
    (lambda s, d: setattr(s, "puppet_dir", d), "Puppet: no puppet in '%s' (puppet.json missing)"),
    (lambda s, d: setattr(s, "output_dir", "//toonsynth/"), "Output: '//toonsynth/' is relative to the .blend file"),
    (lambda s, d: setattr(s, "source_frame_end", 500), "Source: frames 1-500 are outside action"),
])
def test_bad_panel_input_is_one_error_report_naming_it(analysed, break_it, message, tmp_path):
    s, tmp, data, manifest = analysed
    break_it(s, str(tmp_path))
    with pytest.raises(RuntimeError) as err:  # bpy.ops raises the operator's ERROR report
        bpy.ops.toonsynth.synthesize()
    text = str(err.value)
    expected = message % str(tmp_path) if "%s" in message else message
    assert expected in text and "Traceback" not in text
    assert len([ln for ln in text.splitlines() if ln.strip()]) == 1


def test_create_puppet_reports_an_unpainted_frame_and_an_unknown_layer(analysed):
    s, tmp, data, manifest = analysed
    s.puppet_frame = 1  # painted every 3rd frame: 0000, 0003, ...
    with pytest.raises(RuntimeError, match=r"Puppet Frame: exemplar frame 1 is not painted"):
        bpy.ops.toonsynth.create_puppet()
    s.puppet_frame, s.puppet_layers = 0, "torso,cape"
    with pytest.raises(RuntimeError, match=r"Layer Order: layer 'cape' has no PNG in"):
        bpy.ops.toonsynth.create_puppet()


def _foreign_action():
    act = bpy.data.actions.get("Foreign") or bpy.data.actions.new("Foreign")
    if not act.fcurves:
        act.fcurves.new('pose.bones["Tail"].rotation_euler', index=0)
    return act


def test_preview_before_synthesis_names_the_missing_sequence(demo, tmp_path):
    s = _setup_scene(*demo)
    s.output_dir = str(tmp_path)
    with pytest.raises(RuntimeError, match=r"Preview: no synthesized frames of target 'run' in '.*': synthesize first"):
        bpy.ops.toonsynth.preview()


def test_panel_in_the_ui_synthesizes_cancels_on_esc_and_previews_screenshot(analysed, tmp_path):
    """Blender with its UI under Xvfb (Mesa), driven by ui_screenshot.py: Synthesize from the panel (the
    modal operator and its worker thread) to completion into a fresh output folder (the 3D Viewport not
    redrawn meanwhile, the status bar redrawn), a second Synthesize
    cancelled by Esc after its first frame, then the result previewed in an Image Editor with the
    sidebar's ToonSynth tab open. The PNG shows the panel; set TOONSYNTH_SCREENSHOT=docs/images/panel.png
    to keep it."""
    import shutil
    from conftest import ADDON_DIR, run_blender_under_xvfb
    from toonsynth import _native
    s, tmp, data, manifest = analysed
    if not shutil.which("xvfb-run"):
        pytest.skip("xvfb-run is not installed")
    # Its own output folder, so every frame it reports was rendered by this run; the analysis is copied
    # in (same inputs: reused, not redone).
    s.output_dir = str(tmp_path / "panel_out")
    shutil.copytree(tmp / "out" / "cache" / "style_puppet", tmp_path / "panel_out" / "cache" / "style_puppet")
    blend = str(tmp_path / "panel.blend")
    bpy.ops.wm.save_as_mainfile(filepath=blend, copy=True)  # copy: this session's .blend stays unsaved
    shot = tmp_path / "panel.png"
    script = os.path.join(os.path.dirname(os.path.abspath(__file__)), "ui_screenshot.py")
    _, log = run_blender_under_xvfb(blend, script, [str(shot), ADDON_DIR], HANG_GUARD_S)
    assert shot.is_file(), log[-3000:]
    with open(tmp_path / "panel.json") as f:
        ui = json.load(f)
    out = tmp_path / "panel_out" / "out" / "run"
    assert ui["synthesized"].startswith("Synthesized 2 frames of run into %s" % (tmp_path / "panel_out" / "out"))
    frames = [n for n in ui["png_files"] if n[:4].isdigit()]
    assert frames == ["0001.png", "0002.png"], ui  # rendered by that run: the folder was empty before
    # Meanwhile the 3D Viewport was not redrawn at all (the armatures read from their actions change no
    # frame; the status bar is redrawn alone): under software GL each viewport redraw held the interface
    # for most of a second, eight of them after every frame change. The status bar showed the job.
    drawn = ui["drawn_during_synthesis"]
    assert drawn["viewport"] == 0 and drawn["status bar"] >= 2, drawn
    for n in frames:
        img = _native.read_image(str(out / n))
        assert img.shape == (SIZE, SIZE, 4) and 0.03 < (img[..., 3] > 128).mean() < 0.6
    # Esc: the modal operator got it and the worker stopped, leaving only the complete frame (the others
    # were held until Esc was seen) and no temporary file.
    assert ui["cancelled"] == "Synthesis cancelled" and ui["esc_seen"], ui
    tifs = [n for n in ui["tif_files"] if n.endswith(".tif")]
    assert len(tifs) == 1 and all(n.endswith((".tif", ".png")) for n in ui["tif_files"]), ui["tif_files"]
    assert _native.read_image(str(out / tifs[0])).shape == (SIZE, SIZE, 4)
    img = _native.read_image(str(shot))
    assert img.shape[:2] == (1100, 1400)
    # The previewed frame is on screen: the character's colours, not only Blender's greys.
    rgb = img[..., :3].astype(np.int16)
    assert ((rgb.max(axis=2) - rgb.min(axis=2)) > 60).mean() > 0.002
    keep = os.environ.get("TOONSYNTH_SCREENSHOT")
    if keep:
        shutil.copyfile(shot, keep)
