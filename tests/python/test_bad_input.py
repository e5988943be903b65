"""A corpus of bad inputs, each derived from the good demo job at a tiny size, through the bpy-free
command line: every one must end in a non-zero exit, exactly one `toonsynth: error:` line that names
the file or setting at fault (no traceback, no crash), its inputs unchanged and no output written.
Also: a write that fails part-way (a full disk) stops the run and leaves no frame that does not decode,
and a resume renders a frame that does not decode again."""
import hashlib
import json
import os
import re
import resource
import shutil
import signal
import subprocess
import sys

import numpy as np
import pytest

from demo_jobs import make_demo_job
from toonsynth import _native, pipeline
from toonsynth.job import load_job

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SIZE = 64


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """The good inputs: a 64² demo (8-frame walk), analysed once (its cache is copied into each case)."""
    out = str(tmp_path_factory.mktemp("good"))
    # N = 2: windows of 2N+1 = 5 frames fit the 8-frame walk.
    path = make_demo_job(out, SIZE, 2, 8, workers=1, N=2, output={"preview": False, "contact_sheet": False})
    pipeline.analyze(load_job(path))
    return out


def cli(*args, **kw):
    env = dict(os.environ, PYTHONPATH=os.path.join(ROOT, "python"))
    env.pop("TOONSYNTH_DEBUG", None)
    return subprocess.run([sys.executable, "-m", "toonsynth", *args], capture_output=True, text=True, env=env, **kw)


def digests(folder, skip=("cache", "out")):
    out = {}
    for root, dirs, files in os.walk(folder):
        dirs[:] = [d for d in dirs if os.path.relpath(os.path.join(root, d), folder) not in skip]
        for f in files:
            p = os.path.join(root, f)
            with open(p, "rb") as fh:
                out[os.path.relpath(p, folder)] = hashlib.sha256(fh.read()).hexdigest()
    return out


# ---- how each case breaks a copy of the good inputs ---------------------------------------------

def _json_edit(rel, edit, replace=False):
    """edit(document) changes it in place, or with replace=True returns the document to write."""
    def brk(case):
        p = os.path.join(case, rel)
        with open(p) as f:
            data = json.load(f)
        result = edit(data)
        data = result if replace else data
        with open(p, "w") as f:
            json.dump(data, f)   # allow_nan: Python writes NaN / Infinity, which JSON does not allow
    return brk


def _text_edit(rel, edit):
    def brk(case):
        p = os.path.join(case, rel)
        with open(p, "rb") as f:
            raw = f.read()
        with open(p, "wb") as f:
            f.write(edit(raw))
    return brk


def _job(**changes):
    return _json_edit("job.json", lambda d: d.update(changes))


def _output(**changes):
    return _json_edit("job.json", lambda d: d["output"].update(changes))


def _puppet(edit, replace=False):
    return _json_edit("puppet/puppet.json", edit, replace)


def _layer(k, **changes):
    return _puppet(lambda d: d["layers"][k].update(changes))


def _drop(key, layer=None):
    def edit(d):
        del (d if layer is None else d["layers"][layer])[key]
    return _puppet(edit)


def _first_attachment(value):
    def edit(d):
        layer = next(l for l in d["layers"] if l["attachments"])
        layer["attachments"][next(iter(layer["attachments"]))] = value
    return _puppet(edit)


def _junction_point(value):
    def edit(d):
        assert d["junctions"], "the demo puppet has junctions"
        d["junctions"][0]["points"][0] = value
    return _puppet(edit)


def _exemplar_frame(case):
    d = os.path.join(case, "data", "exemplar", "layers")
    return os.path.join(d, sorted(os.listdir(d))[0])


def _pins(content):
    def brk(case):
        with open(os.path.join(_exemplar_frame(case), "pins.json"), "w") as f:
            f.write(content if isinstance(content, str) else json.dumps(content))
    return brk


