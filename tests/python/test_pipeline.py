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

import demo_jobs
from demo_jobs import make_demo_job
from toonsynth import _native, pipeline
from toonsynth.demo import write_demo
from toonsynth.demo.job import make_puppet, write_job
from toonsynth.job import load_job

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SIZE = 128


@pytest.fixture(scope="module")
def demo_job(tmp_path_factory):
    """A small demo job (128², 12-frame walk) analysed once; tests copy the job file and vary outputs."""
    path = make_demo_job(str(tmp_path_factory.mktemp("demo")), SIZE, 3, 12)
    pipeline.analyze(load_job(path))
    return path


def variant(job_path, name, **changes):
    """A copy of the demo job beside it with some keys changed (output pattern per variant, no preview
    unless the caller's output asks for one)."""
    output = dict({"preview": False}, **(changes.pop("output", None) or {}))
    return demo_jobs.variant(job_path, name, output=output, **changes)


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


def _iou(a, b):
    return (a & b).sum() / max(1, (a | b).sum())


def test_frame_k_shows_target_pose_k_through_the_last_frame_and_keeps_the_texture(demo_job):
    """Every frame of the run (two cycles), checked against the projected target pose it should show: the
    template posed rigidly on T_o(k) by the demo's own skeleton-only renderer (an independent
    implementation) overlaps frame k more than it overlaps the frames before and after it (the style's
    exaggeration moves the limbs, so the margin is an average over all frames: measured 0.055 IoU, a
    frame-index shift by one turns it negative)."""
    from toonsynth.demo import build_puppet, render_skeleton_only
    from toonsynth.skeleton_file import load_skeleton
    root = os.path.dirname(demo_job)
    job = load_job(variant(demo_job, "look", output={"contact_sheet": True}))
    written = pipeline.synthesize(job, targets=["run"])["run"]
    target = load_skeleton(os.path.join(root, "data", "targets", "run.npz")).joints
    n = len(target)
    assert written == [os.path.join(root, "look", "run", "%04d.png" % f) for f in range(1, n + 1)]
    frames = [_native.read_image(p) for p in written]
    assert all(f.shape == (SIZE, SIZE, 4) for f in frames)
    for f in frames:
        fg = f[..., 3] > 128
        assert 0.03 < fg.mean() < 0.6                       # a character, not an empty or full frame
        rgb = f[..., :3][fg].astype(np.float32)
        assert rgb.std(axis=0).mean() > 10                  # painted colours, not a flat fill
    template, _ = build_puppet(SIZE, 3)
    posed = [render_skeleton_only(template, target[k], SIZE)[..., 3] > 0.5 for k in range(n)]
    iou = np.array([[_iou(f[..., 3] > 128, posed[k]) for k in range(n)] for f in frames])
    own = np.mean([iou[k, k] for k in range(n)])
    after = np.mean([iou[k, k + 1] for k in range(n - 1)])
    before = np.mean([iou[k, k - 1] for k in range(1, n)])
    print("IoU with target pose k: %.3f, k+1: %.3f, k-1: %.3f" % (own, after, before))
    assert own > 0.65 and own > after + 0.025 and own > before + 0.025
    assert os.path.isfile(os.path.join(root, "look", "run", "contact_sheet.png"))


@pytest.fixture(scope="module", params=[2, 3])
def on_twos_job(request, tmp_path_factory):
    """The demo painted on twos / threes (every 2nd / 3rd source frame), its job's one target the source
    walk itself: the motion stage then votes source frame k for target frame k, and an unpainted frame
    is the painted neighbours mixed by their distance."""
    every = request.param
    out = str(tmp_path_factory.mktemp("every%d" % every))
    write_demo(os.path.join(out, "data"), size=SIZE, seed=3, frames=12, every=every, workers=1)
    manifest = make_puppet(os.path.join(out, "data"), os.path.join(out, "puppet"))
    with open(write_job(out, manifest, SIZE)) as f:
        data = json.load(f)
    data["targets"] = [{"skeleton": data["source"]["skeleton"], "name": "walk"}]
    data["output"] = {"pattern": "out/{target}/####.png", "preview": False, "contact_sheet": False}
    path = os.path.join(out, "walk.json")
    with open(path, "w") as f:
        json.dump(data, f)
    return path, manifest["exemplar"]["frames"]


