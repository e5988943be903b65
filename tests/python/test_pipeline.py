"""End to end: the demo job through analyze + synthesize, determinism, resume, bad input."""
import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys

import numpy as np
import pytest

from toonsynth import _native, pipeline
from toonsynth.demo import write_demo
from toonsynth.demo.job import make_puppet, write_job
from toonsynth.job import load_job

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SIZE = 128


@pytest.fixture(scope="module")
def demo_job(tmp_path_factory):
    """A small demo job (128², 12-frame walk) analysed once; tests copy the job file and vary outputs."""
    out = str(tmp_path_factory.mktemp("demo"))
    write_demo(os.path.join(out, "data"), size=SIZE, seed=3, frames=12, workers=1)
    manifest = make_puppet(os.path.join(out, "data"), os.path.join(out, "puppet"))
    path = write_job(out, manifest, SIZE)
    pipeline.analyze(load_job(path))
    return path


def variant(job_path, name, **changes):
    """A copy of the demo job beside it with some keys changed (output pattern per variant)."""
    with open(job_path) as f:
        data = json.load(f)
    data["output"]["pattern"] = "%s/{target}/####.png" % name
    data["output"]["preview"] = False
    for k, v in changes.items():
        if isinstance(v, dict) and isinstance(data.get(k), dict):
            data[k].update(v)
        else:
            data[k] = v
    p = os.path.join(os.path.dirname(job_path), name + ".json")
    with open(p, "w") as f:
        json.dump(data, f)
    return p


def tree_digest(folder):
    h = {}
    for root, _, files in os.walk(folder):
        for f in files:
            p = os.path.join(root, f)
            with open(p, "rb") as fh:
                h[os.path.relpath(p, folder)] = hashlib.sha256(fh.read()).hexdigest()
    return h


def cli(*args, **kw):
    env = dict(os.environ, PYTHONPATH=os.path.join(ROOT, "python"))
    return subprocess.run([sys.executable, "-m", "toonsynth", *args], capture_output=True, text=True, env=env, **kw)


def test_synthesized_frames_follow_the_target_and_keep_the_texture(demo_job):
    job = load_job(variant(demo_job, "look", frame_range="1-3"))
    written = pipeline.synthesize(job, targets=["run"])
    frames = [_native.read_image(p) for p in written["run"]]
    assert len(frames) == 3 and all(f.shape == (SIZE, SIZE, 4) for f in frames)
    for f in frames:
        fg = f[..., 3] > 128
        assert 0.03 < fg.mean() < 0.6                       # a character, not an empty or full frame
        rgb = f[..., :3][fg].astype(np.float32)
        assert rgb.std(axis=0).mean() > 10                  # painted colours, not a flat fill
    sheet = os.path.join(os.path.dirname(written["run"][0]), "contact_sheet.png")
    assert os.path.isfile(sheet)


def test_same_job_twice_and_with_one_or_two_workers_is_byte_identical(demo_job):
    a = variant(demo_job, "det_a", frame_range="1-4", workers=1)
    b = variant(demo_job, "det_b", frame_range="1-4", workers=2)
    c = variant(demo_job, "det_c", frame_range="1-4", workers=2)
    outs = []
    for p in (a, b, c):
        pipeline.synthesize(load_job(p), targets=["sneak"])
        folder = os.path.join(os.path.dirname(p), os.path.basename(p)[:-5], "sneak")
        outs.append({k: v for k, v in tree_digest(folder).items() if k.endswith(".png") and k[0].isdigit()})
    assert len(outs[0]) == 4 and outs[0] == outs[1] == outs[2]


def test_sigkill_mid_run_then_resume_gives_the_uninterrupted_result(demo_job):
    ref = variant(demo_job, "ref", frame_range="1-6", workers=1)
    assert cli("synthesize", ref, "--target", "sneak", "--quiet").returncode == 0
    killed = variant(demo_job, "killed", frame_range="1-6", workers=1)
    env = dict(os.environ, PYTHONPATH=os.path.join(ROOT, "python"))
    proc = subprocess.Popen([sys.executable, "-m", "toonsynth", "synthesize", killed, "--target", "sneak", "--quiet"],
                            stdout=subprocess.PIPE, text=True, env=env)
    saved = 0
    for line in proc.stdout:
        if line.startswith("Saved: "):
            saved += 1
            if saved == 2:
                proc.send_signal(signal.SIGKILL)
                break
    proc.wait()
    out_dir = os.path.join(os.path.dirname(killed), "killed", "sneak")
    for name in os.listdir(out_dir):   # whatever is under a final name is a complete image
        if name[:4].isdigit() and name.endswith(".png") and ".tmp" not in name:
            assert _native.read_image(os.path.join(out_dir, name)).shape == (SIZE, SIZE, 4)
    done_before = sorted(n for n in os.listdir(out_dir) if n.endswith(".png") and n[:4].isdigit() and ".tmp" not in n)
    assert 2 <= len(done_before) < 6
    r = cli("synthesize", killed, "--target", "sneak")
    assert r.returncode == 0
    resaved = [ln for ln in r.stdout.splitlines() if ln.startswith("Saved: ")]
    assert len(resaved) == 6 - len(done_before)             # the frames already done were skipped
    ref_dir = os.path.join(os.path.dirname(ref), "ref", "sneak")
    frames = ["%04d.png" % f for f in range(1, 7)]
    assert {f: tree_digest(out_dir)[f] for f in frames} == {f: tree_digest(ref_dir)[f] for f in frames}
    assert not [n for n in os.listdir(out_dir) if ".tmp" in n]  # stale temporaries were cleared


