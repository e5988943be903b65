"""Chunk-safe outputs and the farm scripts, without a farm: two chunks of one target at once, finalize,
per-target clamping, usable CPUs, the motion-stage and export caches, the written sbatch scripts."""
import json
import os
import shutil
import subprocess
import sys

import pytest

from demo_jobs import ROOT, cli, cli_cmd, cli_env, digests, movie_frames, out_dir, reference_demo, variant
from toonsynth import farm, job_motions, pipeline, transfer
from toonsynth.job import load_job

HAS_FFMPEG = shutil.which("ffmpeg") is not None and shutil.which("ffprobe") is not None


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """The tiny demo job, analysed, and its frames 1-8 rendered by one process: the reference."""
    return reference_demo(str(tmp_path_factory.mktemp("farm")))


def _run_at_once(*arg_lists):
    procs = [subprocess.Popen(cli_cmd(*a), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=cli_env())
             for a in arg_lists]
    return [(p.wait(timeout=600), p.stdout.read(), p.stderr.read()) for p in procs]


@pytest.mark.parametrize("chunks", [("1-4", "5-8"), ("1-6", "3-8")], ids=["disjoint", "overlapping"])
def test_two_chunks_of_one_target_at_once_then_finalize(demo, chunks):
    name = "chunks_" + "_".join(chunks)
    job = variant(demo, name)
    results = _run_at_once(*[("synthesize", job, "--target", "sneak", "--frames", c, "--quiet") for c in chunks])
    for code, _, err in results:
        assert code == 0, err
    folder = out_dir(demo, name, "sneak")
    ref = out_dir(demo, "ref", "sneak")
    assert digests(folder) == digests(ref) and len(digests(ref)) == 8   # every frame, byte for byte
    # A chunk never writes the target's preview or contact sheet (it would hold only its own frames).
    assert not os.path.exists(os.path.join(folder, "preview.mp4"))
    assert not os.path.exists(os.path.join(folder, "contact_sheet.png"))
    assert not [n for n in os.listdir(folder) if ".tmp" in n]
    r = cli("finalize", job, "--target", "sneak", "--quiet")
    assert r.returncode == 0, r.stderr
    assert digests(folder, only_frames=False)["contact_sheet.png"] == digests(ref, only_frames=False)["contact_sheet.png"]
    if HAS_FFMPEG:
        assert movie_frames(os.path.join(folder, "preview.mp4")) == 8


@pytest.mark.skipif(not HAS_FFMPEG, reason="ffmpeg/ffprobe not installed: no preview movies")
def test_two_whole_target_runs_at_once_both_write_the_preview(demo):
    # Runs that cover the whole range write preview.mp4 at the same moment: each under its own temporary
    # name (a shared one made all but one fail after every frame was written). Three finalizes at once,
    # twice; then two whole renders at once (they also write the same frames at the same time).
    for _ in range(2):
        for code, _, err in _run_at_once(*[("finalize", variant(demo, "ref"), "--target", "run", "--quiet")] * 3):
            assert code == 0, err
    job = variant(demo, "whole_twice")
    for code, _, err in _run_at_once(*[("synthesize", job, "--target", "run", "--quiet")] * 2):
        assert code == 0, err
    assert digests(out_dir(demo, "whole_twice", "run")) == digests(out_dir(demo, "ref", "run"))
    folder = out_dir(demo, "whole_twice", "run")
    assert movie_frames(os.path.join(folder, "preview.mp4")) == 8
    assert not [n for n in os.listdir(folder) if ".tmp" in n]
    assert movie_frames(os.path.join(out_dir(demo, "ref", "run"), "preview.mp4")) == 8


def test_finalize_names_the_target_and_its_missing_frames(demo):
    job = variant(demo, "half")
    assert cli("synthesize", job, "--target", "run", "--frames", "1-5", "--quiet").returncode == 0
    r = cli("finalize", job, "--quiet")
    assert r.returncode == 1
    assert r.stderr.strip().splitlines() == ["toonsynth: error: target 'sneak': frames 1-8 are not rendered yet "
                                             "(of 1-8); render them, then finalize"]
    r = cli("finalize", job, "--target", "run", "--quiet")
    assert r.returncode == 1 and "target 'run': frames 6-8 are not rendered yet" in r.stderr
    assert not os.path.exists(os.path.join(out_dir(demo, "half", "run"), "contact_sheet.png"))


