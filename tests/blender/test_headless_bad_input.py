"""Bad input through the headless Blender entry (the one render farms start): a failed exit with the
same one error line as the bpy-free command line, also without --python-exit-code (a farm's usual
command line) and when the task is stopped with SIGTERM. A subset of tests/python/test_bad_input.py."""
import json
import os
import shutil
import signal
import subprocess

import bpy
import pytest

from conftest import HEADLESS, ROOT

SIZE = 64


@pytest.fixture(scope="module")
def demo(tmp_path_factory, addon):
    from toonsynth.demo import write_demo
    from toonsynth.demo.job import make_puppet, write_job
    out = str(tmp_path_factory.mktemp("good"))
    manifest = write_demo(os.path.join(out, "data"), size=SIZE, seed=2, frames=8, workers=1)
    write_job(out, make_puppet(os.path.join(out, "data"), os.path.join(out, "puppet")), SIZE)
    with open(os.path.join(out, "job.json")) as f:
        job = json.load(f)
    job["workers"] = 1
    job["N"] = 2          # windows of 2N+1 = 5 frames fit the 8-frame walk
    job["output"].update(preview=False, contact_sheet=False)
    with open(os.path.join(out, "job.json"), "w") as f:
        json.dump(job, f)
    return out, manifest


def headless(*args, **kw):
    """No --python-exit-code: the exit status must come from the entry itself."""
    return subprocess.run([bpy.app.binary_path, "--background", "--factory-startup", "--python", HEADLESS, "--", *args],
                          capture_output=True, text=True, timeout=300, **kw)


def command_line(*args):
    env = dict(os.environ, PYTHONPATH=os.path.join(ROOT, "python"))
    return subprocess.run(["/usr/bin/python3", "-m", "toonsynth", *args], capture_output=True, text=True, env=env,
                          timeout=300)


def error_lines(r):
    return [ln for ln in (r.stderr + r.stdout).splitlines() if ln.startswith("toonsynth: ")]


def _edit(path, edit):
    with open(path) as f:
        data = json.load(f)
    edit(data)
    with open(path, "w") as f:
        json.dump(data, f)


@pytest.mark.parametrize("name,edit,extra,words", [
    ("pattern-unknown-field", lambda c: _edit(os.path.join(c, "job.json"),
                                             lambda d: d["output"].update(pattern="out/{tgt}/####.png")),
     [], ["output.pattern", "{tgt}"]),
    ("puppet-no-canvas", lambda c: _edit(os.path.join(c, "puppet", "puppet.json"), lambda d: d.pop("canvas")),
     [], ["puppet.json", "'canvas' is required"]),
    ("workers-negative", lambda c: None, ["--workers", "-1"], ["--workers"]),
])
def test_headless_bad_input_exits_nonzero_with_the_command_lines_line(demo, tmp_path, name, edit, extra, words):
    case = str(tmp_path / "case")
    shutil.copytree(demo[0], case)
    edit(case)
    job = os.path.join(case, "job.json")
    r = headless("run", job, "--frames", "1-2", *extra)
    assert r.returncode == 1, (r.returncode, r.stderr[-2000:])
    assert "Traceback" not in r.stderr
    lines = error_lines(r)
    assert len(lines) == 1 and all(w in lines[0] for w in words), r.stderr[-2000:]
    assert error_lines(command_line("run", job, "--quiet", "--frames", "1-2", *extra)) == lines
    assert not os.path.exists(os.path.join(case, "out"))


def test_headless_bvh_with_a_nan_rotation_names_the_file(demo, tmp_path):
    out, manifest = demo
    case = str(tmp_path / "case")
    shutil.copytree(out, case)
    bvh = os.path.join(case, "data", manifest["source"]["bvh"])
    with open(bvh) as f:
        text = f.read()
    head, motion = text.split("MOTION")
    rows = motion.strip().splitlines()
    values = rows[3].split()
    values[4] = "nan"
    rows[3] = " ".join(values)
    with open(bvh, "w") as f:
        f.write(head + "MOTION\n" + "\n".join(rows) + "\n")
    _edit(os.path.join(case, "job.json"), lambda d: d.update(source={"bvh": os.path.relpath(bvh, case)}))
    r = headless("export-motions", os.path.join(case, "job.json"))
    assert r.returncode == 1, r.stderr[-2000:]
    lines = error_lines(r)
    assert len(lines) == 1 and os.path.basename(bvh) in lines[0] and "frame 1" in lines[0] \
        and "not a finite number" in lines[0], r.stderr[-2000:]
    assert not os.path.exists(os.path.join(case, "cache", "motions"))