def test_on_twos_an_unpainted_frame_is_its_neighbours_mixed_by_distance(on_twos_job, demo_job):
    """End to end on twos and threes: each unpainted frame between two painted ones has the silhouette
    of that frame as the demo paints it (the every-frame demo of the same seed: its ground truth),
    clearly more than that of its mirror frame a + b - k (on threes: weights 2/3, 1/3 swapped point
    there). Measured at 128²: own 0.83-0.89 IoU, mirror and neighbours <= 0.81 (0.75 on threes)."""
    path, painted = on_twos_job
    written = pipeline.synthesize(load_job(path))["walk"]
    truth_dir = os.path.join(os.path.dirname(demo_job), "data", "exemplar", "color")
    truth = [_native.read_image(os.path.join(truth_dir, "%04d.png" % k))[..., 3] > 128 for k in range(12)]
    checked = []
    for k in range(painted[0] + 1, painted[-1]):
        if k in painted:
            continue
        a, b = max(p for p in painted if p < k), min(p for p in painted if p > k)
        fg = _native.read_image(written[k])[..., 3] > 128
        own = _iou(fg, truth[k])
        others = {j: _iou(fg, truth[j]) for j in {a + b - k, k - 1, k + 1} - {k}}
        checked.append((k, round(own, 3), {j: round(v, 3) for j, v in others.items()}))
        assert own >= 0.8 and own >= max(others.values()) + 0.03, checked
    assert len(checked) == {2: 5, 3: 6}[painted[1] - painted[0]]


def test_exemplar_composite_is_the_demos_own_composite_in_depth_order(demo_job):
    """The style images TargetRenderer composites from the painted layers (in the puppet's depth order)
    equal the demo generator's own composite of the same layers (exemplar/color, composited back to front
    by the generator: an independent implementation), every pixel, the anti-aliased rim included."""
    from toonsynth import analysis, transfer
    root = os.path.dirname(demo_job)
    job = load_job(demo_job)
    an = pipeline.job_analyzer(job)
    style = analysis.StylePuppet(os.path.join(job["cache"], "style_puppet"), an)
    painted = analysis.exemplar_frames(job["exemplar"], an.layer_names, 12)
    r = transfer.TargetRenderer(an, style, painted)
    for k, (frame, _) in enumerate(painted):
        rgba = r.exemplar(k)[0]
        truth = _native.read_image(os.path.join(root, "data", "exemplar", "color", "%04d.png" % frame))
        assert rgba.dtype == truth.dtype == np.uint8
        assert np.array_equal(rgba, truth), "frame %d: %d pixels differ" % (frame, (rgba != truth).any(axis=2).sum())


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
    # The command line as it is, except that its third frame write leaves a partial temporary (as a kill
    # mid-write does) and never returns: the kill lands after exactly two frames however slowly this
    # process reads their Saved lines on a loaded machine.
    hold_third_write = ("import sys, threading\n"
                        "from toonsynth import cli, outputs\n"
                        "write, count = outputs.write_frame, [0]\n"
                        "def held(*a, **k):\n"
                        "    count[0] += 1\n"
                        "    if count[0] > 2:\n"
                        "        open(a[0] + '.tmp-partial', 'wb').write(b'\\x89PNG')\n"
                        "        print('held', flush=True)\n"
                        "        threading.Event().wait()\n"
                        "    return write(*a, **k)\n"
                        "outputs.write_frame = held\n"
                        "sys.exit(cli.main(sys.argv[1:]))\n")
    proc = subprocess.Popen([sys.executable, "-c", hold_third_write, "synthesize", killed, "--target", "sneak",
                             "--quiet"], stdout=subprocess.PIPE, text=True, env=env)
    for line in proc.stdout:
        if line.startswith("held"):  # two frames saved, the third one half written
            proc.send_signal(signal.SIGKILL)
            break
    proc.wait()
    out_dir = os.path.join(os.path.dirname(killed), "killed", "sneak")
    for name in os.listdir(out_dir):   # whatever is under a final name is a complete image
        if name[:4].isdigit() and name.endswith(".png") and ".tmp" not in name:
            assert _native.read_image(os.path.join(out_dir, name)).shape == (SIZE, SIZE, 4)
    done_before = sorted(n for n in os.listdir(out_dir) if n.endswith(".png") and n[:4].isdigit() and ".tmp" not in n)
    assert len(done_before) == 2 and os.path.exists(os.path.join(out_dir, "0003.png.tmp-partial"))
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
    before = analysis.fingerprint(os.path.join(dst, "puppet"), frames, joints, an)
    p = frames[3][1][an.layer_names[0]]
    img = _native.read_image(p)
    img[0, 0, 0] ^= 1
    _native.write_image(p, img)
    assert analysis.fingerprint(os.path.join(dst, "puppet"), frames, joints, an) != before
    assert analysis.fingerprint(os.path.join(dst, "puppet"), frames, joints + 1e-9, an) != \
        analysis.fingerprint(os.path.join(dst, "puppet"), frames, joints, an)


