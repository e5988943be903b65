"""The panel's job in a child process (job_process): same frames as in this process, progress from the
child, cancel = SIGTERM leaving only complete frames, errors as the command line's one line."""
import json
import os
import threading

import numpy as np
import pytest

from toonsynth import _native, job_motions, job_process, pipeline
from toonsynth.demo import write_demo
from toonsynth.demo.job import make_puppet, write_job
from toonsynth.job import load_job

SIZE = 96
HANG_GUARD_S = 300


@pytest.fixture(scope="module")
def demo_job(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("demo"))
    write_demo(os.path.join(out, "data"), size=SIZE, seed=3, frames=10, workers=1)
    manifest = make_puppet(os.path.join(out, "data"), os.path.join(out, "puppet"))
    path = write_job(out, manifest, SIZE)
    pipeline.analyze(load_job(path))
    return path


def _variant(job_path, name, **changes):
    with open(job_path) as f:
        data = json.load(f)
    data["output"]["pattern"] = "%s/{target}/####.png" % name
    data["output"]["preview"] = False
    data.update(changes)
    path = os.path.join(os.path.dirname(job_path), name + ".json")
    with open(path, "w") as f:
        json.dump(data, f)
    return path


def _frames(folder):
    return sorted(n for n in os.listdir(folder) if n[:4].isdigit() and n.endswith(".png"))


def test_synthesis_in_a_child_writes_the_frames_this_process_writes_and_reports_them(demo_job):
    here = _variant(demo_job, "here", frame_range="1-3", workers=1)
    child = _variant(demo_job, "child", frame_range="1-3", workers=1)
    written_here = pipeline.synthesize(load_job(here))
    seen = []
    result = job_process.run("synthesize", child, progress=lambda f, t: seen.append((f, t)))
    assert sorted(result["written"]) == sorted(written_here)
    for name, paths in written_here.items():
        assert [os.path.basename(p) for p in result["written"][name]] == [os.path.basename(p) for p in paths]
        for mine, theirs in zip(paths, result["written"][name]):
            assert os.path.dirname(theirs).endswith(os.path.join("child", name))
            with open(mine, "rb") as a, open(theirs, "rb") as b:
                assert a.read() == b.read()  # byte-identical frames
    assert result["rendered"] == sum(len(p) for p in written_here.values())
    assert result["empty"] == {}
    fractions = [f for f, _ in seen]
    assert fractions and fractions == sorted(fractions) and fractions[-1] == 1.0
    assert any("frame 3 of 3" in t for _, t in seen)
    # Again: every frame is kept (made with these settings), none rendered.
    again = job_process.run("synthesize", child)
    assert again["rendered"] == 0 and again["written"] == result["written"]


def test_a_cancelled_child_stops_with_only_complete_frames_and_a_rerun_completes(demo_job):
    path = _variant(demo_job, "cancelled", workers=1)
    cancel = _native.CancelFlag()
    first_frame = threading.Event()

    def progress(fraction, text):
        if "frame" in text:
            first_frame.set()
            cancel.set()  # as Esc does, once the first frame is out
    outcome = {}

    def run():
        try:
            outcome["result"] = job_process.run("synthesize", path, progress=progress, cancel=cancel)
        except Exception as exc:  # noqa: BLE001 -- inspected below
            outcome["error"] = exc
    t = threading.Thread(target=run)
    t.start()
    t.join(HANG_GUARD_S)
    assert not t.is_alive()
    assert isinstance(outcome.get("error"), _native.Cancelled), outcome
    folder = os.path.join(os.path.dirname(path), "cancelled", "sneak")
    done = _frames(folder)
    total = len(job_motions.load_motions(load_job(path))["target sneak"].joints)
    assert 1 <= len(done) < total
    assert not [n for n in os.listdir(folder) if ".tmp" in n]
    for n in done:
        assert _native.read_image(os.path.join(folder, n)).shape == (SIZE, SIZE, 4)
    result = job_process.run("synthesize", path)
    assert _frames(folder) == ["%04d.png" % f for f in range(1, total + 1)]
    assert result["rendered"] == sum(len(p) for p in result["written"].values()) - len(done)


def test_a_failing_child_raises_its_one_error_line(demo_job, tmp_path):
    with open(demo_job) as f:
        data = json.load(f)
    data["puppet"] = str(tmp_path / "nowhere")
    path = os.path.join(os.path.dirname(demo_job), "bad.json")  # its relative paths stay valid
    with open(path, "w") as f:
        json.dump(data, f)
    with pytest.raises(job_process.JobFailed) as err:
        job_process.run("synthesize", path)
    message = str(err.value)
    assert "nowhere" in message and "\n" not in message and not message.startswith("toonsynth:")


def test_empty_frames_are_counted_in_the_summary(tmp_path):
    blank = np.zeros((8, 8, 4), np.uint8)
    dot = blank.copy()
    dot[3, 4, 3] = 1
    paths = []
    for i, img in enumerate([blank, dot, blank]):
        paths.append(str(tmp_path / ("%04d.png" % (i + 1))))
        _native.write_image(paths[-1], img)
    summary = job_process.synthesis_summary({"walk": paths}, started=0.0)
    assert summary["empty"] == {"walk": [2, 3]} and summary["rendered"] == 3
    assert job_process.synthesis_summary({"walk": paths[1:2]}, started=0.0)["empty"] == {}