@pytest.mark.parametrize("entry", ["command line", "headless"])
def test_sigterm_stops_either_entry_with_the_cancel_line_and_complete_frames(demo, tmp_path, entry):
    case = str(tmp_path / "case")
    shutil.copytree(demo[0], case)
    shutil.rmtree(os.path.join(case, "cache"), ignore_errors=True)
    args = ["run", os.path.join(case, "job.json"), "--frames", "1-8"]
    if entry == "headless":
        cmd, env = [bpy.app.binary_path, "--background", "--factory-startup", "--python", HEADLESS, "--"], None
    else:
        cmd, env = ["/usr/bin/python3", "-m", "toonsynth"], dict(os.environ, PYTHONPATH=os.path.join(ROOT, "python"))
    proc = subprocess.Popen(cmd + args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    for line in proc.stderr:                      # stop it while it works
        if line.startswith("progress:"):
            proc.send_signal(signal.SIGTERM)
            break
    rest = proc.stderr.read()
    proc.wait(timeout=300)
    assert proc.returncode == 130, rest[-2000:]
    lines = [ln for ln in rest.splitlines() if ln.startswith("toonsynth: ")]
    assert lines == ["toonsynth: cancelled; frames written so far are complete, re-run to resume"], rest[-2000:]
    from toonsynth import _native
    out = os.path.join(case, "out")
    for root, _, files in os.walk(out):
        for f in files:
            assert ".tmp" not in f
            _native.read_image(os.path.join(root, f))


@pytest.fixture(scope="module")
def analysed(demo, tmp_path_factory):
    """The demo job with its exemplar analysed once (by the command line)."""
    case = str(tmp_path_factory.mktemp("analysed") / "case")
    shutil.copytree(demo[0], case)
    r = command_line("analyze", os.path.join(case, "job.json"), "--quiet")
    assert r.returncode == 0, r.stderr[-2000:]
    return case


def _answer(r, case):
    """What an entry said, in the lines both print: status, errors, usage, progress, frames written."""
    keep = ("toonsynth", "usage:", "progress:", "Saved:")
    return r.returncode, [ln.replace(case, "CASE") for ln in (r.stdout + r.stderr).splitlines() if ln.startswith(keep)]


@pytest.mark.parametrize("args", [
    ["analyze", "--frames", "2"],              # re-analyses painted frame 2, not "up to date"
    ["analyze", "--frames", "2", "--quiet"],
    ["run", "--frames", "1-2", "--quiet"],
    ["analyze", "--target", "walk"],           # usage errors: each verb takes its own options
    ["synthesize", "--force"],
    ["frobnicate"],
])
def test_both_entries_answer_the_same_arguments_alike(analysed, tmp_path, args):
    """`toonsynth` and the headless Blender entry are one command line: the same status and lines."""
    answers = []
    for entry in (command_line, headless):
        case = str(tmp_path / entry.__name__)
        shutil.copytree(analysed, case)
        answers.append(_answer(entry(args[0], os.path.join(case, "job.json"), *args[1:]), case))
    assert answers[1] == answers[0]
    status, lines = answers[0]
    if args[0] == "analyze" and status == 0:
        assert [ln for ln in lines if ln.startswith("progress:")] == \
            ([] if "--quiet" in args else ["progress: 100% analysed exemplar frame 2"])
    if args[0] == "run":
        assert status == 0 and [ln for ln in lines if ln.startswith("Saved:")] and \
            not [ln for ln in lines if ln.startswith("progress:")]
    if args[0] in ("synthesize", "frobnicate") or "--target" in args:
        assert status == 2
