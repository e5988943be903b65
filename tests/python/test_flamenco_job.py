"""The Flamenco job type (python/toonsynth/flamenco/toonsynth.js) under node, against a fake of Flamenco's
author API (tests/flamenco/compile_job.js); then its tasks run here in dependency order, as Workers
would, and give the frames of a one-process run. Flamenco itself (Manager, Workers, its goja
JavaScript runtime) is not run: docs/farm.md says so."""
import json
import os
import shutil
import subprocess

import pytest

from demo_jobs import ROOT, cli, digests, movie_frames, out_dir, reference_demo, variant
from toonsynth import farm
from toonsynth.job import load_job

NODE = shutil.which("node") or shutil.which("nodejs")
SCRIPT = os.path.join(ROOT, "python", "toonsynth", "flamenco", "toonsynth.js")
pytestmark = pytest.mark.skipif(NODE is None, reason="node not installed (apt-get install nodejs)")


def compile_job(**settings):
    r = subprocess.run([NODE, os.path.join(ROOT, "tests", "flamenco", "compile_job.js"), SCRIPT, json.dumps(settings)],
                       capture_output=True, text=True)
    return r.returncode, (json.loads(r.stdout) if r.returncode == 0 else r.stderr.strip())


def test_stages_as_tasks_with_dependencies_and_the_slurm_chunks():
    code, out = compile_job(job_file="/farm/job.json", targets="sneak, run", frames="1-7", chunk_size=3,
                            export_motions=True)
    assert code == 0, out
    tasks = {t["name"]: t for t in out["tasks"]}
    renders = ["render-%s-%s" % (t, c) for t in ("sneak", "run") for c in ("1-3", "4-6", "7")]
    assert list(tasks) == ["export-motions", "analyze"] + renders + ["finalize"]
    assert tasks["export-motions"]["type"] == "blender" and tasks["export-motions"]["dependencies"] == []
    assert tasks["analyze"]["dependencies"] == ["export-motions"]
    assert all(tasks[r]["dependencies"] == ["analyze"] for r in renders)
    assert tasks["finalize"]["dependencies"] == renders
    assert tasks["render-run-4-6"]["commands"] == [{"name": "exec", "parameters": {"exe": "toonsynth", "args": [
        "synthesize", "/farm/job.json", "--target", "run", "--frames", "4-6", "--workers", "0", "--quiet"]}}]
    assert tasks["finalize"]["commands"][0]["parameters"]["args"] == [
        "finalize", "/farm/job.json", "--quiet", "--target", "sneak", "--target", "run"]
    # Without BVH motions there is no export task; gaps in the range stay out of every chunk.
    code, out = compile_job(job_file="/j.json", targets="run", frames="1-4, 9-10,20", chunk_size=4)
    assert [t["name"] for t in out["tasks"]] == ["analyze", "render-run-1-4", "render-run-9-10,20", "finalize"]
    assert out["tasks"][0]["dependencies"] == []


@pytest.mark.parametrize("settings,needle", [
    (dict(targets="run", frames="1-8"), "setting 'job_file' is required"),
    (dict(job_file="/j.json", targets=" , ", frames="1-8"), "targets: name at least one target"),
    (dict(job_file="/j.json", targets="run", frames="1-8", chunk_size=0), "chunk_size: must be an integer >= 1"),
    (dict(job_file="/j.json", targets="run", frames="8-1"), "frames: '8-1' runs backwards"),
    (dict(job_file="/j.json", targets="run", frames="0-3"), "frames: frame numbers start at 1"),
    (dict(job_file="/j.json", targets="run", frames="1-x"), "frames: bad item '1-x'"),
])
def test_bad_settings_stop_the_compile_with_one_line(settings, needle):
    code, err = compile_job(**settings)
    assert code == 1 and needle in err and len(err.splitlines()) == 1


def test_the_tasks_run_in_dependency_order_give_the_one_process_frames(tmp_path):
    job = reference_demo(str(tmp_path))
    flam = variant(job, "flamenco", cache="flamenco_cache")
    code, out = compile_job(job_file=flam, targets="sneak,run", frames="1-8", chunk_size=3,
                            toonsynth=os.path.join(ROOT, "scripts", "toonsynth"))
    assert code == 0, out
    # The same chunks the Slurm front end makes from the job itself.
    plan = dict(farm.chunk_plan(load_job(flam), 3))
    assert sorted(t["name"] for t in out["tasks"] if t["name"].startswith("render-")) == sorted(
        "render-%s-%s" % (t, c) for t, chunks in plan.items() for c in chunks)
    done, saved = set(), []
    pending = list(out["tasks"])
    while pending:                                   # a Worker takes a task once its dependencies are done
        task = next(t for t in pending if set(t["dependencies"]) <= done)
        for c in task["commands"]:
            r = subprocess.run([c["parameters"]["exe"]] + c["parameters"]["args"], capture_output=True, text=True)
            assert r.returncode == 0, task["name"] + ": " + r.stderr
            saved += [ln for ln in r.stdout.splitlines() if ln.startswith("Saved: '")]
        done.add(task["name"])
        pending.remove(task)
    assert len(saved) == 16                          # one Saved: line per frame, for the Worker's log
    for target in ("sneak", "run"):
        ref, got = out_dir(job, "ref", target), out_dir(job, "flamenco", target)
        assert len(digests(ref)) == 8 and digests(got) == digests(ref)
        if shutil.which("ffprobe"):
            assert movie_frames(os.path.join(got, "preview.mp4")) == 8
