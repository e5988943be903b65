import os
import subprocess

import cv2
import numpy as np
import pytest

from conftest import BUILD
from toonsynth import _native

CLI = os.path.join(BUILD, "bin", "toonsynth-synth")  # the program of the build under test, never another's


def texture(h, w, seed):
    rng = np.random.default_rng(seed)
    img = np.full((h, w, 3), (150, 110, 70), np.uint8)
    for _ in range(h * w // 6):
        x, y = int(rng.integers(0, w)), int(rng.integers(0, h))
        colour = tuple(int(v) for v in np.clip(np.array((150, 110, 70)) + rng.integers(-70, 70, 3), 0, 255))
        cv2.line(img, (x, y), (x + int(rng.integers(2, 7)), y + int(rng.integers(1, 3))), colour, 1)
    return img


def ramp(h, w):
    g = np.zeros((h, w, 3), np.uint8)
    g[..., 0] = (np.arange(w) * 255 // (w - 1))[None, :]
    g[..., 1] = (np.arange(h) * 255 // (h - 1))[:, None]
    g[..., 2] = 128
    return g


def test_identity_and_shapes():
    style, guide = texture(40, 48, 1), ramp(40, 48)
    out, nnf = _native.synthesize(style, [guide], [guide])
    assert out.dtype == np.uint8 and out.shape == style.shape
    assert nnf.shape == (40, 48, 3) and nnf.dtype == np.int32
    mse = np.mean((out.astype(float) - style) ** 2)
    assert mse == 0 or 10 * np.log10(255 ** 2 / mse) >= 40


def test_float_mask_and_several_exemplars():
    styles = [texture(32, 32, 2).astype(np.float32) / 255, texture(36, 30, 3).astype(np.float32) / 255]
    guides = [[np.zeros((32, 32), np.float32)], [np.ones((36, 30), np.float32)]]
    target = np.zeros((40, 40), np.float32)
    target[:, 20:] = 1
    mask = np.zeros((40, 40), np.uint8)
    mask[5:35, 5:35] = 255
    out, nnf = _native.synthesize(styles, guides, [target], mask=mask,
                                  params=_native.SynthesisParams(guide_weights=[2.0], seed=3))
    assert out.dtype == np.float32 and out.shape == (40, 40, 4)
    assert np.array_equal(out[..., 3] > 0, mask > 0)
    fg = mask > 0
    expected = np.where(np.arange(40)[None, :] >= 20, 1, 0) * np.ones((40, 1), int)
    assert np.mean(nnf[..., 0][fg] != expected[fg]) <= 0.01
    assert np.all(nnf[~fg] == -1)


def test_same_result_for_any_thread_count():
    style, guide = texture(48, 48, 4), ramp(48, 48)
    target = [np.ascontiguousarray(ramp(48, 48)[::-1])]
    a, _ = _native.synthesize(style, [guide], target, params=_native.SynthesisParams(seed=7, threads=1))
    b, _ = _native.synthesize(style, [guide], target, params=_native.SynthesisParams(seed=7, threads=2))
    assert np.array_equal(a, b)


def patch_usage(nnf, source_shape):
    """How many target patches the NNF points at each source pixel (their centres)."""
    use = np.zeros(source_shape, np.int64)
    np.add.at(use, (nnf[..., 2].ravel(), nnf[..., 1].ravel()), 1)
    return use


def test_uniformity_spreads_patch_usage_over_the_exemplar():
    """Guides that say nothing (flat, the same on both sides): only the uniformity term spreads the
    target's 64 x 64 patches over the exemplar's 64 x 64 pixels (ideal: each used once). Measured from
    the NNF: EbSynth's weight 3500 (the default) uses 76 % of the source pixels, at most 17 times; a tenth
    of it 53 %, at most 78; none 24 %."""
    style = texture(64, 64, 11)
    flat = np.zeros((64, 64), np.float32)
    usage = {}
    for name, kw in (("default", {}), ("tenth", {"uniformity": 350.0}), ("none", {"uniformity": 0.0})):
        _, nnf = _native.synthesize(style, [flat], [flat], params=_native.SynthesisParams(seed=1, **kw))
        use = patch_usage(nnf, (64, 64))
        assert use.sum() == 64 * 64
        usage[name] = ((use > 0).mean(), use.max())
    print("source pixels used, most uses: %s" % usage)
    assert usage["default"][0] >= 0.68 and usage["default"][1] <= 40
    assert usage["tenth"][0] <= usage["default"][0] - 0.1 and usage["none"][0] <= usage["tenth"][0] - 0.1
    assert usage["tenth"][1] >= 2 * usage["default"][1]


def test_bad_arguments_raise_value_error():
    style, guide = texture(32, 32, 5), ramp(32, 32)
    with pytest.raises(ValueError, match="target_guides: at least one guide"):
        _native.synthesize(style, [], [])
    with pytest.raises(ValueError, match="patch_size"):
        _native.synthesize(style, [guide], [guide], params=_native.SynthesisParams(patch_size=4))
    with pytest.raises(ValueError, match=r"exemplars\[0\].guides\[0\]: size"):
        _native.synthesize(style, [guide[:30]], [guide])
    with pytest.raises(ValueError, match="target_mask: size"):
        _native.synthesize(style, [guide], [guide], mask=np.zeros((10, 10), np.uint8))
    with pytest.raises(ValueError, match="source_guides"):
        _native.synthesize([style], [guide], [guide])
    with pytest.raises(ValueError, match="dtype"):
        _native.synthesize(style.astype(np.complex64), [guide], [guide])


def test_synthesis_params_are_one_bound_struct():
    """SynthesisParams(**fields) sets those fields over the struct's own defaults (EbSynth's), copies are
    independent, an unknown field is an error naming it, and params reach the synthesis (a copy with
    another seed gives another result, the same seed the same bytes)."""
    p = _native.SynthesisParams(uniformity=350.0, seed=5, guide_weights=[2.0, 1.0])
    d = _native.SynthesisParams()
    assert (p.uniformity, p.seed, p.guide_weights) == (350.0, 5, [2.0, 1.0])
    assert (d.uniformity, d.patch_size, d.search_vote_iters, d.patchmatch_iters, d.guide_weights) == (3500.0, 5, 6, 4, [])
    q = _native.SynthesisParams(p)
    q.seed = 6
    assert p.seed == 5 and q.uniformity == 350.0
    with pytest.raises(AttributeError, match="patchsize"):
        _native.SynthesisParams(patchsize=7)
    style, guide = texture(40, 40, 8), ramp(40, 40)
    target = [np.ascontiguousarray(guide[::-1])]
    a, _ = _native.synthesize(style, [guide], target, params=_native.SynthesisParams(seed=5))
    b, _ = _native.synthesize(style, [guide], target, params=_native.SynthesisParams(seed=6))
    c, _ = _native.synthesize(style, [guide], target, params=_native.SynthesisParams(seed=5))
    assert np.array_equal(a, c) and not np.array_equal(a, b)


def test_cancel_raises_cancelled():
    flag = _native.CancelFlag()
    flag.set()
    with pytest.raises(_native.Cancelled):
        _native.synthesize(texture(40, 40, 6), [ramp(40, 40)], [ramp(40, 40)], cancel=flag)


@pytest.fixture
def cli_case(tmp_path):
    assert os.path.exists(CLI), "toonsynth-synth is missing from the build under test (%s)" % CLI
    paths = {}
    for name, img in {"style": texture(40, 40, 8), "src": ramp(40, 40), "tgt": ramp(40, 40)[::-1],
                      "shifted": np.ascontiguousarray(ramp(40, 40)[:, 8:]),
                      "small": ramp(30, 40), "mask": np.full((20, 20), 255, np.uint8)}.items():
        paths[name] = str(tmp_path / f"{name}.png")
        cv2.imwrite(paths[name], img)
    paths["out"] = str(tmp_path / "out.png")
    return paths


def run_cli(*args):
    return subprocess.run([CLI, *args], capture_output=True, text=True, timeout=120)


def test_cli_with_ebsynth_arguments_follows_its_guide(cli_case):
    """The target guide is the source's position ramp moved 8 columns: the output must be the style moved
    the same way (ground truth by construction: each target pixel's guide names its source pixel)."""
    c = cli_case
    r = run_cli("-style", c["style"], "-guide", c["src"], c["shifted"], "-weight", "2", "-output", c["out"],
                "-uniformity", "3500", "-patchsize", "5", "-pyramidlevels", "3", "-searchvoteiters", "4",
                "-patchmatchiters", "3", "-extrapass3x3", "-seed", "1", "-threads", "2")
    assert r.returncode == 0, r.stderr
    out = cv2.imread(c["out"], cv2.IMREAD_UNCHANGED)
    assert out.shape == (40, 32, 3)
    want = cv2.imread(c["style"], cv2.IMREAD_UNCHANGED)[:, 8:]
    mse = np.mean((out.astype(float) - want) ** 2)
    assert mse == 0 or 10 * np.log10(255 ** 2 / mse) >= 40  # measured: identical


@pytest.mark.parametrize("args, message", [
    (["-guide", "{src}", "{tgt}", "-guide", "{src}", "{small}"], "does not match the size"),
    (["-guide", "{small}", "{tgt}"], "source guide"),
    (["-guide", "{src}", "{tgt}", "-patchsize", "4"], "patch_size"),
    (["-guide", "{src}", "{tgt}", "-patchsize", "1"], "patch_size"),
    (["-guide", "{src}", "{tgt}", "-mask", "{mask}"], "mask"),
    (["-guide", "{src}", "{tgt}", "-weight", "x"], "bad -weight"),
    (["-guide", "{src}", "{tgt}", "-patchsize", "5x"], r"bad -patchsize argument '5x' \(expected an integer\)"),
    (["-guide", "{src}", "{tgt}", "-threads", "2.5"], r"bad -threads argument '2.5' \(expected an integer\)"),
    (["-guide", "{src}", "{tgt}", "-stopthreshold", "99999999999"], "bad -stopthreshold argument"),
    (["-guide", "{src}", "{tgt}", "-uniformity", "lots"], r"bad -uniformity argument 'lots' \(expected a number\)"),
    (["-guide", "{src}", "{tgt}", "-pyramidlevels", "0"], r"bad -pyramidlevels argument \(expected >= 1\)"),
    (["-guide", "{src}", "{tgt}", "-searchvoteiters"], "bad -searchvoteiters argument '-output'"),  # -output follows
    (["-guide", "{src}", "{missing}"], "missing.png"),
    ([], "no -guide"),
])
def test_cli_bad_input_gives_one_error_line(cli_case, tmp_path, args, message):
    c = dict(cli_case, missing=str(tmp_path / "missing.png"))
    r = run_cli("-style", c["style"], *[a.format(**c) for a in args], "-output", c["out"])
    assert r.returncode != 0
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("toonsynth-synth: error:"), r.stderr
    import re
    assert re.search(message, lines[0]), lines[0]
    assert not os.path.exists(c["out"])