def test_a_pin_holds_its_vertex_where_the_user_dragged_it(demo_job, tmp_path):
    from toonsynth import analysis
    from toonsynth.skeleton_file import load_skeleton
    root = os.path.dirname(demo_job)
    an = analysis.Analyzer(os.path.join(root, "puppet"))
    src = load_skeleton(os.path.join(root, "data", "source", "walk.npz")).joints
    frames = analysis.exemplar_frames(os.path.join(root, "data", "exemplar", "layers"), an.layer_names, len(src))
    i, paths = frames[2]
    layers, labels = an.load_frame(paths)
    free = an.analyze_frame(layers, labels, src[i])
    layer = an.layer_names.index("head")
    rest = np.asarray(an.meshes[layer].rest)
    v = len(rest) // 2
    target = np.asarray(free["deformed"][layer][v]) + [4.0, -3.0]
    pinned = an.analyze_frame(layers, labels, src[i], pins=[(layer, v, tuple(target))])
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


def _demo_labels_as_puppet_labels(manifest, labels):
    """The demo's label map (ids from its label_table) in the renderer's numbering: 1 + 16 * layer + sub-label."""
    names = [l["name"] for l in manifest["template"]["layers"]]
    lut = np.zeros(256, np.int32)
    for t in manifest["exemplar"]["label_table"]:
        layer = next(l for l in manifest["template"]["layers"] if l["name"] == t["layer"])
        sub = 0 if t["sublabel"] is None else layer["sublabels"]["labels"][t["sublabel"]]
        lut[t["id"]] = 1 + 16 * names.index(t["layer"]) + sub
    return lut[labels]


def _demo_renderer(demo_job):
    """(demo folder, its manifest, the analysed style puppet, the job's TargetRenderer) of the demo job."""
    from toonsynth import analysis
    root = os.path.dirname(demo_job)
    with open(os.path.join(root, "data", "manifest.json")) as f:
        manifest = json.load(f)
    job = load_job(demo_job)
    an = pipeline.job_analyzer(job)
    style = analysis.StylePuppet(os.path.join(job["cache"], "style_puppet"), an)
    painted = analysis.exemplar_frames(job["exemplar"], an.layer_names, 12)
    return root, manifest, style, pipeline.target_renderer(job, an, style, painted)


