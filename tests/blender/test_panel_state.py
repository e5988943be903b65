"""The panel's run state and its checks, under blender --background, on the generated demo character:
a run survives saving and undo without corrupting the file or unlocking the panel, opening another
file stops it, deleted armatures and badly framed targets are caught, and re-synthesizing follows the
settings (issue: a panel that behaves like Blender's own)."""
import os
import time

import bpy
import pytest

from test_ui_operators import _prepared_synthesis, _setup_scene, analysed, demo, prepared  # noqa: F401 (fixtures)


def _wait_for_cancel(progress, cancel):
    """Work that runs until cancelled, as a long synthesis does."""
    while not cancel.is_set():
        time.sleep(0.01)
    from toonsynth import _native
    raise _native.Cancelled("cancelled")


def _wait_for_a_frame(folder, job, hang_guard_s):
    """Until the running job has written its first frame into folder (it must not end before)."""
    deadline = time.monotonic() + hang_guard_s
    while not (folder.is_dir() and any(f.endswith(".png") for f in os.listdir(folder))):
        assert not job.done() and time.monotonic() < deadline, job.error
        time.sleep(0.02)


@pytest.fixture
def idle():
    """No job left running by a failed test."""
    from toonsynth.blender import background
    yield background
    job = background.cancel(wait=10)
    if job is not None:
        background.finish(job)


def test_a_file_saved_during_a_run_reopens_idle(demo, idle, tmp_path):
    s = _setup_scene(*demo)
    job = idle.start("Synthesis", _wait_for_cancel)
    assert s.running and not bpy.ops.toonsynth.synthesize.poll()
    blend = str(tmp_path / "saved_while_running.blend")
    bpy.ops.wm.save_as_mainfile(filepath=blend, copy=True)
    idle.cancel(wait=10)
    assert job.done() and idle.finish(job)
    # Reopened (as in a new session): nothing of the run was saved, every button works.
    bpy.ops.wm.open_mainfile(filepath=blend)
    s = bpy.context.scene.toonsynth
    assert not s.running and s.status == ""
    assert "running" not in s.keys() and "status" not in s.keys()
    assert bpy.ops.toonsynth.synthesize.poll() and bpy.ops.toonsynth.analyze.poll()
    assert bpy.ops.toonsynth.export_guides.poll() and bpy.ops.toonsynth.create_puppet.poll()


def test_undo_during_a_run_keeps_the_panel_locked_and_esc_reaches_the_job(demo, idle):
    s = _setup_scene(*demo)
    bpy.ops.ed.undo_push(message="before the run")
    job = idle.start("Synthesis", _wait_for_cancel)
    s.seed = 7
    bpy.ops.ed.undo_push(message="seed")
    bpy.ops.ed.undo()
    s = bpy.context.scene.toonsynth
    assert s.seed == 0  # the undo did happen
    assert s.running and not job.done()
    assert not bpy.ops.toonsynth.synthesize.poll()
    with pytest.raises(RuntimeError, match=r"Synthesis is running: wait for it, or press Esc to cancel it"):
        bpy.ops.toonsynth.synthesize()
    assert bpy.ops.toonsynth.cancel() == {"FINISHED"}  # what Esc and the panel's ✕ do
    job.join(10)
    assert job.cancel.is_set() and job.done()


@pytest.mark.parametrize("open_other", ["new", "open"])
def test_opening_another_file_during_a_run_stops_it(analysed, idle, open_other, tmp_path):
    from toonsynth import _native, outputs
    s, tmp, data, manifest = analysed
    _output_with_analysis(s, tmp, tmp_path / "out")
    s.frame_range = ""
    other = str(tmp_path / "other.blend")
    bpy.ops.wm.save_as_mainfile(filepath=other, copy=True)
    job, work = _prepared_synthesis()
    folder = tmp_path / "out" / "out" / "run"
    write = outputs.write_frame
    outputs.write_frame = lambda *a, **k: (time.sleep(0.2), write(*a, **k))[1]  # Esc lands mid-run
    try:
        bg = idle.start("Synthesis", work)
        _wait_for_a_frame(folder, bg, 120)
        if open_other == "new":
            bpy.ops.wm.read_homefile(use_empty=True)
        else:
            bpy.ops.wm.open_mainfile(filepath=other)
        assert bg.done() and isinstance(bg.error, _native.Cancelled), bg.error
        assert idle.running() is None and not bpy.context.scene.toonsynth.running
        assert idle.STATE.status == "Synthesis cancelled: another file was opened"
        frames = sorted(os.listdir(folder))
        time.sleep(0.5)
        assert sorted(os.listdir(folder)) == frames  # nothing goes on writing
        assert 1 <= len([f for f in frames if f.endswith(".png")]) < manifest["targets"][1]["frames"]
    finally:
        outputs.write_frame = write


