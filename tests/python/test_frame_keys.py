"""Frames already on disk are re-rendered when they were made with other settings (a key per frame
beside them), all re-rendered (overwrite) or all kept (keep); the command line honours it. The key
covers exactly the job keys the schema marks as making the frames (Field frames=)."""
import copy
import os

import pytest

import numpy as np

from toonsynth import _native, analysis, frame_files, job as job_schema, job_motions, pipeline
from toonsynth.job import load_job

from test_pipeline import cli, demo_job, tree_digest, variant  # noqa: F401 (fixture)


def _touch(path, keys_dir, key=None):
    # A real (tiny) frame: the resume rule also re-renders files that do not decode.
    _native.write_image(path, np.zeros((2, 2, 4), np.uint8))
    if key is not None:
        frame_files.write_frame_key(path, key, keys_dir)


def test_frames_to_do_by_key_and_policy(tmp_path):
    (tmp_path / "out").mkdir()
    pattern = str(tmp_path / "out" / "####.png")
    keys = str(tmp_path / "keys")
    key_of = lambda f: "k%d" % f
    _touch(frame_files.frame_path(pattern, 1), keys, "k1")      # made with these settings
    _touch(frame_files.frame_path(pattern, 2), keys, "other")   # made with other settings
    _touch(frame_files.frame_path(pattern, 3), keys)            # no key (an older run, or killed before its key)
    wanted = [1, 2, 3, 4]
    todo = lambda **kw: frame_files.frames_to_do(pattern, wanted, key_of=key_of, keys_dir=keys, **kw)
    assert todo() == [2, 3, 4]
    assert todo(existing="keep") == [4]
    assert todo(existing="overwrite") == wanted
    assert frame_files.frames_to_do(pattern, wanted) == [4]  # no key given: only what is missing
    assert sorted(os.listdir(tmp_path / "out")) == ["0001.png", "0002.png", "0003.png"]  # images only
    # The same file names in another folder have keys of their own.
    other = str(tmp_path / "other" / "####.png")
    os.makedirs(os.path.dirname(other))
    _touch(frame_files.frame_path(other, 1), keys)
    assert frame_files.frames_to_do(other, [1], key_of=key_of, keys_dir=keys) == [1]
    with pytest.raises(ValueError, match="existing: must be one of changed, overwrite, keep"):
        frame_files.frames_to_do(pattern, wanted, existing="sometimes")


def _saved(result):
    return sorted(os.path.basename(ln[len("Saved: '"):-1]) for ln in result.stdout.splitlines()
                  if ln.startswith("Saved: "))


def test_cli_re_renders_frames_made_with_other_settings(demo_job):
    job = variant(demo_job, "keyed", frame_range="1-2", workers=1)
    folder = os.path.join(os.path.dirname(job), "keyed", "sneak")
    assert _saved(cli("synthesize", job, "--target", "sneak")) == ["0001.png", "0002.png"]
    assert _saved(cli("synthesize", job, "--target", "sneak")) == []          # same settings: kept
    reseeded = variant(demo_job, "keyed", frame_range="1-2", workers=1, seed=7)  # same output, new seed
    assert _saved(cli("synthesize", reseeded, "--target", "sneak")) == ["0001.png", "0002.png"]
    fresh = variant(demo_job, "fresh7", frame_range="1-2", workers=1, seed=7)
    assert cli("synthesize", fresh, "--target", "sneak").returncode == 0
    pngs = lambda d: {k: v for k, v in tree_digest(d).items() if k[0].isdigit() and k.endswith(".png")}
    assert pngs(folder) == pngs(os.path.join(os.path.dirname(job), "fresh7", "sneak"))
    kept = variant(demo_job, "keyed", frame_range="1-2", workers=1, seed=9,
                   output={"existing": "keep", "pattern": "keyed/{target}/####.png", "preview": False})
    assert load_job(kept)["output"]["existing"] == "keep"
    assert _saved(cli("synthesize", kept, "--target", "sneak")) == []
    assert _saved(cli("synthesize", kept, "--target", "sneak", "--existing", "overwrite")) == ["0001.png", "0002.png"]


# ---- which job keys the frames' key covers (the schema's Field frames= marks) ----------------------------

# Read from the code that uses each key, independently of the marks: these make the pixels of a frame
# (the renderer's settings, the seed, the file format) and must change its key ...
CHANGE_THE_KEY = ("N", "cyclic_source", "split_body", "guide_weights.", "smoothing.", "foot_contacts", "blend",
                  "synthesis.", "seed", "output.bits")
# ... these choose which frames, where they go or what else is written, and must not.
LEAVE_THE_KEY = ("version", "frame_range", "workers", "cache", "output.guides", "output.overlay",
                 "output.contact_sheet", "output.preview", "output.existing")
LEAVES = [k for k, _ in job_schema.fields()]


def _key_job(tmp_path, **changes):
    data = dict({"source": {"bvh": "src.bvh"}, "targets": [{"bvh": "walk.bvh"}], "exemplar": "exemplar",
                 "puppet": "puppet"}, **changes)
    return job_schema.parse_job(data, str(tmp_path / "job.json"))