def test_a_chunk_past_a_shorter_targets_end_is_clamped_and_names_the_target(demo):
    # All frames of the job: sneak has 48, run 32. A chunk 31-34 renders run's 31-32; 33-36 renders
    # nothing of run (and says so), where it failed the whole task before.
    job = variant(demo, "clamp", frame_range=None)
    r = cli("synthesize", job, "--target", "run", "--frames", "31-34", "--quiet")
    assert r.returncode == 0, r.stderr
    assert sorted(digests(out_dir(demo, "clamp", "run"))) == ["0031.png", "0032.png"]
    r = cli("synthesize", job, "--target", "run", "--frames", "33-36", "--quiet")
    assert r.returncode == 0, r.stderr
    assert "target 'run' has 32 frames: nothing of 33-36 to render" in r.stderr
    assert sorted(digests(out_dir(demo, "clamp", "run"))) == ["0031.png", "0032.png"]
    r = cli("synthesize", job, "--target", "run", "--frames", "0-2", "--quiet")
    assert r.returncode == 1
    assert r.stderr.strip() == ("toonsynth: error: --frames: target 'run': frames 0 are before its first frame 1 "
                                "(frames 1-32)")
    assert pipeline.target_frames("30-40", 32, "run", "--frames") == [30, 31, 32]
    assert pipeline.target_frames(None, 3, "run", "--frames") == [1, 2, 3]


def _usable_cpus_in_child(cpus=None, **env):
    code = ("import os, sys\n"
            "if %r is not None: os.sched_setaffinity(0, %r)\n"
            "from toonsynth.cpus import usable_cpus\nprint(usable_cpus())\n") % (cpus, cpus)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       env=dict(cli_env(), **env))
    assert r.returncode == 0, r.stderr
    return int(r.stdout)


def test_workers_0_means_the_cpus_the_process_may_run_on():
    allowed = sorted(os.sched_getaffinity(0))
    assert _usable_cpus_in_child() == len(allowed)
    assert _usable_cpus_in_child({allowed[0]}) == 1                     # as under taskset / srun -c1
    assert _usable_cpus_in_child(SLURM_CPUS_PER_TASK="1") == 1
    assert _usable_cpus_in_child(SLURM_CPUS_PER_TASK="64") == len(allowed)   # never more than allowed
    assert _usable_cpus_in_child(SLURM_CPUS_PER_TASK="") == len(allowed)


def test_the_motion_stage_is_computed_once_and_reused(demo, monkeypatch):
    job = load_job(variant(demo, "motion_cache"))
    for path in [pipeline.motion_cache_path(job, t) for t in ("sneak", "run")]:
        if os.path.exists(path):
            os.remove(path)
    calls = []
    real = transfer.TargetRenderer.stylize_motion

    def counted(self, *a, **kw):
        calls.append(1)
        return real(self, *a, **kw)
    monkeypatch.setattr(transfer.TargetRenderer, "stylize_motion", counted)
    assert pipeline.prepare_targets(job) == ["sneak", "run"] and len(calls) == 2
    pipeline.synthesize(job, frames="1-3", targets=["sneak"])
    pipeline.synthesize(job, frames="4-8", targets=["sneak"])
    assert len(calls) == 2                                  # the chunks read it from the cache
    assert digests(out_dir(demo, "motion_cache", "sneak")) == digests(out_dir(demo, "ref", "sneak"))
    job["N"] = 2                                            # a changed input computes it again
    pipeline.prepare_targets(job, targets=["sneak"])
    assert len(calls) == 3


FAKE_BLENDER = """#!/bin/sh
# Stands in for Blender's export: counts its runs, writes the job's exported skeletons from the demo's.
echo run >> "$FAKE_BLENDER_LOG"
mkdir -p "$FAKE_CACHE/motions"
cp "$FAKE_SRC/source/walk.npz" "$FAKE_CACHE/motions/source.npz"
cp "$FAKE_SRC/targets/sneak.npz" "$FAKE_CACHE/motions/target_sneak.npz"
/usr/bin/python3 -c 'import sys; sys.path.insert(0, sys.argv[1]); from toonsynth import job_motions; from toonsynth.job import load_job; job_motions.mark_exported(load_job(sys.argv[2]))' "$FAKE_PYTHON" "$FAKE_JOB"
"""