def test_a_synthesis_in_its_child_process_is_stopped_by_opening_another_file(analysed, idle, tmp_path):
    """What the panel runs from the UI: the job file in a child process (its motions sampled here into the
    cache) followed by the worker thread. File > New must stop the child too: its frames after the first
    are held (tests/blender/child_gate) until the test says so, then it must have been told to stop."""
    import types

    from toonsynth.blender import operators
    from toonsynth import _native, job_process
    s, tmp, data, manifest = analysed
    _output_with_analysis(s, tmp, tmp_path / "out")
    s.frame_range = ""
    job, _ = _prepared_synthesis()
    op = types.SimpleNamespace(child_verb="synthesize")
    work = operators.TOONSYNTH_OT_synthesize.child_work(op, job)
    flag = tmp_path / "release"
    here = os.path.dirname(os.path.abspath(__file__))
    saved = {k: os.environ.get(k) for k in ("PYTHONPATH", "TOONSYNTH_TEST_HOLD_UNTIL")}
    os.environ["PYTHONPATH"] = os.pathsep.join([os.path.join(here, "child_gate"), job_process._package()[0]])
    os.environ["TOONSYNTH_TEST_HOLD_UNTIL"] = str(flag)
    folder = tmp_path / "out" / "out" / "run"
    try:
        bg = idle.start("Synthesis", work)
        _wait_for_a_frame(folder, bg, 300)
        # Released while File > New waits for the job, after it was told to stop: the held frames then go
        # on into the native synthesis, which sees the cancel.
        import threading
        threading.Timer(1.0, flag.touch).start()
        bpy.ops.wm.read_homefile(use_empty=True)
        assert bg.done() and isinstance(bg.error, _native.Cancelled), bg.error
        assert idle.STATE.status == "Synthesis cancelled: another file was opened"
    finally:
        for k, v in saved.items():
            os.environ.pop(k, None) if v is None else os.environ.__setitem__(k, v)
    frames = sorted(f for f in os.listdir(folder) if f.endswith(".png"))
    time.sleep(0.5)
    assert sorted(f for f in os.listdir(folder) if f.endswith(".png")) == frames  # nothing goes on writing
    assert 1 <= len(frames) < manifest["targets"][1]["frames"]
    assert not [f for f in os.listdir(folder) if ".tmp" in f]
    for f in frames:
        assert _native.read_image(str(folder / f)).shape[2] == 4


def _output_with_analysis(s, tmp, folder):
    """A fresh Output folder holding a copy of the analysis (the cache is keyed by its inputs, so the
    copy is valid and the test needs no second analysis)."""
    import shutil
    shutil.copytree(tmp / "out" / "cache", folder / "cache")
    s.output_dir = str(folder)
    return folder


def _unlink(obj):
    """What deleting it in the viewport does while the panel still points at it."""
    for c in list(obj.users_collection):
        c.objects.unlink(obj)


@pytest.mark.parametrize("which, message", [
    ("target", "Target 1: armature 'Run' is not in the scene (deleted?)"),
    ("source", "Source: armature 'Walk' is not in the scene (deleted?)"),
])
def test_a_deleted_armature_is_an_error_naming_it(analysed, which, message):
    s = analysed[0]
    arm = s.targets[0].armature if which == "target" else s.source_armature
    _unlink(arm)
    assert bpy.data.objects.get(arm.name) is not None  # still there, only no longer in the scene
    with pytest.raises(RuntimeError) as err:
        bpy.ops.toonsynth.synthesize()
    assert message in str(err.value) and "Traceback" not in str(err.value)


def _frames(folder):
    from toonsynth import _native
    return {f: _native.read_image(str(folder / f)) for f in sorted(os.listdir(folder)) if f[:4].isdigit() and f.endswith(".png")}


def _same(a, b):
    return a.keys() == b.keys() and all(a[k].dtype == b[k].dtype and (a[k] == b[k]).all() for k in a)


def test_resynthesizing_follows_changed_settings(analysed, tmp_path):
    """Frames made with other settings are made again; the oracle is a fresh output folder rendered with
    the new settings (the same job and seed give byte-identical frames)."""
    s, tmp, data, manifest = analysed
    out = str(_output_with_analysis(s, tmp, tmp_path / "resynth"))
    folder = tmp_path / "resynth" / "out" / "run"
    assert bpy.ops.toonsynth.synthesize() == {"FINISHED"}
    first = _frames(folder)
    assert len(first) == 2
    assert bpy.ops.toonsynth.synthesize() == {"FINISHED"}  # same settings: nothing to do
    assert s.status.endswith("(0 rendered, 2 unchanged kept)"), s.status
    assert _same(_frames(folder), first)

    s.seed, s.boiling = 7, 20.0
    assert bpy.ops.toonsynth.synthesize() == {"FINISHED"}
    changed = _frames(folder)
    _output_with_analysis(s, tmp, tmp_path / "fresh")
    assert bpy.ops.toonsynth.synthesize() == {"FINISHED"}
    assert _same(changed, _frames(tmp_path / "fresh" / "out" / "run"))
    assert not _same(changed, first)
    s.output_dir = out

    s.output_format = "PNG16"
    assert bpy.ops.toonsynth.synthesize() == {"FINISHED"}
    deep = _frames(folder)
    assert all(img.dtype.name == "uint16" for img in deep.values())

    s.existing_frames, s.seed = "KEEP", 3  # Keep Existing: the 16-bit seed-7 frames stay as they are
    assert bpy.ops.toonsynth.synthesize() == {"FINISHED"}
    assert _same(_frames(folder), deep)
    s.existing_frames, s.seed = "OVERWRITE", 7  # Overwrite: made again even with unchanged settings
    assert bpy.ops.toonsynth.synthesize() == {"FINISHED"}
    assert s.status.endswith("frames of run into %s" % (tmp_path / "resynth" / "out")), s.status
    assert _same(_frames(folder), deep)