def _broken_copy(job_path, tmp_path, break_it):
    """A copy of the demo job's inputs with one thing broken; returns (job path, inputs folder)."""
    src = os.path.dirname(job_path)
    dst = str(tmp_path / "case")
    shutil.copytree(os.path.join(src, "data"), os.path.join(dst, "data"))
    shutil.copytree(os.path.join(src, "puppet"), os.path.join(dst, "puppet"))
    shutil.copy(job_path, os.path.join(dst, "job.json"))
    break_it(dst)
    return os.path.join(dst, "job.json"), dst


def _first_exemplar_layer(dst):
    d = os.path.join(dst, "data", "exemplar", "layers")
    frame = sorted(os.listdir(d))[1]
    return os.path.join(d, frame, sorted(os.listdir(os.path.join(d, frame)))[0])


def _corrupt_png(dst):
    p = _first_exemplar_layer(dst)
    with open(p, "r+b") as f:
        f.truncate(os.path.getsize(p) // 2)


def _missing_layer(dst):
    os.remove(_first_exemplar_layer(dst))


def _unmappable_target(dst):
    p = os.path.join(dst, "data", "targets", "run.npz")
    z = dict(np.load(p, allow_pickle=False))
    z["names"] = np.array(["joint%d" % i for i in range(len(z["names"]))])
    np.savez(p[:-4], **z)


def _edit_job(**changes):
    def edit(dst):
        p = os.path.join(dst, "job.json")
        with open(p) as f:
            data = json.load(f)
        data.update(changes)
        with open(p, "w") as f:
            json.dump(data, f)
    return edit


def _output_under_a_file(dst):
    with open(os.path.join(dst, "blocker"), "w") as f:
        f.write("not a folder")
    _edit_job(output={"pattern": "blocker/{target}/####.png"})(dst)


@pytest.mark.parametrize("break_it,needle", [
    (_corrupt_png, ".png"),
    (_missing_layer, "is missing"),
    (_unmappable_target, "run.npz"),
    (_edit_job(colour="red"), "unknown key 'colour'"),
    (_edit_job(N="four"), "'N' must be an integer"),
    (_edit_job(output={"pattern": "data/exemplar/layers/####.png"}), "overlaps the input"),
    (_output_under_a_file, "blocker"),
])
def test_bad_input_is_one_line_nonzero_exit_inputs_untouched_no_output(demo_job, tmp_path, break_it, needle):
    job, dst = _broken_copy(demo_job, tmp_path, break_it)
    inputs = {k: v for k, v in tree_digest(dst).items() if not k.startswith(("cache", "out"))}
    r = cli("run", job, "--quiet", "--frames", "1-2")
    assert r.returncode == 1, r.stderr
    err = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(err) == 1 and err[0].startswith("toonsynth: error:") and needle in err[0], r.stderr
    after = {k: v for k, v in tree_digest(dst).items() if not k.startswith(("cache", "out"))}
    assert after == inputs                                   # inputs never modified
    assert not os.path.exists(os.path.join(dst, "out"))     # no partial output


def test_analysis_cache_is_reused_until_an_input_changes(demo_job, tmp_path):
    from toonsynth import analysis
    job = load_job(demo_job)
    said = []
    pipeline.analyze(job, progress=lambda f, text="": said.append(text))
    assert said == ["analysis up to date"]
    # The fingerprint covers every input: one changed exemplar pixel makes the cache stale.
    copy, dst = _broken_copy(demo_job, tmp_path, lambda d: None)
    an = analysis.Analyzer(os.path.join(dst, "puppet"))
    frames = analysis.exemplar_frames(os.path.join(dst, "data", "exemplar", "layers"), an.layer_names, 12)
    joints = np.zeros((12, 18, 2))
    before = analysis.fingerprint(os.path.join(dst, "puppet"), frames, joints, {})
    p = frames[3][1][an.layer_names[0]]
    img = _native.read_image(p)
    img[0, 0, 0] ^= 1
    _native.write_image(p, img)
    assert analysis.fingerprint(os.path.join(dst, "puppet"), frames, joints, {}) != before
    assert analysis.fingerprint(os.path.join(dst, "puppet"), frames, joints + 1e-9, {}) != \
        analysis.fingerprint(os.path.join(dst, "puppet"), frames, joints, {})


def test_a_pin_holds_its_vertex_where_the_user_dragged_it(demo_job, tmp_path):
    from toonsynth import analysis
    from toonsynth.skeleton_file import load_skeleton
    root = os.path.dirname(demo_job)
    an = analysis.Analyzer(os.path.join(root, "puppet"))
    src = load_skeleton(os.path.join(root, "data", "source", "walk.npz")).joints
    frames = analysis.exemplar_frames(os.path.join(root, "data", "exemplar", "layers"), an.layer_names, len(src))
    i, paths = frames[2]
    layers, labels = an.load_frame(paths)
    free = an.analyse(layers, labels, src[i])
    layer = an.layer_names.index("head")
    rest = np.asarray(an.meshes[layer].rest)
    v = len(rest) // 2
    target = np.asarray(free["deformed"][layer][v]) + [4.0, -3.0]
    pinned = an.analyse(layers, labels, src[i], pins=[(layer, v, tuple(target))])
    assert np.abs(np.asarray(pinned["deformed"][layer][v]) - target).max() < 1e-9
    # The same pin from a pins.json file beside the frame's layers.
    with open(os.path.join(tmp_path, "pins.json"), "w") as f:
        json.dump([{"layer": "head", "template": rest[v].tolist(), "frame": target.tolist()}], f)
    fake = {n: os.path.join(tmp_path, n + ".png") for n in an.layer_names}
    assert an.load_pins(fake) == [(layer, v, tuple(target))]
    with open(os.path.join(tmp_path, "pins.json"), "w") as f:
        json.dump([{"layer": "tail", "template": [0, 0], "frame": [0, 0]}], f)
    with pytest.raises(analysis.AnalysisError, match="tail"):
        an.load_pins(fake)


def test_rendering_a_painted_frame_from_its_own_analysis_reproduces_it(demo_job):
    """The puppet with frame k's own P_d, P_r, P_t posed on S_p(k) gives back the painted frame k."""
    from toonsynth import analysis, transfer
    job = load_job(demo_job)
    an = analysis.Analyzer(job["puppet"], registration=job["registration"])
    style = analysis.StylePuppet(os.path.join(job["cache"], "style_puppet"), an)
    painted = analysis.exemplar_frames(job["exemplar"], an.layer_names, 12)
    r = transfer.TargetRenderer(an, style, painted)
    psnrs, agree = [], []
    for k in (0, 5, 9):
        g = r.guides([(k, 1.0)], style.stylized_joints[k])
        rgba, seg, _ = r.exemplar(k)
        truth = rgba.astype(np.float64) / 255.0
        inside = (truth[..., 3] > 0.99) & (g["rgba"][..., 3] > 0.99)
        # colours of fully painted pixels (the anti-aliased rim is where registration error shows most)
        mse = ((g["rgba"][..., :3][inside] - truth[..., :3][inside]) ** 2).mean()
        psnrs.append(10 * np.log10(1.0 / mse))
        fg = (g["labels"] > 0) | (seg.sum(axis=2) > 0)
        agree.append((g["seg"][fg] == seg[fg]).all(axis=1).mean())
    print("reproduction PSNR %s dB, label agreement %s" % (np.round(psnrs, 1), np.round(agree, 4)))
    # Issue 5's bar. Measured at 128²: 88-101 dB, 99.7-100 % labels: posing keeps each layer's own offsets
    # from the joints (PoseOffsets) and P_t is sampled from the painted layer through the same composed map
    # that placed it (one resampling; the P_t-image round trip gave 28 dB / 95 %).
    assert min(psnrs) >= 35.0 and min(agree) >= 0.99


def test_an_interrupted_analysis_resumes_from_its_finished_frames(demo_job):
    job = load_job(demo_job)
    cache = os.path.join(job["cache"], "style_puppet")
    with open(os.path.join(cache, "analysis", "analysis.npz"), "rb") as f:
        before = f.read()
    # As if killed before the end: the per-frame checkpoints are there, the joined cache is not.
    for name in ("analysis/analysis.npz", "analysis/analysis.json", "analysis/fingerprint.txt", "residual.npz"):
        os.remove(os.path.join(cache, name))
    said = []
    pipeline.analyze(job, progress=lambda f, text="": said.append(text))
    assert not [t for t in said if t.startswith("analysed exemplar frame")]   # nothing was redone
    with open(os.path.join(cache, "analysis", "analysis.npz"), "rb") as f:
        assert f.read() == before
    # --frames forces those frames to be redone; the others still come from their checkpoints.
    said.clear()
    pipeline.analyze(job, frames="3", progress=lambda f, text="": said.append(text))
    assert [t for t in said if t.startswith("analysed")] == ["analysed exemplar frame 3"]


def test_analyze_needs_no_targets_and_synthesize_says_it_has_none(demo_job, tmp_path):
    """A job without targets analyses (painting and analysing come before any target motion); synthesize
    on it is one line naming 'targets', exit 1."""
    with open(demo_job) as f:
        data = json.load(f)
    data.pop("targets")
    p = os.path.join(os.path.dirname(demo_job), "analyse_only.json")
    with open(p, "w") as f:
        json.dump(data, f)
    r = cli("analyze", p, "--quiet")
    assert r.returncode == 0, r.stderr
    r = cli("synthesize", p, "--quiet")
    err = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 1 and len(err) == 1 and "'targets'" in err[0], r.stderr