def test_rendering_a_painted_frame_from_its_own_analysis_reproduces_it(demo_job):
    """The puppet with frame k's own P_d, P_r, P_t posed on S_p(k) gives back the painted frame k: against
    the demo's own composite and label map of that frame (exemplar/color, exemplar/labels, made by the
    generator, not by the renderer), premultiplied colour over every pixel either image covers, the
    anti-aliased rim and partly transparent overlaps included."""
    root, manifest, style, r = _demo_renderer(demo_job)
    psnrs, agree = [], []
    for k in (0, 5, 9):
        g = r.guides([(k, 1.0)], style.stylized_joints[k])
        truth = _native.read_image(os.path.join(root, "data", "exemplar", "color", "%04d.png" % k)) / 255.0
        labels = _demo_labels_as_puppet_labels(
            manifest, _native.read_image(os.path.join(root, "data", "exemplar", "labels", "%04d.png" % k)))
        ours = np.asarray(g["rgba"], np.float64)
        covered = (truth[..., 3] > 0) | (ours[..., 3] > 0)
        mse = ((ours[..., :3] * ours[..., 3:] - truth[..., :3] * truth[..., 3:])[covered] ** 2).mean()
        psnrs.append(10 * np.log10(1.0 / mse))
        fg = (g["labels"] > 0) | (labels > 0)
        agree.append((g["labels"][fg] == labels[fg]).mean())
    print("reproduction PSNR %s dB, label agreement %s" % (np.round(psnrs, 1), np.round(agree, 4)))
    assert min(psnrs) >= 40.0 and min(agree) >= 0.99  # measured at 128²: 88-101 dB, 100 % labels


def test_rectified_synthesis_of_a_painted_frame_at_its_own_pose_gives_it_back(demo_job):
    """The rectified synthesis (synthesis.frame "rectified"): a target frame voting painted frame k alone, on its
    own S_p(k), is synthesized layer by layer in frame k's pixels from frame k's layers and carried back: against
    the demo's own composite of that frame (made by the generator), premultiplied colour over every pixel either
    image covers, and its labels."""
    root, manifest, style, r = _demo_renderer(demo_job)
    psnrs, agree = [], []
    for k in (0, 5, 9):
        g = r.synthesize_rectified([(k, 1.0)], style.stylized_joints[k], frame_seed=k)
        truth = _native.read_image(os.path.join(root, "data", "exemplar", "color", "%04d.png" % k)) / 255.0
        labels = _demo_labels_as_puppet_labels(
            manifest, _native.read_image(os.path.join(root, "data", "exemplar", "labels", "%04d.png" % k)))
        ours = g["image"] / 255.0
        covered = (truth[..., 3] > 0) | (ours[..., 3] > 0)
        mse = ((ours[..., :3] * ours[..., 3:] - truth[..., :3] * truth[..., 3:])[covered] ** 2).mean()
        psnrs.append(np.inf if mse == 0 else 10 * np.log10(1.0 / mse))
        fg = (g["labels"] > 0) | (labels > 0)
        agree.append((g["labels"][fg] == labels[fg]).mean())
    print("rectified reproduction PSNR %s dB, label agreement %s" % (np.round(psnrs, 1), np.round(agree, 4)))
    assert min(psnrs) >= 40.0 and min(agree) >= 0.99  # measured at 128²: exact (inf dB, 100 % labels)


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


def test_split_body_and_cyclic_source_from_the_job_file_reach_the_pipeline(demo_job, monkeypatch):
    """`split_body` / `cyclic_source` in job.json: the motion stage matches the halves separately (on a
    looping search) and every frame's guides blend leg layers from the lower body's vote."""
    from toonsynth import transfer
    seen = {"stylize": [], "layer_weights": []}
    stylize, frame_vote = transfer.TargetRenderer.stylize_motion, transfer.TargetRenderer.frame_vote

    def spy_stylize(self, *a, **kw):
        out = stylize(self, *a, **kw)
        seen["stylize"].append((kw, sorted(out[1])))
        return out

    def spy_frame_vote(self, *a, **kw):  # what each frame's guides (either synthesis path) are made from
        voted, layer_weights = frame_vote(self, *a, **kw)
        seen["layer_weights"].append((self.lower_layers, voted, layer_weights))
        return voted, layer_weights
    monkeypatch.setattr(transfer.TargetRenderer, "stylize_motion", spy_stylize)
    monkeypatch.setattr(transfer.TargetRenderer, "frame_vote", spy_frame_vote)
    job = load_job(variant(demo_job, "split", split_body=True, cyclic_source=True,
                           output={"contact_sheet": False}))
    written = pipeline.synthesize(job, frames="1-2", targets=[job["targets"][0]["name"]])
    assert all(os.path.isfile(p) for p in list(written.values())[0][:2])
    kw, halves = seen["stylize"][0]
    assert kw["split_body"] is True and kw["cyclic_source"] is True and halves == ["lower", "upper"]
    lower_layers, voted, layer_weights = seen["layer_weights"][0]
    assert any(lower_layers) and not all(lower_layers)  # the demo's legs vs torso, arms, head
    assert len(layer_weights) == len(lower_layers) and all(len(w) == len(voted) for w in layer_weights)
    np.testing.assert_allclose([sum(w) for w in layer_weights], 1.0)