@pytest.mark.parametrize("change", ["scale", "away"])
def test_a_target_at_another_scale_or_place_is_retargeted_not_warned(analysed, change, tmp_path):
    """A rig in other units (4.3x) or far from the source (1000 units up) is retargeted onto the source
    character: the run gives no framing warning (the framing checks' own numbers are in
    tests/python/test_framing.py) and the target row shows how it was fitted."""
    from toonsynth.blender.background import STATE
    s, tmp, data, manifest = analysed
    _output_with_analysis(s, tmp, tmp_path / "framing")
    target = s.targets[0].armature
    if change == "scale":
        target.scale = (4.3, 4.3, 4.3)  # a rig in other units
    else:
        target.location.z += 1000.0  # far above the scene camera's view
    assert bpy.ops.toonsynth.synthesize() == {"FINISHED"}
    assert not [w for w in STATE.warnings if "leaves the frame" in w or "height on screen" in w], STATE.warnings
    # The reported defect: most frames came out empty, reported as success. Now the character is painted
    # on every frame (and an empty frame would be warned about).
    frames = _frames(tmp_path / "framing" / "out" / "run")
    assert len(frames) == 2 and all((img[..., 3] > 0).mean() > 0.01 for img in frames.values())
    assert not [w for w in STATE.warnings if "frames are empty" in w], STATE.warnings
    t = s.targets[0]
    if change == "scale":
        assert abs(t.retarget_scale * 4.3 - 1.0) < 0.05, t.retarget_scale  # source legs / this rig's legs
    else:
        assert abs(t.retarget_scale - 1.0) < 0.05 and abs(t.retarget_offset[2] + 1000.0) < 50.0, \
            (t.retarget_scale, tuple(t.retarget_offset))


def test_the_job_process_gives_way_to_blenders_interface(idle):
    """The panel's job process (its own session) runs at the idle policy in a scheduling group of the
    lowest share, so Blender's redraws take the cores first; cancelled, it has the normal ones back."""
    import subprocess
    import sys
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"], start_new_session=True)
    group = "/proc/%d/autogroup" % child.pid
    try:
        if not os.path.exists(group):
            pytest.skip("this kernel has no per-session scheduling groups (autogroup)")
        idle.child_priority(child.pid)
        assert os.sched_getscheduler(child.pid) == os.SCHED_IDLE
        with open(group) as f:
            assert f.read().split()[-1] == "19"
        idle.normal_priority(child.pid)
        assert os.sched_getscheduler(child.pid) == os.SCHED_OTHER
        with open(group) as f:
            assert f.read().split()[-1] == "0"
    finally:
        child.kill()
        child.wait()


def test_a_runs_progress_refreshes_one_place_per_timer_tick(monkeypatch):
    """Sidebar, status bar and cursor show the progress; after a change each is refreshed on its own tick
    (one redraw per tick: together they held the interface about 1.5 times as long), none twice, and
    nothing while the progress stays the same."""
    from toonsynth.blender import operators, panel
    calls = []
    monkeypatch.setattr(operators, "_redraw", lambda context: calls.append("sidebar"))
    monkeypatch.setattr(panel, "redraw_status_bar", lambda window: calls.append("status bar"))
    fake = type("Ctx", (), {"window": object(), "window_manager": type("WM", (), {
        "progress_update": staticmethod(lambda v: calls.append("cursor %d" % v))})()})()
    stale, turn, per_tick = set(operators._PROGRESS_SHOWN_IN), 0, []
    for _ in range(5):
        before = len(calls)
        turn = operators._refresh_one(fake, stale, turn, 40)
        per_tick.append(calls[before:])
    assert per_tick == [["sidebar"], ["status bar"], ["cursor 40"], [], []]
    stale.update(("sidebar", "cursor"))  # the next change, the status bar's text unchanged
    for _ in range(3):
        turn = operators._refresh_one(fake, stale, turn, 41)
    assert calls[3:] == ["sidebar", "cursor 41"] and not stale