def _frames_key(tmp_path, job):
    # The analysis digest, both motions and the target's name held fixed: only the job's keys vary.
    cache = tmp_path / "cache"
    (cache / "analysis").mkdir(parents=True, exist_ok=True)
    (cache / "analysis" / "fingerprint.txt").write_text("0" * 64)
    source = np.arange(12, dtype=np.float64).reshape(2, 3, 2)
    return pipeline._target_key(job, str(cache), source, source[::-1] + 0.5, "walk")


def _changed(job, dotted):
    """A deep copy of the parsed job with the key `dotted` set to another value of its type."""
    out = copy.deepcopy(job)
    *parents, leaf = dotted.split(".")
    holder = out
    for part in parents:
        holder = holder[part[:-2]][0] if part.endswith("[]") else holder[part]
    f, value = job_schema.field(dotted.replace("[]", "")), holder[leaf]
    if isinstance(value, bool):
        new = not value
    elif f.choices is not None:
        new = next(c for c in f.choices if c != value)
    elif isinstance(value, list):
        new = [value[0] + 2] + value[1:]
    elif isinstance(value, (int, float)):
        new = value + 2  # odd stays odd (patch_size)
    else:
        new = (value or "") + "x"
    holder[leaf] = new
    return out


def test_every_job_key_says_how_it_reaches_the_frames():
    unmarked = [k for k in LEAVES if job_schema.frames_mark(k) not in job_schema.FRAMES_MARKS]
    assert not unmarked, "give these Field(frames=...) in job.py: %s" % unmarked


@pytest.mark.parametrize("dotted", [k for k in LEAVES if k not in ("version", "output.pattern")])
def test_a_job_key_changes_the_frames_key_exactly_when_the_schema_marks_it(tmp_path, dotted):
    # The oracle is the frames' key itself: changing the key's value changes it exactly when the key is
    # marked FRAMES_KEY, and the marks agree with what the code does with each key (the lists above).
    job = _key_job(tmp_path)
    changes = _frames_key(tmp_path, _changed(job, dotted)) != _frames_key(tmp_path, job)
    marked = job_schema.frames_mark(dotted) == job_schema.FRAMES_KEY
    assert changes == marked, (dotted, job_schema.frames_mark(dotted))
    if dotted.startswith(CHANGE_THE_KEY):
        assert changes, dotted
    if dotted in LEAVE_THE_KEY:
        assert not changes, dotted


def test_the_output_pattern_changes_the_frames_key_by_its_file_format_only(tmp_path):
    key = lambda pattern: _frames_key(tmp_path, _key_job(tmp_path, output={"pattern": pattern}))
    assert key("out/{target}/####.png") == key("elsewhere/{target}_####.PNG")
    assert key("out/{target}/####.png") != key("out/{target}/####.tif")
    assert job_schema.frames_mark("version") == job_schema.FRAMES_NONE  # one value only: nothing to change


@pytest.mark.parametrize("dotted", [k for k in LEAVES if not k.startswith(("source.", "targets[].", "version"))]
                         + ["source.bvh", "source.skip_tpose", "targets[].bvh", "targets[].frames"])
def test_the_keys_marked_as_shaping_the_motions_change_the_motion_export(tmp_path, dotted):
    # The motions' joints are in the frames' key: a key marked FRAMES_MOTION must reach them through the
    # export (its fingerprint, the oracle here), and a key marked otherwise must not.
    job = _key_job(tmp_path)
    changes = job_motions.export_fingerprint(_changed(job, dotted)) != job_motions.export_fingerprint(job)
    assert changes == (job_schema.frames_mark(dotted) == job_schema.FRAMES_MOTION), dotted


@pytest.mark.parametrize("dotted", [k for k in LEAVES if not k.startswith(("source.", "targets[].", "version"))
                                    and k not in ("exemplar", "puppet")])
def test_the_keys_marked_as_shaping_the_analysis_change_its_fingerprint(demo_job, dotted):
    # The analysis' fingerprint is in the frames' key: a key marked FRAMES_ANALYSIS must change it (the
    # oracle here: what analyze() compares with its cache), a key marked otherwise must not (the exemplar
    # and puppet folders are its files, hashed by content).
    job = load_job(demo_job)
    source = job_motions.load_motions(job)["source"].joints
    analyzer = pipeline.job_analyzer(job)
    frames = analysis.exemplar_frames(job["exemplar"], analyzer.layer_names, len(source))
    changed = _changed(job, dotted)
    changes = analysis.fingerprint(job["puppet"], frames, source, pipeline.job_analyzer(changed)) != \
        analysis.fingerprint(job["puppet"], frames, source, analyzer)
    assert changes == (job_schema.frames_mark(dotted) == job_schema.FRAMES_ANALYSIS), dotted


def test_the_frames_key_of_frames_rendered_before_is_unchanged(tmp_path):
    # Values of the key computed by the hand-kept field list this schema-derived set replaced: frames
    # rendered before it are not re-rendered.
    assert _frames_key(tmp_path, _key_job(tmp_path)) == \
        "dc7ba92087102145441aeff9582c58b8a6f8484d1805aaf6a5bedb676b459979"
    other = _key_job(tmp_path, seed=7, output={"pattern": "o/{target}/####.exr", "bits": 32},
                     synthesis={"frame": "target"})
    assert _frames_key(tmp_path, other) == "83f0ac7986f63dfd8719c90c32bd47b457a5229e4d88ce6498dde989d854f9db"