def test_the_bvh_export_runs_once_and_is_reused_until_a_bvh_changes(demo, tmp_path, monkeypatch):
    root = os.path.dirname(demo)
    bvh = tmp_path / "walk.bvh"
    bvh.write_text("HIERARCHY\n")                  # read by the fake only through its digest
    with open(demo) as f:
        data = json.load(f)
    data["source"] = {"bvh": str(bvh)}
    data["targets"] = [{"bvh": str(bvh), "name": "sneak"}]
    data["cache"] = str(tmp_path / "cache")
    job_path = tmp_path / "bvh_job.json"
    job_path.write_text(json.dumps(data))
    fake = tmp_path / "bin" / "blender"
    fake.parent.mkdir()
    fake.write_text(FAKE_BLENDER)
    fake.chmod(0o755)
    log = tmp_path / "blender_runs.txt"
    for k, v in dict(PATH=str(fake.parent) + os.pathsep + os.environ["PATH"], FAKE_BLENDER_LOG=str(log),
                     FAKE_CACHE=str(tmp_path / "cache"), FAKE_SRC=os.path.join(root, "data"),
                     FAKE_PYTHON=os.path.join(ROOT, "python"), FAKE_JOB=str(job_path)).items():
        monkeypatch.setenv(k, v)
    for _ in range(3):
        job = load_job(str(job_path))
        job_motions.export_with_blender(job, str(job_path))
        assert sorted(job_motions.load_motions(job)) == ["source", "target sneak"]
    assert log.read_text().count("run") == 1
    assert job_motions.export_is_current(load_job(str(job_path)))
    bvh.write_text("HIERARCHY\nchanged\n")
    assert not job_motions.export_is_current(load_job(str(job_path)))
    job_motions.export_with_blender(load_job(str(job_path)), str(job_path))
    assert log.read_text().count("run") == 2


def test_slurm_scripts_cover_every_frame_once_in_stage_order(demo):
    job = load_job(variant(demo, "scripts", frame_range="1-7"))
    stages = farm.write_slurm_scripts(job, chunk=3)
    assert [s["name"] for s in stages] == ["analyze", "render sneak", "render run", "finalize"]
    assert [s["after"] for s in stages] == [[], ["analyze"], ["analyze"], ["render sneak", "render run"]]
    for st in stages[1:3]:
        assert st["chunks"] == ["1-3", "4-6", "7"]
        text = open(st["script"]).read()
        assert "#SBATCH --array=0-2" in text and "CHUNKS=(1-3 4-6 7)" in text
        assert st["log"].endswith("-%a.log") and os.path.dirname(st["log"]) == os.path.dirname(st["script"])
    assert os.path.dirname(stages[0]["script"]) == os.path.join(os.path.dirname(demo), "scripts", "slurm")
    # The analysis script runs the real command line; run by hand it succeeds (bash, no Slurm).
    r = subprocess.run(["bash", stages[0]["script"]], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    with pytest.raises(farm.FarmError, match="--chunk: must be at least 1"):
        farm.write_slurm_scripts(job, chunk=0)


def test_submit_without_slurm_is_one_line_and_nothing_is_half_done(demo, tmp_path):
    job = variant(demo, "no_slurm")
    r = subprocess.run(cli_cmd("farm", "slurm", job, "--submit"), capture_output=True, text=True,
                       env=cli_env(PATH=str(tmp_path)))   # no sbatch on this PATH
    assert r.returncode == 1
    assert r.stderr.strip().splitlines() == [
        "toonsynth: error: sbatch: not found on PATH (install Debian's slurm-client, docs/farm.md)"]
    r = cli("farm", "slurm", job, "--chunk", "0")
    assert r.returncode == 1 and r.stderr.strip() == "toonsynth: error: --chunk: must be at least 1, got 0"


def test_a_live_writers_temporary_is_kept_whatever_the_host_name(tmp_path, monkeypatch):
    """A chunk clears only temporaries whose writer is gone: its own (live) process's are kept, also on a
    host whose name has hyphens (render-node-7), and so are the native writer's, which use the same
    <host>-<pid>- stem; a dead process's are cleared, another host's kept."""
    import socket
    import subprocess
    import sys
    from toonsynth import frame_files
    monkeypatch.setattr(socket, "gethostname", lambda: "render-node-7.farm.example")
    path = str(tmp_path / "0001.png")
    mine = frame_files.temporary_name(path, ".png")
    assert not frame_files.abandoned_temporary(mine)
    native_style = "%s.tmp%s-%d-Ab3xYz.png" % (path, "render_node_7", os.getpid())
    assert not frame_files.abandoned_temporary(native_style)
    gone = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    dead = "%s.tmp%s-%s-Ab3xYz.png" % (path, "render_node_7", gone.stdout.strip())
    assert frame_files.abandoned_temporary(dead)
    assert not frame_files.abandoned_temporary("%s.tmpother_host-%s-Ab3xYz.png" % (path, gone.stdout.strip()))