@pytest.mark.parametrize("frame", ["target", "rectified"])
def test_the_jobs_synthesis_settings_reach_every_frame_through_the_renderers_params(demo_job, monkeypatch, frame):
    """The renderer is built with the job's SynthesisParams (its synthesis keys and guide weights); each
    frame's synthesis, on either path (synthesis.frame), gets them with that frame's own seed, and the rectified
    one the job's Boiling (smoothing.sigma_space), which also sets the odds of its paint frame draw."""
    from toonsynth import transfer
    calls = []
    entry = "synthesize" if frame == "target" else "synthesize_rectified"
    real = getattr(_native, entry)

    def spy(*a, params, **kw):
        calls.append((params, params.seed if frame == "target" else kw["seed"], kw.get("sigma_space")))
        return real(*a, params=params, **kw)
    monkeypatch.setattr(transfer._native, entry, spy)
    job = load_job(variant(demo_job, "synth_params_" + frame, output={"contact_sheet": False},
                           guide_weights={"seg": 3.0, "app": 0.5}, smoothing={"sigma_space": 7.5},
                           synthesis={"patch_size": 7, "uniformity": 1234.0, "search_vote_iters": 2,
                                      "patchmatch_iters": 3, "frame": frame}))
    target = job["targets"][0]["name"]
    pipeline.synthesize(job, frames="1-2", targets=[target])
    assert len(calls) == 2
    for f, (p, seed, sigma) in zip((1, 2), calls):
        assert (p.patch_size, p.uniformity, p.search_vote_iters, p.patchmatch_iters) == (7, 1234.0, 2, 3)
        assert p.guide_weights == [3.0, 0.5]
        assert seed == pipeline.frame_seed(job["seed"], target, f)
        assert sigma == (7.5 if frame == "rectified" else None)


def test_layer_weights_blend_each_layer_from_its_own_vote(demo_job):
    """target_guides' layer_weights (split body): the layers given other weights change, the others not."""
    from toonsynth import analysis, transfer
    job = load_job(demo_job)
    an = pipeline.job_analyzer(job)
    style = analysis.StylePuppet(os.path.join(job["cache"], "style_puppet"), an)
    r = transfer.TargetRenderer(an, style, analysis.exemplar_frames(job["exemplar"], an.layer_names, 12))
    voted, joints = [(2, 1.0), (7, 0.0)], style.stylized_joints[2]
    plain = r.guides(voted, joints, mode="arap")
    same = r.guides(voted, joints, mode="arap", layer_weights=[[1.0, 0.0]] * len(r.lower_layers))
    split = r.guides(voted, joints, mode="arap",
                     layer_weights=[[0.0, 1.0] if low else [1.0, 0.0] for low in r.lower_layers])
    assert any(r.lower_layers) and not all(r.lower_layers)
    moved = []
    for l in range(len(r.lower_layers)):
        np.testing.assert_array_equal(same["posed"][l], plain["posed"][l])
        moved.append(np.abs(split["posed"][l] - plain["posed"][l]).max())
    moved, low = np.array(moved), np.array(r.lower_layers)
    # Measured: legs 1.5-3.2 px; the others feel them only through the junctions the poser keeps closed
    # (torso, joined to the thighs, 0.2 px; arms and head 1e-4 px).
    assert moved[low].min() > 1.0 and moved[~low].max() < 0.25, dict(zip(an.layer_names, moved.round(4)))
    with pytest.raises(ValueError, match="layer_weights"):
        r.guides(voted, joints, mode="arap", layer_weights=[[1.0, 0.0]])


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