def _layer_name(case, k=0):
    with open(os.path.join(case, "puppet", "puppet.json")) as f:
        return json.load(f)["layers"][k]["name"]


def _pin_with(case, **changes):
    pin = {"layer": _layer_name(case), "template": [SIZE / 2, SIZE / 2], "frame": [SIZE / 2, SIZE / 2]}
    pin.update(changes)
    return [pin]


def _pins_of(**changes):
    def brk(case):
        _pins(_pin_with(case, **changes))(case)
    return brk


def _labels_of_wrong_size(case):
    frame = _exemplar_frame(case)
    lab = np.zeros((SIZE // 2, SIZE), np.uint16)
    _native.write_image(os.path.join(frame, _layer_name(case) + ".labels.png"), lab, 16)


def _skeleton(rel, edit):
    def brk(case):
        p = os.path.join(case, "data", rel)
        z = dict(np.load(p, allow_pickle=False))
        edit(z)
        with open(p, "wb") as f:
            np.savez(f, **z)
    return brk


def _truncate(rel, keep=0.5):
    def brk(case):
        p = os.path.join(case, rel)
        with open(p, "r+b") as f:
            f.truncate(int(os.path.getsize(p) * keep))
    return brk


def _nan_joint(z):
    z["joints"] = z["joints"].copy()
    z["joints"][3, 2, 0] = np.nan


def _text_parents(z):
    z["parents"] = np.array(["a"] * len(z["parents"]))


SOURCE = "source/walk.npz"
TARGET = "targets/run.npz"

# (id, break, extra CLI arguments, words the error line must hold: the file or setting and what is wrong)
CASES = [
    # job file: encoding, syntax, numbers, duplicates, schema, settings
    ("job-not-utf8", _text_edit("job.json", lambda b: b.replace(b'"version"', b'"versi\xff\xfeon"')), [],
     ["job.json", "UTF-8", "line"]),
    ("job-truncated", _text_edit("job.json", lambda b: b[:len(b) // 2]), [], ["job.json", "line", "column"]),
    ("job-is-a-list", _text_edit("job.json", lambda b: b"[" + b + b"]"), [], ["job.json", "object"]),
    ("job-duplicate-key", _text_edit("job.json", lambda b: b.replace(b'"version": 1', b'"version": 1, "version": 1')),
     [], ["job.json", "'version' appears twice"]),
    ("job-nan-number", _job(fps=float("nan")), [], ["job.json", "NaN"]),
    ("job-infinite-number", _job(fps=float("inf")), [], ["job.json", "Infinity"]),
    ("job-huge-literal", _text_edit("job.json", lambda b: b.replace(b'"version": 1', b'"version": 1e999')), [],
     ["job.json", "1e999"]),
    ("job-wrong-type", _job(N="four"), [], ["job.json", "'N' must be an integer"]),
    ("job-missing-puppet", _json_edit("job.json", lambda d: d.pop("puppet")), [], ["job.json", "'puppet' is required"]),
    ("pattern-unknown-field", _output(pattern="out/{tgt}/####.png"), [], ["job.json", "output.pattern", "{tgt}"]),
    ("pattern-open-brace", _output(pattern="out/{target/####.png"), [], ["job.json", "output.pattern"]),
    ("workers-negative", None, ["--workers", "-1"], ["--workers", ">= 0"]),
    # puppet.json: shape of the document, required keys, known names, duplicates, points
    ("puppet-is-a-list", _puppet(lambda d: [d], replace=True), [], ["puppet.json", "object"]),
    ("puppet-not-utf8", _text_edit("puppet/puppet.json", lambda b: b"\xff" + b), [], ["puppet.json", "UTF-8"]),
    ("puppet-truncated", _truncate("puppet/puppet.json"), [], ["puppet.json", "line", "column"]),
    ("puppet-no-canvas", _drop("canvas"), [], ["puppet.json", "'canvas' is required"]),
    ("puppet-canvas-text", _puppet(lambda d: d["canvas"].update(width="64")), [], ["puppet.json", "canvas.width"]),
    ("puppet-no-layers", _drop("layers"), [], ["puppet.json", "'layers' is required"]),
    ("puppet-layer-no-follows", _drop("follows", layer=0), [], ["puppet.json", "layers[0].follows", "required"]),
    ("puppet-follows-unknown-joint", _layer(0, follows=["tail"]), [], ["puppet.json", "'tail'"]),
    ("puppet-attached-to-unknown-joint", _layer(0, attachments={"tail": [1, 2]}), [], ["puppet.json", "'tail'"]),
    ("puppet-duplicate-layer-names", _puppet(lambda d: d["layers"][1].update(name=d["layers"][0]["name"])), [],
     ["puppet.json", "two layers are named"]),
    ("puppet-junction-unknown-layer", _puppet(lambda d: d["junctions"][0].update(layers=["wing", d["layers"][0]["name"]])),
     [], ["puppet.json", "'wing'"]),
    ("puppet-attachment-nan", _first_attachment([float("nan"), 10.0]), [], ["puppet.json", "NaN"]),
    ("puppet-attachment-huge", _first_attachment([1e30, 10.0]), [], ["puppet.json", "attachment"]),
    ("puppet-attachment-not-a-point", _first_attachment([1.0]), [], ["puppet.json", "attachments"]),
    ("puppet-junction-nan", _junction_point([float("nan"), 5.0]), [], ["puppet.json", "NaN"]),
    ("puppet-junction-huge", _junction_point([5.0, -1e30]), [], ["puppet.json", "junction"]),
    ("puppet-image-outside", _layer(0, image="../../etc/passwd"), [], ["puppet.json", "inside the puppet folder"]),
    # exemplar frame: pins, label maps, images
    ("pins-truncated", _pins('[{"layer": "x", "template": [1,'), [], ["pins.json", "line"]),
    ("pins-an-object", _pins({"layer": "torso"}), [], ["pins.json", "'pins' must be a list"]),
    ("pins-wrong-shape", _pins_of(template=[1.0, 2.0, 3.0]), [], ["pins.json", "pins[0].template", "[x, y]"]),
    ("pins-nan", _pins('[{"layer": "torso", "template": [1, 2], "frame": [NaN, 2]}]'), [], ["pins.json", "NaN"]),
    ("pins-far-off", _pins_of(frame=[1e30, 2.0]), [], ["pins.json", "pins[0].frame"]),
    ("pins-unknown-layer", _pins_of(layer="wing"), [], ["pins.json", "'wing'"]),
    ("pins-missing-key", _pins('[{"layer": "torso", "template": [1, 2]}]'), [], ["pins.json", "'frame'"]),
    ("labels-wrong-size", _labels_of_wrong_size, [], [".labels.png", "32"]),
    ("exemplar-png-truncated", lambda c: _truncate(os.path.relpath(os.path.join(
        _exemplar_frame(c), _layer_name(c) + ".png"), c))(c), [], [".png", "corrupt or truncated"]),
    # skeleton files
    ("skeleton-truncated", _truncate("data/" + TARGET), [], ["run.npz", "cannot be read"]),
    ("skeleton-not-npz", _text_edit("data/" + SOURCE, lambda b: b"not a zip file\n"), [], ["walk.npz", "cannot be read"]),
    ("skeleton-nan-joint", _skeleton(TARGET, _nan_joint), [], ["run.npz", "frame 3", "not finite"]),
    ("skeleton-text-parents", _skeleton(SOURCE, _text_parents), [], ["walk.npz", "parents"]),
]


@pytest.mark.parametrize("name,brk,extra,words", CASES, ids=[c[0] for c in CASES])
def test_bad_input_fails_cleanly_naming_the_file(demo, tmp_path, name, brk, extra, words):
    case = str(tmp_path / "case")
    shutil.copytree(demo, case)
    shutil.rmtree(os.path.join(case, "out"), ignore_errors=True)
    if brk is not None:
        brk(case)
    before = digests(case)
    r = cli("run", os.path.join(case, "job.json"), "--quiet", "--frames", "1-2", *extra)
    assert r.returncode == 1, (r.returncode, r.stderr[-2000:])   # -11 would be a segfault
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("toonsynth: error: "), r.stderr[-2000:]
    assert "Traceback" not in r.stderr and "internal error" not in lines[0]
    for w in words:
        assert w in lines[0], (w, lines[0])
    assert digests(case) == before                             # inputs never modified
    assert not os.path.exists(os.path.join(case, "out"))       # no partial output
    leftovers = [os.path.join(root, f) for root, _, files in os.walk(case) for f in files if ".tmp" in f]
    assert not leftovers


def test_the_good_inputs_run(demo, tmp_path):
    """The oracle for the corpus: the same copy, unbroken, renders its frames."""
    case = str(tmp_path / "case")
    shutil.copytree(demo, case)
    r = cli("run", os.path.join(case, "job.json"), "--quiet", "--frames", "1-2", "--target", "run")
    assert r.returncode == 0, r.stderr
    for f in (1, 2):
        assert _native.read_image(os.path.join(case, "out", "run", "%04d.png" % f)).shape == (SIZE, SIZE, 4)


# ---- writes that cannot lie --------------------------------------------------------------------

def _limit_file_size(limit):
    def preexec():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)     # a write past the limit fails with EFBIG instead
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    return preexec


def _frames(folder):
    return sorted(n for n in os.listdir(folder) if n[:4].isdigit() and n.endswith(".png")) if os.path.isdir(folder) else []


def test_a_failing_disk_stops_the_run_and_leaves_no_undecodable_frame(demo, tmp_path):
    """RLIMIT_FSIZE makes the kernel refuse writes past a file size, as a full disk refuses them: here
    every frame PNG (a few KiB) but not the small files before it. The run must fail naming the frame,
    leave nothing under a final name that does not decode, and a later run finishes the job with
    the frames a clean run makes."""
    case = str(tmp_path / "case")
    shutil.copytree(demo, case)
    job = os.path.join(case, "job.json")
    # The target's motion stage (cached, and larger than the limit) first: the refused writes are frames.
    assert cli("analyze", job, "--quiet", "--motion-stage").returncode == 0
    r = cli("synthesize", job, "--quiet", "--frames", "1-3", "--target", "run", preexec_fn=_limit_file_size(1500))
    assert r.returncode == 1, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and any("%04d.png" % f in lines[0] for f in (1, 2, 3)), r.stderr
    assert "Saved:" not in r.stdout
    out = os.path.join(case, "out", "run")
    assert _frames(out) == []                                  # nothing under a final name
    assert not [n for n in (os.listdir(out) if os.path.isdir(out) else []) if ".tmp" in n]
    r = cli("synthesize", job, "--quiet", "--frames", "1-3", "--target", "run")
    assert r.returncode == 0, r.stderr
    ref = str(tmp_path / "ref")
    shutil.copytree(demo, ref)
    assert cli("synthesize", os.path.join(ref, "job.json"), "--quiet", "--frames", "1-3", "--target", "run").returncode == 0
    assert digests(out, skip=()) == digests(os.path.join(ref, "out", "run"), skip=())


def test_resume_renders_again_a_frame_that_does_not_decode(demo, tmp_path):
    """A frame file cut short (as an older build left them on a full disk) is not 'done'."""
    case = str(tmp_path / "case")
    shutil.copytree(demo, case)
    job = os.path.join(case, "job.json")
    assert cli("synthesize", job, "--quiet", "--frames", "1-2", "--target", "run").returncode == 0
    out = os.path.join(case, "out", "run")
    good = digests(out, skip=())
    with open(os.path.join(out, "0002.png"), "r+b") as f:
        f.truncate(os.path.getsize(os.path.join(out, "0002.png")) // 2)
    with open(os.path.join(out, "0001.png"), "r+b") as f:  # and one whose signature is gone
        f.write(b"\0" * 8)
    r = cli("synthesize", job, "--frames", "1-2", "--target", "run")
    assert r.returncode == 0, r.stderr
    assert sorted(ln for ln in r.stdout.splitlines() if ln.startswith("Saved: ")) == [
        "Saved: '%s'" % os.path.join(out, "0001.png"), "Saved: '%s'" % os.path.join(out, "0002.png")]
    assert digests(out, skip=()) == good


@pytest.mark.skipif(os.geteuid() != 0 or not shutil.which("mount"), reason="mounting a tmpfs needs root")
def test_a_full_tmpfs_stops_the_run_and_leaves_no_undecodable_frame(demo, tmp_path):
    """A real full disk where the machine allows it: a 64 KiB tmpfs as the output folder."""
    mnt = tmp_path / "small_disk"
    mnt.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(mnt)], capture_output=True).returncode:
        pytest.skip("this machine does not let us mount a tmpfs")
    try:
        case = str(tmp_path / "case")
        shutil.copytree(demo, case)
        with open(os.path.join(case, "job.json")) as f:
            data = json.load(f)
        data["output"]["pattern"] = str(mnt / "{target}" / "####.png")
        with open(os.path.join(case, "job.json"), "w") as f:
            json.dump(data, f)
        with open(mnt / "filler", "wb") as f:       # fill the disk but for a little more than one frame
            try:
                f.write(b"\0" * (64 * 1024))
            except OSError:
                pass
        os.truncate(mnt / "filler", 64 * 1024 - 6000)
        r = cli("synthesize", os.path.join(case, "job.json"), "--quiet", "--frames", "1-8", "--target", "run")
        assert r.returncode == 1, r.stderr
        lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
        assert len(lines) == 1 and ".png" in lines[0], r.stderr
        for name in _frames(str(mnt / "run")):      # what is there under a final name decodes
            assert _native.read_image(str(mnt / "run" / name)).shape == (SIZE, SIZE, 4)
        assert len(_frames(str(mnt / "run"))) < 8
    finally:
        subprocess.run(["umount", str(mnt)], capture_output=True)


# ---- BVH values (read without Blender by bvh_fk, before Blender's importer sees the file) ----------

@pytest.mark.parametrize("value", ["nan", "inf", "-inf", "1e999"])
def test_a_bvh_value_that_is_not_a_finite_number_is_refused_naming_file_frame_and_channel(demo, tmp_path, value):
    from toonsynth.bvh_fk import BVHError, read_bvh
    src = os.path.join(demo, "data", "source", "walk.bvh")
    good = read_bvh(src)
    head, motion = open(src).read().split("MOTION")
    rows = motion.strip().splitlines()
    values = rows[2 + 5].split()                      # frame 5
    values[4] = value                                 # the root's second rotation channel
    rows[2 + 5] = " ".join(values)
    bad = str(tmp_path / "bad.bvh")
    with open(bad, "w") as f:
        f.write(head + "MOTION\n" + "\n".join(rows) + "\n")
    with pytest.raises(BVHError) as err:
        read_bvh(bad)
    channel = good.channels[0][4]
    assert str(err.value) == "BVH '%s': frame 5: channel %s of joint '%s' is %s, not a finite number" % (
        bad, channel, good.names[0], value)
    with open(bad, "w") as f:                          # the root's OFFSET x
        f.write(re.sub(r"OFFSET\s+\S+", "OFFSET nan", open(src).read(), count=1))
    with pytest.raises(BVHError, match="OFFSET of joint '%s' is not finite" % good.names[0]):
        read_bvh(bad)
